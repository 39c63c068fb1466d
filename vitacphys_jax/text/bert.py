"""The BERT encoder (Devlin et al.) as a Flax Linen module, for frozen inference.

The parameter tree mirrors the Hugging Face ``BertModel`` layout (``embeddings``, ``layer_<i>`` with
``attention``/``intermediate``/``output``) so that `vitacphys_jax.text.weights` converts a
``model.safetensors`` file by renaming and transposing, never by reshaping semantics. Dropout is
absent on purpose: the encoder is only ever used frozen, so the forward pass is deterministic.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

_ACTIVATIONS = {
    # Hugging Face "gelu" is the exact erf form; "gelu_new" / "gelu_pytorch_tanh" the tanh form.
    "gelu": lambda x: jax.nn.gelu(x, approximate=False),
    "gelu_new": lambda x: jax.nn.gelu(x, approximate=True),
    "gelu_pytorch_tanh": lambda x: jax.nn.gelu(x, approximate=True),
    "relu": jax.nn.relu,
}
_DTYPES = ("float32", "bfloat16", "float16")


@dataclasses.dataclass(frozen=True)
class BertConfig:
    """Architecture of a BERT encoder (the fields of a Hugging Face ``config.json``).

    ``dtype`` is the compute dtype; parameters stay float32. float32 is what the parity check
    against the reference implementation uses; bfloat16 is an option for accelerators.
    """

    vocab_size: int = 30522
    hidden_size: int = 384
    num_layers: int = 6
    num_heads: int = 12
    intermediate_size: int = 1536
    max_position_embeddings: int = 512
    type_vocab_size: int = 2
    layer_norm_eps: float = 1e-12
    hidden_act: str = "gelu"
    dtype: str = "float32"

    def __post_init__(self):
        for name in (
            "vocab_size",
            "hidden_size",
            "num_layers",
            "num_heads",
            "intermediate_size",
            "max_position_embeddings",
            "type_vocab_size",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"BertConfig.{name} must be a positive integer, got {value!r}")
        if self.hidden_size % self.num_heads:
            raise ValueError(
                f"BertConfig.hidden_size={self.hidden_size} is not divisible by "
                f"num_heads={self.num_heads}"
            )
        if not self.layer_norm_eps > 0:
            raise ValueError(f"BertConfig.layer_norm_eps must be > 0, got {self.layer_norm_eps!r}")
        if self.hidden_act not in _ACTIVATIONS:
            raise ValueError(
                f"BertConfig.hidden_act={self.hidden_act!r} is not supported; "
                f"expected one of {sorted(_ACTIVATIONS)}"
            )
        if self.dtype not in _DTYPES:
            raise ValueError(f"BertConfig.dtype={self.dtype!r}; expected one of {_DTYPES}")

    @property
    def head_dim(self) -> int:
        return self.hidden_size // self.num_heads


# Named presets. `minilm_l6` is all-MiniLM-L6-v2 (D = 384); `bert_base` is the paper's 768-d size.
MINILM_L6 = BertConfig()
BERT_BASE = BertConfig(hidden_size=768, num_layers=12, num_heads=12, intermediate_size=3072)
TINY = BertConfig(
    vocab_size=97,
    hidden_size=32,
    num_layers=2,
    num_heads=4,
    intermediate_size=64,
    max_position_embeddings=64,
)
PRESETS = {"minilm_l6": MINILM_L6, "bert_base": BERT_BASE, "tiny": TINY}


def _layer_norm(config: BertConfig, name: str) -> nn.LayerNorm:
    # The two-pass variance matches the reference implementation to float32 rounding; the fast
    # E[x^2] - E[x]^2 form loses digits on activations with a large mean.
    return nn.LayerNorm(
        epsilon=config.layer_norm_eps,
        use_fast_variance=False,
        dtype=config.dtype,
        name=name,
    )


class _SelfAttention(nn.Module):
    config: BertConfig

    @nn.compact
    def __call__(self, x_BxLxD: jax.Array, mask_BxL: jax.Array) -> jax.Array:
        cfg = self.config
        b, length, _ = x_BxLxD.shape

        def heads(name: str) -> jax.Array:
            y_BxLxD = nn.Dense(cfg.hidden_size, dtype=cfg.dtype, name=name)(x_BxLxD)
            return y_BxLxD.reshape(b, length, cfg.num_heads, cfg.head_dim)

        q_BxLxNxH, k_BxLxNxH, v_BxLxNxH = heads("query"), heads("key"), heads("value")
        # Padded keys are hidden from every query; padded queries still compute (their outputs
        # are discarded by the caller's mask), which keeps the shapes static.
        ctx_BxLxNxH = jax.nn.dot_product_attention(
            q_BxLxNxH, k_BxLxNxH, v_BxLxNxH, mask=mask_BxL[:, None, None, :]
        )
        ctx_BxLxD = ctx_BxLxNxH.reshape(b, length, cfg.hidden_size)
        out_BxLxD = nn.Dense(cfg.hidden_size, dtype=cfg.dtype, name="output")(ctx_BxLxD)
        return _layer_norm(cfg, "LayerNorm")(out_BxLxD + x_BxLxD)


class _Layer(nn.Module):
    config: BertConfig

    @nn.compact
    def __call__(self, x_BxLxD: jax.Array, mask_BxL: jax.Array) -> jax.Array:
        cfg = self.config
        a_BxLxD = _SelfAttention(cfg, name="attention")(x_BxLxD, mask_BxL)
        h_BxLxF = nn.Dense(cfg.intermediate_size, dtype=cfg.dtype, name="intermediate")(a_BxLxD)
        h_BxLxF = _ACTIVATIONS[cfg.hidden_act](h_BxLxF)
        out_BxLxD = nn.Dense(cfg.hidden_size, dtype=cfg.dtype, name="output")(h_BxLxF)
        return _layer_norm(cfg, "LayerNorm")(out_BxLxD + a_BxLxD)


class _Embeddings(nn.Module):
    config: BertConfig

    @nn.compact
    def __call__(self, ids_BxL: jax.Array, type_ids_BxL: jax.Array) -> jax.Array:
        cfg = self.config
        length = ids_BxL.shape[1]
        word_BxLxD = nn.Embed(cfg.vocab_size, cfg.hidden_size, name="word_embeddings")(ids_BxL)
        pos_LxD = nn.Embed(
            cfg.max_position_embeddings, cfg.hidden_size, name="position_embeddings"
        )(jnp.arange(length))
        type_BxLxD = nn.Embed(cfg.type_vocab_size, cfg.hidden_size, name="token_type_embeddings")(
            type_ids_BxL
        )
        x_BxLxD = word_BxLxD + pos_LxD[None] + type_BxLxD
        return _layer_norm(cfg, "LayerNorm")(x_BxLxD).astype(cfg.dtype)


class BertEncoder(nn.Module):
    """BERT encoder: token ids in, last hidden states out.

    Args (of ``__call__``):
      ids_BxL: (B, L) int32 token ids, L <= max_position_embeddings.
      mask_BxL: (B, L) bool, True for real tokens (padding keys are never attended to).
      type_ids_BxL: optional (B, L) int32 segment ids; zeros when omitted (single sentences).

    Returns:
      (B, L, D) float32 last hidden states; rows at padded positions are not meaningful.
    """

    config: BertConfig

    @nn.compact
    def __call__(
        self,
        ids_BxL: jax.Array,
        mask_BxL: jax.Array,
        type_ids_BxL: jax.Array | None = None,
    ) -> jax.Array:
        cfg = self.config
        if ids_BxL.ndim != 2 or mask_BxL.shape != ids_BxL.shape:
            raise ValueError(
                f"BertEncoder expects ids (B, L) and mask (B, L); got {ids_BxL.shape} and "
                f"{mask_BxL.shape}"
            )
        if ids_BxL.shape[1] > cfg.max_position_embeddings:
            raise ValueError(
                f"sequence length {ids_BxL.shape[1]} exceeds max_position_embeddings="
                f"{cfg.max_position_embeddings}"
            )
        if type_ids_BxL is None:
            type_ids_BxL = jnp.zeros_like(ids_BxL)
        mask_BxL = mask_BxL.astype(bool)
        x_BxLxD = _Embeddings(cfg, name="embeddings")(ids_BxL, type_ids_BxL)
        for i in range(cfg.num_layers):
            x_BxLxD = _Layer(cfg, name=f"layer_{i}")(x_BxLxD, mask_BxL)
        return x_BxLxD.astype(jnp.float32)


def init_params(config: BertConfig, key: jax.Array, seq_len: int = 8) -> Any:
    """Random parameters with the layout `weights.load_bert_params` produces (for tests)."""
    ids_BxL = jnp.zeros((1, seq_len), jnp.int32)
    return jax.jit(BertEncoder(config).init)(key, ids_BxL, jnp.ones((1, seq_len), bool))["params"]
