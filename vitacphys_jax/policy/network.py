"""The ACT-style CVAE policy network (Zhao et al. 2023, as in `tex:363-373`), Flax linen.

    style encoder (training):  [CLS, proprio, a_t..a_t+k-1] + sinusoid positions, key padding
                               from action_pad --cvae_layers--> CLS --Linear--> mu, logvar
    z = mu + exp(logvar / 2) * eps in training, mu in eval mode with actions, 0 without them
    observation encoder:       [Linear(z), Linear(proprio), (phys: Emb c, Emb m, Emb s, Emb f),
                               (vitacformer: Linear(flatten tactile)), image tokens]
                               --enc_layers--> memory
    image tokens:              ResNet feature map (h, w, C) --1x1 conv--> h*w tokens of width d
    decoder:                   k learned queries (tgt = 0) cross-attending to memory
                               --dec_layers--> LayerNorm(output of layer "last"/"first")
                               --Linear--> actions (B, k, action_dim)

The transformer is DETR's post-norm one: every sub-layer is x = LN(x + Dropout(f(x))), positions
are added to the queries and keys of each attention (never to its values), the FFN is
Linear-ReLU-Dropout-Linear. Non-image encoder tokens get learned positions (ACT's
`additional_pos_embed`), image tokens DETR's normalised 2-D sine embedding. "act" is this network
without the four property tokens (their parameters do not exist). "vitacformer" adds one tactile
token (the (H, 36) window flattened, one Linear, as ViTacFormer) before the image tokens and, in
every encoder layer after self-attention, a bidirectional cross-attention: the tactile token
attends to the image tokens (residual + LN), then the image tokens attend to the updated tactile
token (residual + LN), then the shared FFN; a Linear head on the tactile token's encoder output
predicts the next H frames (B, H, 36).

RNG streams: "dropout" (train=True with dropout > 0) and "latent" (the reparameterisation, in
training when actions are given).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax.encoders import ResNet, downscale, scale_frames
from vitacphys_jax.policy import property_token
from vitacphys_jax.policy.config import PolicyConfig


def sinusoid_table(n: int, d: int) -> np.ndarray:
    """ACT's fixed 1-D positions (n, d) float32: sin / cos of pos / 10000^(2 (j // 2) / d)."""
    pos_N1 = np.arange(n, dtype=np.float64)[:, None]
    j_1D = np.arange(d)[None, :]
    angle_NxD = pos_N1 / np.power(10000.0, 2 * (j_1D // 2) / d)
    table = np.where(j_1D % 2 == 0, np.sin(angle_NxD), np.cos(angle_NxD))
    return table.astype(np.float32)


def sine_position_2d(h: int, w: int, d: int, temperature: float = 10000.0) -> np.ndarray:
    """DETR's normalised 2-D sine positions, (h * w, d) float32 in row-major (y, x) order.

    The first d/2 channels encode the row, the last d/2 the column; coordinates (1..h)/h and
    (1..w)/w are scaled by 2 pi, and within each half the channels alternate sin, cos.
    """
    half = d // 2
    eps = 1e-6
    y_H = np.arange(1, h + 1, dtype=np.float64) / (h + eps) * 2 * np.pi
    x_W = np.arange(1, w + 1, dtype=np.float64) / (w + eps) * 2 * np.pi
    dim_t = np.power(temperature, 2 * (np.arange(half) // 2) / half)

    def encode(c_N):
        a_NxF = c_N[:, None] / dim_t[None, :]
        return np.where(np.arange(half)[None, :] % 2 == 0, np.sin(a_NxF), np.cos(a_NxF))

    pos_y = np.broadcast_to(encode(y_H)[:, None, :], (h, w, half))
    pos_x = np.broadcast_to(encode(x_W)[None, :, :], (h, w, half))
    return np.concatenate([pos_y, pos_x], axis=-1).reshape(h * w, d).astype(np.float32)


class FeedForward(nn.Module):
    """Linear(ffn_dim) - ReLU - Dropout - Linear(d)."""

    d_model: int
    ffn_dim: int
    dropout: float

    @nn.compact
    def __call__(self, x_BxLxD: jax.Array, train: bool) -> jax.Array:
        y = nn.relu(nn.Dense(self.ffn_dim, name="linear1")(x_BxLxD))
        y = nn.Dropout(self.dropout, deterministic=not train)(y)
        return nn.Dense(self.d_model, name="linear2")(y)


class _Residual(nn.Module):
    """Post-norm residual: LN(x + Dropout(y))."""

    dropout: float

    @nn.compact
    def __call__(self, x: jax.Array, y: jax.Array, train: bool) -> jax.Array:
        y = nn.Dropout(self.dropout, deterministic=not train)(y)
        return nn.LayerNorm(epsilon=1e-5, name="norm")(x + y)


def _attention(d_model: int, n_heads: int, dropout: float, train: bool, name: str):
    return nn.MultiHeadDotProductAttention(
        num_heads=n_heads,
        qkv_features=d_model,
        out_features=d_model,
        dropout_rate=dropout,
        deterministic=not train,
        name=name,
    )


class EncoderLayer(nn.Module):
    """DETR post-norm encoder layer; with `fuse`, the vitacformer visual-tactile cross-attention.

    With fuse, the tactile token is x[:, tactile_index] and the image tokens are
    x[:, tactile_index + 1:] (the network puts them last).
    """

    d_model: int
    n_heads: int
    ffn_dim: int
    dropout: float
    fuse: bool = False
    tactile_index: int = 0

    @nn.compact
    def __call__(
        self,
        x_BxLxD: jax.Array,
        pos_BxLxD: jax.Array,
        mask_Bx1x1xL: jax.Array | None,
        train: bool,
    ) -> jax.Array:
        attn = functools.partial(_attention, self.d_model, self.n_heads, self.dropout, train)
        qk = x_BxLxD + pos_BxLxD
        y = attn("self_attn")(qk, qk, x_BxLxD, mask=mask_Bx1x1xL)
        x = _Residual(self.dropout, name="res_self")(x_BxLxD, y, train)
        if self.fuse:
            t = self.tactile_index
            head, tac_Bx1xD, img_BxNxD = x[:, :t], x[:, t : t + 1], x[:, t + 1 :]
            tac_pos, img_pos = pos_BxLxD[:, t : t + 1], pos_BxLxD[:, t + 1 :]
            y = attn("tactile_to_image")(tac_Bx1xD + tac_pos, img_BxNxD + img_pos, img_BxNxD)
            tac_Bx1xD = _Residual(self.dropout, name="res_tactile")(tac_Bx1xD, y, train)
            y = attn("image_to_tactile")(img_BxNxD + img_pos, tac_Bx1xD + tac_pos, tac_Bx1xD)
            img_BxNxD = _Residual(self.dropout, name="res_image")(img_BxNxD, y, train)
            x = jnp.concatenate([head, tac_Bx1xD, img_BxNxD], axis=1)
        y = FeedForward(self.d_model, self.ffn_dim, self.dropout, name="ffn")(x, train)
        return _Residual(self.dropout, name="res_ffn")(x, y, train)


class DecoderLayer(nn.Module):
    """DETR post-norm decoder layer: query self-attention, cross-attention to memory, FFN."""

    d_model: int
    n_heads: int
    ffn_dim: int
    dropout: float

    @nn.compact
    def __call__(
        self,
        tgt_BxKxD: jax.Array,
        query_pos_BxKxD: jax.Array,
        memory_BxLxD: jax.Array,
        memory_pos_BxLxD: jax.Array,
        train: bool,
    ) -> jax.Array:
        attn = functools.partial(_attention, self.d_model, self.n_heads, self.dropout, train)
        qk = tgt_BxKxD + query_pos_BxKxD
        y = attn("self_attn")(qk, qk, tgt_BxKxD)
        x = _Residual(self.dropout, name="res_self")(tgt_BxKxD, y, train)
        y = attn("cross_attn")(x + query_pos_BxKxD, memory_BxLxD + memory_pos_BxLxD, memory_BxLxD)
        x = _Residual(self.dropout, name="res_cross")(x, y, train)
        y = FeedForward(self.d_model, self.ffn_dim, self.dropout, name="ffn")(x, train)
        return _Residual(self.dropout, name="res_ffn")(x, y, train)


class StyleEncoder(nn.Module):
    """ACT's CVAE encoder: (proprio (B, P), actions (B, k, A), pad (B, k) bool) -> mu, logvar."""

    config: PolicyConfig

    @nn.compact
    def __call__(
        self, proprio_BxP: jax.Array, actions_BxKxA: jax.Array, pad_BxK: jax.Array, train: bool
    ) -> tuple[jax.Array, jax.Array]:
        cfg = self.config
        b, k = actions_BxKxA.shape[:2]
        cls_1xD = self.param("cls_embed", nn.initializers.normal(1.0), (1, cfg.d_model))
        cls_Bx1xD = jnp.broadcast_to(cls_1xD[None], (b, 1, cfg.d_model))
        proprio_Bx1xD = nn.Dense(cfg.d_model, name="proprio_proj")(proprio_BxP)[:, None]
        actions_BxKxD = nn.Dense(cfg.d_model, name="action_proj")(actions_BxKxA)
        x = jnp.concatenate([cls_Bx1xD, proprio_Bx1xD, actions_BxKxD], axis=1)
        pos_BxLxD = jnp.broadcast_to(
            jnp.asarray(sinusoid_table(k + 2, cfg.d_model))[None], (b, k + 2, cfg.d_model)
        )
        pad_BxL = jnp.concatenate([jnp.zeros((b, 2), bool), jnp.asarray(pad_BxK, bool)], axis=1)
        mask_Bx1x1xL = ~pad_BxL[:, None, None, :]
        for i in range(cfg.cvae_layers):
            x = EncoderLayer(cfg.d_model, cfg.n_heads, cfg.ffn_dim, cfg.dropout, name=f"layer{i}")(
                x, pos_BxLxD, mask_Bx1x1xL, train
            )
        params_Bx2Z = nn.Dense(2 * cfg.latent_dim, name="latent_params")(x[:, 0])
        return params_Bx2Z[:, : cfg.latent_dim], params_Bx2Z[:, cfg.latent_dim :]


class PropertyEmbedding(nn.Module):
    """The four property tokens (B, 4, d) from indices (B, 4) int32 (`property_token.indices`)."""

    config: PolicyConfig

    @nn.compact
    def __call__(self, props_Bx4: jax.Array) -> jax.Array:
        cfg = self.config
        props_Bx4 = jnp.asarray(props_Bx4, jnp.int32)
        contact_B = props_Bx4[:, 0]
        tokens = [nn.Embed(2, cfg.d_model, name="contact")(contact_B)]
        names = ("mass", "stiffness", "friction")
        for j, (name, size) in enumerate(zip(names, property_token.TABLE_SIZES)):
            idx_B = props_Bx4[:, j + 1]
            if cfg.unknown_encoding == "token":
                tokens.append(nn.Embed(size, cfg.d_model, name=name)(idx_B))
            else:  # "zero": real entries only, multiplied by the contact flag
                idx_B = jnp.clip(idx_B, 0, size - 2)
                emb_BxD = nn.Embed(size - 1, cfg.d_model, name=name)(idx_B)
                tokens.append(emb_BxD * contact_B.astype(emb_BxD.dtype)[:, None])
        return jnp.stack(tokens, axis=1)


class Policy(nn.Module):
    """The grasping policy; see the module docstring.

    `__call__(batch, *, train)`, batch:
      "rgb" (B, H, W, 3) uint8; "proprio" (B, proprio_dim) float32, normalised;
      "props" (B, 4) int32 (method "phys" only); "tactile" (B, tactile_history, tactile_dim)
      float32 (method "vitacformer" only); optionally "actions" (B, k, action_dim) float32,
      normalised, and "action_pad" (B, k) bool (True beyond the episode's end), which switch the
      CVAE encoder on.
    Returns "actions" (B, k, action_dim) float32 (normalised), "mu" and "logvar" (B, latent_dim)
    (zeros without batch["actions"]) and, for "vitacformer", "tactile_next" (B, H, tactile_dim).
    """

    config: PolicyConfig

    @nn.compact
    def __call__(self, batch: Mapping[str, jax.Array], *, train: bool) -> dict[str, jax.Array]:
        cfg = self.config
        d = cfg.d_model
        for key in (
            ("rgb", "proprio")
            + (("props",) if cfg.uses_props else ())
            + (("tactile",) if cfg.uses_tactile else ())
        ):
            if key not in batch:
                raise KeyError(f"method {cfg.method!r} needs batch[{key!r}]")
        rgb = batch["rgb"]
        proprio_BxP = jnp.asarray(batch["proprio"], jnp.float32)
        b = rgb.shape[0]

        # Style latent.
        if "actions" in batch:
            actions = jnp.asarray(batch["actions"], jnp.float32)
            pad = batch.get("action_pad", jnp.zeros(actions.shape[:2], bool))
            mu_BxZ, logvar_BxZ = StyleEncoder(cfg, name="style")(proprio_BxP, actions, pad, train)
            if train:
                eps = jax.random.normal(self.make_rng("latent"), mu_BxZ.shape, mu_BxZ.dtype)
                z_BxZ = mu_BxZ + jnp.exp(0.5 * logvar_BxZ) * eps
            else:
                z_BxZ = mu_BxZ
        else:
            mu_BxZ = logvar_BxZ = z_BxZ = jnp.zeros((b, cfg.latent_dim), jnp.float32)

        # Observation tokens.
        tokens = [
            nn.Dense(d, name="latent_proj")(z_BxZ)[:, None],
            nn.Dense(d, name="proprio_proj")(proprio_BxP)[:, None],
        ]
        if cfg.uses_props:
            tokens.append(PropertyEmbedding(cfg, name="props")(batch["props"]))
        if cfg.uses_tactile:
            tactile = jnp.asarray(batch["tactile"], jnp.float32).reshape(b, -1)
            tokens.append(nn.Dense(d, name="tactile_proj")(tactile)[:, None])
        head_BxExD = jnp.concatenate(tokens, axis=1)
        n_extra = head_BxExD.shape[1]

        backbone = ResNet(cfg.backbone_widths, cfg.backbone_blocks, pooled=False, name="backbone")
        image = scale_frames(rgb, "linear")
        if cfg.image_downscale > 1:
            image = downscale(image[:, None], cfg.image_downscale)[:, 0]
        feat_BxhxwxC = backbone(image, train)
        feat_BxhxwxD = nn.Conv(d, (1, 1), name="input_proj")(feat_BxhxwxC)
        h, w = feat_BxhxwxD.shape[1:3]
        image_BxNxD = feat_BxhxwxD.reshape(b, h * w, d)

        src_BxLxD = jnp.concatenate([head_BxExD, image_BxNxD], axis=1)
        extra_pos_ExD = self.param("extra_pos", nn.initializers.normal(1.0), (n_extra, d))
        pos_LxD = jnp.concatenate([extra_pos_ExD, jnp.asarray(sine_position_2d(h, w, d))], axis=0)
        pos_BxLxD = jnp.broadcast_to(pos_LxD[None], src_BxLxD.shape)

        memory = src_BxLxD
        for i in range(cfg.enc_layers):
            memory = EncoderLayer(
                d,
                cfg.n_heads,
                cfg.ffn_dim,
                cfg.dropout,
                fuse=cfg.uses_tactile,
                tactile_index=n_extra - 1,
                name=f"encoder{i}",
            )(memory, pos_BxLxD, None, train)

        # Action decoder.
        query_KxD = self.param("query_embed", nn.initializers.normal(1.0), (cfg.chunk, d))
        query_pos_BxKxD = jnp.broadcast_to(query_KxD[None], (b, cfg.chunk, d))
        x = jnp.zeros((b, cfg.chunk, d), jnp.float32)
        layer_outputs = []
        for i in range(cfg.dec_layers):
            x = DecoderLayer(d, cfg.n_heads, cfg.ffn_dim, cfg.dropout, name=f"decoder{i}")(
                x, query_pos_BxKxD, memory, pos_BxLxD, train
            )
            layer_outputs.append(x)
        used = layer_outputs[-1] if cfg.dec_layer_used == "last" else layer_outputs[0]
        used = nn.LayerNorm(epsilon=1e-5, name="decoder_norm")(used)
        out = {
            "actions": nn.Dense(cfg.action_dim, name="action_head")(used),
            "mu": mu_BxZ,
            "logvar": logvar_BxZ,
        }
        if cfg.uses_tactile:
            tac_BxD = memory[:, n_extra - 1]
            tac = nn.Dense(cfg.tactile_history * cfg.tactile_dim, name="tactile_head")(tac_BxD)
            out["tactile_next"] = tac.reshape(b, cfg.tactile_history, cfg.tactile_dim)
        return out
