"""Multimodal fusion (paper: "Multimodal Fusion and Prediction").

`CrossAttention` is multi-head dot-product attention of a query sequence over a key/value sequence,
split into three methods so that the predictor can cut it at the output projection:
`keys_values` (K, V projections), `attend` (Q projection, softmax, context) and `project` (output
projection). The output projections of both visual-tactile directions and of the text attention,
with the text gate W_g, are the layers whose outputs directly form F_fused: GradNorm's "last shared
layer". `GatedText` holds the text branch:

    F_text  = LN(W_text F_text_in)                       (B, L, text_proj_dim)
    CA_text = MHA(F_vt, F_text, F_text)                  (B, text_proj_dim)
    gated   = sigmoid(W_g CA_text) * CA_text
"""

from __future__ import annotations

import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


class CrossAttention(nn.Module):
    """Multi-head cross-attention with separately callable stages.

    Attributes:
      num_heads: H.
      qkv_features: total width of queries, keys and values (H * head_dim).
      out_features: width of the output projection.
    """

    num_heads: int
    qkv_features: int
    out_features: int
    dtype: Any = jnp.float32

    def setup(self):
        head_dim = self.qkv_features // self.num_heads
        self.query = nn.DenseGeneral((self.num_heads, head_dim), dtype=self.dtype)
        # No key bias: it adds q.b to every logit of a query alike, which the softmax ignores, so
        # its gradient is zero up to rounding and Adam would only move it by noise.
        self.key = nn.DenseGeneral((self.num_heads, head_dim), use_bias=False, dtype=self.dtype)
        self.value = nn.DenseGeneral((self.num_heads, head_dim), dtype=self.dtype)
        self.out = nn.DenseGeneral(self.out_features, axis=(-2, -1), dtype=self.dtype)

    def keys_values(self, kv_BxLxD: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(B, L, D) -> keys and values, each (B, L, H, head_dim)."""
        kv = kv_BxLxD.astype(self.dtype)
        return self.key(kv), self.value(kv)

    def attend(
        self,
        q_BxQxD: jax.Array,
        k_BxLxHxK: jax.Array,
        v_BxLxHxK: jax.Array,
        mask_BxL: jax.Array | None = None,
    ) -> tuple[jax.Array, jax.Array]:
        """Context (B, Q, H, head_dim) and attention weights (B, H, Q, L); masked keys get weight 0.

        Logits and softmax are float32 whatever the compute dtype.
        """
        q_BxQxHxK = self.query(q_BxQxD.astype(self.dtype))
        scale = 1.0 / math.sqrt(q_BxQxHxK.shape[-1])
        logits_BxHxQxL = (
            jnp.einsum("bqhk,blhk->bhql", q_BxQxHxK, k_BxLxHxK, preferred_element_type=jnp.float32)
            * scale
        )
        if mask_BxL is not None:
            logits_BxHxQxL = jnp.where(
                mask_BxL[:, None, None, :], logits_BxHxQxL, jnp.finfo(jnp.float32).min
            )
        weights_BxHxQxL = jax.nn.softmax(logits_BxHxQxL, axis=-1)
        context = jnp.einsum("bhql,blhk->bqhk", weights_BxHxQxL.astype(self.dtype), v_BxLxHxK)
        return context, weights_BxHxQxL

    def project(self, context_BxQxHxK: jax.Array) -> jax.Array:
        """(B, Q, H, head_dim) -> (B, Q, out_features) float32."""
        return self.out(context_BxQxHxK).astype(jnp.float32)

    def __call__(self, q_BxQxD, kv_BxLxD, mask_BxL=None):
        """Full attention: (output (B, Q, out_features), weights (B, H, Q, L))."""
        k, v = self.keys_values(kv_BxLxD)
        context, weights = self.attend(q_BxQxD, k, v, mask_BxL)
        return self.project(context), weights


class GatedText(nn.Module):
    """Text projection with LayerNorm, cross-attention queried by F_vt, and the sigmoid gate."""

    proj_dim: int
    num_heads: int
    dtype: Any = jnp.float32

    def setup(self):
        self.proj = nn.Dense(self.proj_dim, dtype=self.dtype)
        self.norm = nn.LayerNorm(dtype=jnp.float32)
        self.attention = CrossAttention(self.num_heads, self.proj_dim, self.proj_dim, self.dtype)
        self.gate = nn.Dense(self.proj_dim, dtype=self.dtype)

    def keys_values(self, text_BxLxD: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Frozen text features (B, L, D) -> projected, normalised keys and values."""
        tokens_BxLxP = self.norm(self.proj(text_BxLxD.astype(self.dtype)).astype(jnp.float32))
        return self.attention.keys_values(tokens_BxLxP)

    def __call__(
        self, query_BxF: jax.Array, k: jax.Array, v: jax.Array, mask_BxL: jax.Array
    ) -> dict[str, jax.Array]:
        """Gated attention of one query vector per window over the text tokens.

        Returns {"gated": (B, proj_dim), "gate": (B, proj_dim), "attention": (B, H, 1, L)}.
        """
        context, weights = self.attention.attend(query_BxF[:, None, :], k, v, mask_BxL)
        ca_BxP = self.attention.project(context)[:, 0, :]
        gate_BxP = jax.nn.sigmoid(self.gate(ca_BxP).astype(jnp.float32))
        return {"gated": gate_BxP * ca_BxP, "gate": gate_BxP, "attention": weights}
