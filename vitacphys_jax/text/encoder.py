"""A loaded frozen text encoder and batched encoding of strings to F_text (N, 257, D).

`load_text_encoder` reads a sentence-transformers folder (default: the bundled all-MiniLM-L6-v2,
D = 384; any BERT-family folder, e.g. a 768-d one, works the same way). `encode_texts` tokenises,
pads every batch to the same (batch_size, L) shape and runs the jitted `features.text_features`, so
the encoder compiles once per shape; with ``length_buckets`` it picks the shortest bucket that holds
a batch's longest text (a few compilations, much less padded work on short descriptions). Results
do not depend on the padded length: padded keys are masked out of attention.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np

from vitacphys_jax.text.features import NUM_TOKENS, text_features
from vitacphys_jax.text.tokenizer import Tokenizer, load_tokenizer, tokenize
from vitacphys_jax.text.weights import (
    SentenceTransformerSpec,
    default_encoder_dir,
    encoder_name,
    load_bert_params,
    read_sentence_transformer,
)


@dataclasses.dataclass(frozen=True, eq=False)
class TextEncoder:
    """A frozen encoder: its spec, parameter tree and tokenizer.

    Attributes:
      name: short identifier used in cache folder names (e.g. ``all-MiniLM-L6-v2``).
      spec: what the folder computes (architecture, pooling, normalisation, truncation).
      params: `BertEncoder` parameters (float32 arrays).
      tokenizer: from `load_tokenizer`; `tokenize` sets its truncation per call.
      num_tokens: word-level slots in F_text (256 in the paper).
    """

    name: str
    spec: SentenceTransformerSpec
    params: Any
    tokenizer: Tokenizer
    num_tokens: int = NUM_TOKENS

    def __post_init__(self):
        if not isinstance(self.num_tokens, int) or self.num_tokens < 2:
            raise ValueError(f"num_tokens={self.num_tokens!r} must be an integer >= 2")
        if not self.name or any(c in self.name for c in "/\\ "):
            raise ValueError(
                f"encoder name {self.name!r} must be non-empty, without / \\ or spaces"
            )

    @property
    def dim(self) -> int:
        """D, the feature width."""
        return self.spec.bert.hidden_size

    @property
    def max_tokens(self) -> int:
        """Truncation length: the folder's max_seq_length, capped at num_tokens."""
        return min(self.num_tokens, self.spec.max_seq_length)


def load_text_encoder(
    folder: str | pathlib.Path | None = None,
    *,
    num_tokens: int = NUM_TOKENS,
    dtype: str = "float32",
    name: str | None = None,
) -> TextEncoder:
    """Load a sentence-transformers folder (None: the bundled all-MiniLM-L6-v2)."""
    default_name = encoder_name(folder)
    folder = default_encoder_dir() if folder is None else pathlib.Path(folder)
    spec = read_sentence_transformer(folder, dtype=dtype)
    if num_tokens > spec.bert.max_position_embeddings:
        raise ValueError(
            f"num_tokens={num_tokens} exceeds {spec.transformer_dir / 'config.json'} "
            f"max_position_embeddings={spec.bert.max_position_embeddings}"
        )
    return TextEncoder(
        name=name or default_name,
        spec=spec,
        params=load_bert_params(spec.transformer_dir, spec.bert),
        tokenizer=load_tokenizer(spec.transformer_dir),
        num_tokens=num_tokens,
    )


def _padded_batch(n: int, batch_size: int) -> int:
    # Fewer texts than a batch: round up to a power of two so small calls do not pay for a full
    # batch, while the number of distinct compiled shapes stays logarithmic.
    if n >= batch_size:
        return batch_size
    return min(batch_size, 1 << max(n - 1, 0).bit_length())


def encode_texts(
    encoder: TextEncoder,
    texts: Sequence[str],
    *,
    batch_size: int = 32,
    length_buckets: Sequence[int] | None = None,
    on_batch: Callable[[int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Encode N strings to F_text.

    Args:
      encoder: from `load_text_encoder`.
      texts: N strings (descriptions).
      batch_size: texts per forward pass; the last batch is padded with empty strings.
      length_buckets: padded sequence lengths to choose from (each <= num_tokens); None pads every
        batch to ``num_tokens`` (one compilation).
      on_batch: called with the number of texts finished after each batch (progress reporting).

    Returns:
      features (N, 1 + num_tokens, D) float32 and mask (N, 1 + num_tokens) bool, in input order.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size={batch_size} must be >= 1")
    buckets = sorted(set(length_buckets)) if length_buckets else [encoder.num_tokens]
    if buckets[0] < 2 or buckets[-1] > encoder.num_tokens:
        raise ValueError(f"length_buckets={length_buckets} must lie in [2, {encoder.num_tokens}]")
    if buckets[-1] != encoder.num_tokens:
        buckets.append(encoder.num_tokens)
    n, width = len(texts), 1 + encoder.num_tokens
    features = np.zeros((n, width, encoder.dim), np.float32)
    mask = np.zeros((n, width), bool)
    if n == 0:
        return features, mask
    ids_NxL, tmask_NxL, types_NxL = tokenize(
        encoder.tokenizer,
        texts,
        seq_len=encoder.num_tokens,
        max_tokens=encoder.max_tokens,
        lower_case=encoder.spec.do_lower_case,
    )
    lengths_N = tmask_NxL.sum(1)
    # With buckets, similar lengths share a batch; the output order is restored by index.
    order = np.argsort(lengths_N, kind="stable") if len(buckets) > 1 else np.arange(n)
    rows = _padded_batch(n, batch_size)
    pending = None  # the previous batch, fetched only after the next one is dispatched

    def finish(item) -> None:
        idx, feats, fmask, done = item
        features[idx] = np.asarray(feats)[: len(idx)]
        mask[idx] = np.asarray(fmask)[: len(idx)]
        if on_batch is not None:
            on_batch(done)

    for start in range(0, n, rows):
        idx = order[start : start + rows]
        seq_len = next(b for b in buckets if b >= lengths_N[idx].max())
        ids_BxL = np.zeros((rows, seq_len), np.int32)
        tmask_BxL = np.zeros((rows, seq_len), bool)
        types_BxL = np.zeros((rows, seq_len), np.int32)
        ids_BxL[: len(idx)] = ids_NxL[idx, :seq_len]
        tmask_BxL[: len(idx)] = tmask_NxL[idx, :seq_len]
        types_BxL[: len(idx)] = types_NxL[idx, :seq_len]
        tmask_BxL[len(idx) :, 0] = True  # padding rows attend to one token, never to nothing
        feats, fmask = text_features(
            encoder.params,
            jnp.asarray(ids_BxL),
            jnp.asarray(tmask_BxL),
            jnp.asarray(types_BxL),
            config=encoder.spec.bert,
            pooling=encoder.spec.pooling,
            normalize=encoder.spec.normalize,
            num_tokens=encoder.num_tokens,
        )
        if pending is not None:
            finish(pending)
        pending = (idx, feats, fmask, min(start + rows, n))
    finish(pending)
    return features, mask
