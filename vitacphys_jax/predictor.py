"""The ViTacPhys predictor: a batch of windows in, three property predictions out.

    visual  frames, flow --ModalityEncoder--> F_v (B, 14, d)
    tactile frames, flow --ModalityEncoder--> F_t (B, 14, d)
    [MHA(F_v, F_t, F_t) ; MHA(F_t, F_v, F_v)]  --mean over time--> F_vt (B, 2d)
    F_fused = [F_vt ; sigmoid(W_g CA_text) * CA_text],  CA_text = MHA(F_vt, F_text, F_text)
    heads: mass score, friction score (ordinal; or 3 logits each), normalised stiffness

The forward pass is split into `trunk` (everything up to the attention contexts before the output
projections, plus the text keys and values) and `top` (output projections, pooling, text attention
query and gate, heads). The parameters `top` reads are few, so per-task gradients at the last shared
layer (GradNorm) need a backward pass through `top` only; see `TOP_PARAM_PATHS`.

Ablations (`ModelConfig.ablation`): a removed stream is not built, so it is neither computed nor
parameterised, and its batch key is not read. With one stream of a modality removed, the modality's
projection takes the other stream alone. `no_text`: no text branch, F_fused = F_vt. `text_only`: no
visual or tactile streams; the paper does not say what queries the text then, so a learned query
vector of F_vt's width (2d) does, and F_fused is the gated text attention output alone.

The diagnosis ladder's ablations (`config.LADDER_ABLATIONS`) have no visual streams. There is then
no other modality to attend to, so the tactile features attend to themselves through the
tactile-to-visual attention module, F_vt = mean over time of MHA(F_t, F_t, F_t) (B, d): the pooled
vector still leaves through an attention output projection, GradNorm's last shared layer.
"""

from __future__ import annotations

from collections.abc import Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp

from vitacphys_jax.batch_spec import validate_batch
from vitacphys_jax.config import HEAD_TASKS, ModelConfig
from vitacphys_jax.encoders import ModalityEncoder
from vitacphys_jax.fusion import CrossAttention, GatedText
from vitacphys_jax.ordinal import Cutpoints

# Parameters used by `top` (path prefixes in the params tree). Everything else is the trunk's.
TOP_PARAM_PATHS = (
    ("vt_attention", "out"),
    ("tv_attention", "out"),
    ("text", "attention", "query"),
    ("text", "attention", "out"),
    ("text", "gate"),
    ("text_query",),
    ("heads",),
)
# GradNorm's "last shared layer": the layers whose outputs directly form F_fused.
SHARED_PARAM_PATHS = (
    ("vt_attention", "out"),
    ("tv_attention", "out"),
    ("text", "attention", "out"),
    ("text", "gate"),
)


class LearnedQuery(nn.Module):
    """A learned (features,) vector; queries the text when there are no visual-tactile streams."""

    features: int

    @nn.compact
    def __call__(self) -> jax.Array:
        return self.param("query", nn.initializers.normal(1.0), (self.features,), jnp.float32)


class TaskHead(nn.Module):
    """A task head on F_fused: a two-layer GELU MLP (or one linear layer if hidden == 0)."""

    hidden: int
    out: int

    @nn.compact
    def __call__(self, f_BxF: jax.Array) -> jax.Array:
        x = f_BxF
        if self.hidden:
            x = nn.gelu(nn.Dense(self.hidden, name="hidden")(x))
        return nn.Dense(self.out, name="out")(x)


