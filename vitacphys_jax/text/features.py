"""The (257, D) text features of the paper's semantic prior, from one frozen BERT encoder.

The paper (section "VLM-Derived Semantic Prior") takes a global sentence feature ``F_sent`` from
frozen Sentence-BERT and word-level features ``F_word`` (256 tokens) from frozen BERT, and
concatenates them into ``F_text`` of shape (257, D). We use ONE frozen sentence-transformers encoder
for both: ``F_word`` are its last hidden states (special tokens included, as sentence-transformers'
``token_embeddings``), padded or truncated to 256 tokens, and ``F_sent`` is its sentence embedding,
i.e. the pooling its folder names (mean pooling for Sentence-BERT models) of those same hidden
states, L2-normalised exactly when the folder lists a Normalize module. The mask is True for the
sentence slot and for every real token; features at padded positions are zero.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from vitacphys_jax.text.bert import BertConfig, BertEncoder
from vitacphys_jax.text.weights import POOLING_MODES

NUM_TOKENS = 256  # word-level slots of F_text; with the sentence slot, 257 rows.


def pool_sentence(tokens_BxLxD: jax.Array, mask_BxL: jax.Array, mode: str) -> jax.Array:
    """Sentence-transformers pooling of token features over real tokens: (B, L, D) -> (B, D)."""
    if mode not in POOLING_MODES:
        raise ValueError(f"pooling mode {mode!r}; expected one of {POOLING_MODES}")
    m_BxLx1 = mask_BxL.astype(tokens_BxLxD.dtype)[..., None]
    if mode == "cls":
        return tokens_BxLxD[:, 0]
    if mode == "max":
        return jnp.max(jnp.where(m_BxLx1 > 0, tokens_BxLxD, -1e9), axis=1)
    total_BxD = jnp.sum(tokens_BxLxD * m_BxLx1, axis=1)
    count_Bx1 = jnp.maximum(jnp.sum(m_BxLx1, axis=1), 1e-9)
    if mode == "mean":
        return total_BxD / count_Bx1
    return total_BxD / jnp.sqrt(count_Bx1)


def l2_normalize(x_BxD: jax.Array, eps: float = 1e-12) -> jax.Array:
    """Rows divided by max(||row||_2, eps), as torch.nn.functional.normalize."""
    norm_Bx1 = jnp.linalg.norm(x_BxD, axis=-1, keepdims=True)
    return x_BxD / jnp.maximum(norm_Bx1, eps)


def assemble_text_features(
    sentence_BxD: jax.Array,
    tokens_BxLxD: jax.Array,
    mask_BxL: jax.Array,
    num_tokens: int = NUM_TOKENS,
) -> tuple[jax.Array, jax.Array]:
    """Concat[F_sent; F_word] with F_word padded (zeros) or truncated to ``num_tokens`` rows.

    Returns:
      features (B, 1 + num_tokens, D) and mask (B, 1 + num_tokens) bool (True: real).
    """
    b, length, d = tokens_BxLxD.shape
    mask_BxL = mask_BxL.astype(bool)
    tokens_BxLxD = jnp.where(mask_BxL[..., None], tokens_BxLxD, 0.0)
    if length >= num_tokens:
        tokens_BxNxD, mask_BxN = tokens_BxLxD[:, :num_tokens], mask_BxL[:, :num_tokens]
    else:
        pad = num_tokens - length
        tokens_BxNxD = jnp.concatenate(
            [tokens_BxLxD, jnp.zeros((b, pad, d), tokens_BxLxD.dtype)], 1
        )
        mask_BxN = jnp.concatenate([mask_BxL, jnp.zeros((b, pad), bool)], 1)
    features = jnp.concatenate([sentence_BxD[:, None].astype(tokens_BxNxD.dtype), tokens_BxNxD], 1)
    mask = jnp.concatenate([jnp.ones((b, 1), bool), mask_BxN], 1)
    return features, mask


@functools.partial(jax.jit, static_argnames=("config", "pooling", "normalize", "num_tokens"))
def text_features(
    params,
    ids_BxL: jax.Array,
    mask_BxL: jax.Array,
    type_ids_BxL: jax.Array,
    *,
    config: BertConfig,
    pooling: str,
    normalize: bool,
    num_tokens: int = NUM_TOKENS,
) -> tuple[jax.Array, jax.Array]:
    """Frozen encoder forward pass to F_text.

    Args:
      params: `BertEncoder(config)` parameters.
      ids_BxL, mask_BxL, type_ids_BxL: (B, L) from `vitacphys_jax.text.tokenizer.tokenize`.

    Returns:
      features (B, 1 + num_tokens, D) float32 and mask (B, 1 + num_tokens) bool.
    """
    hidden_BxLxD = BertEncoder(config).apply({"params": params}, ids_BxL, mask_BxL, type_ids_BxL)
    sentence_BxD = pool_sentence(hidden_BxLxD, mask_BxL, pooling)
    if normalize:
        sentence_BxD = l2_normalize(sentence_BxD)
    return assemble_text_features(sentence_BxD, hidden_BxLxD, mask_BxL, num_tokens)
