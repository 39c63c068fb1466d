"""Frozen text encoder for the semantic prior: BERT in Flax, from a sentence-transformers folder.

Public entry points: `load_text_encoder`, `encode_texts` (strings -> F_text (N, 257, D) + mask),
`text_features` (the jitted forward pass), `BertEncoder` / `BertConfig`.
"""

from vitacphys_jax.text.bert import BertConfig, BertEncoder
from vitacphys_jax.text.encoder import TextEncoder, encode_texts, load_text_encoder
from vitacphys_jax.text.features import (
    NUM_TOKENS,
    assemble_text_features,
    pool_sentence,
    text_features,
)
from vitacphys_jax.text.weights import (
    SentenceTransformerSpec,
    default_encoder_dir,
    read_sentence_transformer,
)

__all__ = [
    "NUM_TOKENS",
    "BertConfig",
    "BertEncoder",
    "SentenceTransformerSpec",
    "TextEncoder",
    "assemble_text_features",
    "default_encoder_dir",
    "encode_texts",
    "load_text_encoder",
    "pool_sentence",
    "read_sentence_transformer",
    "text_features",
]