class Heads(nn.Module):
    """Mass, friction and stiffness heads; float32 on float32 F_fused (B, F).

    `f_BxF`: one input for every head, or a mapping task -> its own input (same shape).
    Returns outputs {"mass", "friction": (B,) scores or (B, 3) logits, "stiffness": (B,)} and
    aux {"mass_cutpoints", "friction_cutpoints": (2,)} for the ordinal head.
    """

    config: ModelConfig

    @nn.compact
    def __call__(self, f_BxF: jax.Array | Mapping[str, jax.Array]):
        cfg = self.config
        inputs = f_BxF if isinstance(f_BxF, Mapping) else {t: f_BxF for t in HEAD_TASKS}
        outputs, aux = {}, {}
        for task in ("mass", "friction"):
            if cfg.head == "ordinal":
                outputs[task] = TaskHead(cfg.head_hidden, 1, name=task)(inputs[task])[:, 0]
                aux[f"{task}_cutpoints"] = Cutpoints(name=f"{task}_cutpoints")()
            else:
                outputs[task] = TaskHead(cfg.head_hidden, 3, name=task)(inputs[task])
        outputs["stiffness"] = TaskHead(cfg.head_hidden, 1, name="stiffness")(
            inputs["stiffness"]
        )[:, 0]
        return outputs, aux


class ViTacPhys(nn.Module):
    """The ViTacPhys predictor. `apply(variables, batch, train)` -> (outputs, aux).

    batch: the dict of docs/architecture.md (only the input keys the ablation needs are read):
      rgb (B, 15, 90, 160, 3) uint8, tactile (B, 15, 180, 40, 1) uint8,
      rgb_flow (B, 14, 90, 160, 2), tactile_flow (B, 14, 180, 40, 2), text (B, 257, D),
      text_mask (B, 257) bool.
    outputs: {"mass": (B,), "friction": (B,)} ordinal scores ((B, 3) logits with head="ce") and
      {"stiffness": (B,)} normalised stiffness; float32.
    aux: "visual_features", "tactile_features" (B, 14, d); "vt_attention", "tv_attention"
      (B, H, 14, 14); "f_vt" (B, 2d); "text_attention" (B, H, 1, 257); "text_gate" (B, P);
      "f_fused" (B, F); "mass_cutpoints", "friction_cutpoints" (2,) (whichever exist).
    Variables: "params" and "batch_stats" (ResNet batch norms; mutable when train=True).
    """

    config: ModelConfig

    def setup(self):
        cfg = self.config
        dtype = jnp.bfloat16 if cfg.compute_dtype == "bfloat16" else jnp.float32
        streams = cfg.streams
        encoder = {
            "widths": cfg.resnet_widths,
            "blocks": cfg.resnet_blocks,
            "stream_dim": cfg.stream_dim,
            "model_dim": cfg.model_dim,
            "downscale": cfg.input_downscale,
            "dtype": dtype,
            "rnn_unroll": cfg.rnn_unroll,
            "space_to_depth_stem": cfg.space_to_depth_stem,
            "max_pool_by_slices": cfg.max_pool_by_slices,
            "fused_batch_norm": cfg.fused_batch_norm,
            "max_pool_block_gradient": cfg.max_pool_block_gradient,
            "pooled_inputs": cfg.pooled_inputs,
        }
        if cfg.uses_visual_tactile:
            attention = {
                "num_heads": cfg.num_heads,
                "qkv_features": cfg.model_dim,
                "out_features": cfg.model_dim,
                "dtype": dtype,
            }
            if cfg.uses_visual:
                self.visual = ModalityEncoder(
                    "visual_content" in streams,
                    "visual_motion" in streams,
                    content_dropout=cfg.visual_content_dropout,
                    **{**encoder, "downscale": cfg.visual_downscale},
                )
                self.vt_attention = CrossAttention(**attention)
            self.tactile = ModalityEncoder(
                "tactile_content" in streams,
                "tactile_motion" in streams,
                input_scale=cfg.tactile_input_scale,
                **encoder,
            )
            self.tv_attention = CrossAttention(**attention)
        else:
            self.text_query = LearnedQuery(2 * cfg.model_dim)
        if cfg.uses_text:
            self.text = GatedText(cfg.text_proj_dim, cfg.text_heads, dtype)
        self.dropout = nn.Dropout(cfg.dropout_rate)
        self.heads = Heads(cfg)

    def trunk(self, batch: Mapping[str, jax.Array], train: bool = False):
        """Everything below the output projections.

        Returns (features, aux): features {"vt_context", "tv_context": (B, 14, H, d/H),
        "text_key", "text_value": (B, 257, H', P/H')} (whichever exist), the input of `top`.
        """
        cfg = self.config
        validate_batch(batch, cfg)
        features, aux = {}, {}
        if cfg.uses_visual_tactile:
            streams = cfg.streams
            f_t = self.tactile(
                batch["tactile"] if "tactile_content" in streams else None,
                batch["tactile_flow"] if "tactile_motion" in streams else None,
                train,
            )
            aux["tactile_features"] = f_t
            if cfg.uses_visual:
                f_v = self.visual(
                    batch["rgb"] if "visual_content" in streams else None,
                    batch["rgb_flow"] if "visual_motion" in streams else None,
                    train,
                )
                # Visual queries attend to tactile keys and values, tactile queries to visual ones.
                k_t, v_t = self.vt_attention.keys_values(f_t)
                vt = self.vt_attention.attend(f_v, k_t, v_t)
                features["vt_context"], aux["vt_attention"] = vt
                aux["visual_features"] = f_v
            else:
                f_v = f_t  # no visual streams: the tactile features attend to themselves
            k_v, v_v = self.tv_attention.keys_values(f_v)
            features["tv_context"], aux["tv_attention"] = self.tv_attention.attend(f_t, k_v, v_v)
        if cfg.uses_text:
            features["text_key"], features["text_value"] = self.text.keys_values(batch["text"])
        return features, aux

    def top(
        self, features: Mapping[str, jax.Array], text_mask: jax.Array | None, train: bool = False
    ):
        """From `trunk`'s features (and the (B, 257) text mask) to (outputs, aux)."""
        cfg = self.config
        aux = {}
        parts = []
        if cfg.uses_visual_tactile:
            directions = [self.tv_attention.project(features["tv_context"])]
            if cfg.uses_visual:
                directions.insert(0, self.vt_attention.project(features["vt_context"]))
            f_vt_BxF = jnp.mean(jnp.concatenate(directions, axis=-1), axis=1)
            aux["f_vt"] = f_vt_BxF
            parts.append(f_vt_BxF)
        else:
            b = features["text_key"].shape[0]
            query_F = self.text_query()
            f_vt_BxF = jnp.broadcast_to(query_F, (b, query_F.shape[0]))
        text_cols = None
        if cfg.uses_text:
            text = self.text(f_vt_BxF, features["text_key"], features["text_value"], text_mask)
            aux["text_attention"], aux["text_gate"] = text["attention"], text["gate"]
            gated_BxP = text["gated"]
            width = sum(p.shape[-1] for p in parts)
            text_cols = (width, width + gated_BxP.shape[-1])
            parts.append(gated_BxP)
        f_fused_BxF = jnp.concatenate(parts, axis=-1)
        mask_BxF = None
        if text_cols is not None and train and cfg.text_dropout > 0.0:
            # Whole windows lose their text (no rescaling), as the visual content may. Drawn
            # before the F_fused dropout, whose mask commutes with this one.
            keep_Bx1 = jax.random.bernoulli(
                self.make_rng("dropout"), 1.0 - cfg.text_dropout, (f_fused_BxF.shape[0], 1)
            ).astype(f_fused_BxF.dtype)
            col_F = jnp.arange(f_fused_BxF.shape[-1])
            mask_BxF = jnp.where((col_F >= text_cols[0]) & (col_F < text_cols[1]), keep_Bx1, 1.0)
        aux["f_fused"] = f_fused_BxF if mask_BxF is None else f_fused_BxF * mask_BxF
        f_fused_BxF = self.dropout(f_fused_BxF, deterministic=not train)
        inputs = {task: f_fused_BxF for task in HEAD_TASKS}
        if mask_BxF is not None:
            for task in cfg.text_dropout_tasks:
                inputs[task] = f_fused_BxF * mask_BxF
        outputs, head_aux = self.heads(inputs)
        aux.update(head_aux)
        return outputs, aux

    def __call__(self, batch: Mapping[str, jax.Array], train: bool = False):
        features, trunk_aux = self.trunk(batch, train)
        text_mask = batch["text_mask"] if self.config.uses_text else None
        outputs, aux = self.top(features, text_mask, train)
        return outputs, {**trunk_aux, **aux}
