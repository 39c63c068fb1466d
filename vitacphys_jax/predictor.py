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

Across the other cut, after the per-step streams (each a ResNet and a projection applied to every
frame or flow field on its own): `encode_streams` gives a window batch's stream features
{stream: (B, 14, stream_dim)}, `encode_step` those of single frames and flow fields (B, stream_dim),
and `from_features` runs the rest (joint projections, GRUs, attentions, text, heads) on gathered
(B, 14, stream_dim) sequences. `__call__` is `from_features(encode_streams(batch))`, and `trunk`
`trunk_from_features(encode_streams(batch))`: one copy of each piece. The streaming predictor
(vitacphys_jax.deploy.predictor_stream) encodes each new frame and flow pair once with
`encode_step` and keeps the features; outside training the streams' batch norms use their running
statistics, so a step's features do not depend on the rest of its window or batch.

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

from vitacphys_jax.batch_spec import NUM_FLOWS, validate_batch
from vitacphys_jax.config import HEAD_TASKS, ModelConfig
from vitacphys_jax.encoders import ModalityEncoder
from vitacphys_jax.fusion import CrossAttention, GatedText
from vitacphys_jax.ordinal import Cutpoints

# The batch key each stream reads (content: frames 1..14 of the window; motion: its 14 flows).
STREAM_INPUTS = {
    "visual_content": "rgb",
    "visual_motion": "rgb_flow",
    "tactile_content": "tactile",
    "tactile_motion": "tactile_flow",
}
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

    def _encoder(self, stream: str) -> ModalityEncoder:
        return self.visual if stream.startswith("visual") else self.tactile

    def encode_streams(
        self, batch: Mapping[str, jax.Array], train: bool = False
    ) -> dict[str, jax.Array]:
        """The per-step stream features of a batch of windows: {stream: (B, 14, stream_dim)} in
        the compute dtype, for each of `config.streams` (content of sampled frames 1..14, motion
        of the 14 flow fields). Not validated: `trunk` and `__call__` check the batch first."""
        features = {}
        for stream in self.config.streams:
            x = batch[STREAM_INPUTS[stream]]
            if stream.endswith("_content"):
                features[stream] = self._encoder(stream).encode_content(x[:, 1:], train)
            else:
                features[stream] = self._encoder(stream).encode_motion(x, train)
        return features

    def encode_step(
        self, step: Mapping[str, jax.Array], train: bool = False
    ) -> dict[str, jax.Array]:
        """Stream features of single time steps: {stream: (B, stream_dim)}, the rows that
        `encode_streams` gives for those frames or flow fields within a window.

        step: per-step inputs under the batch's keys without the time axis, rgb (B, 90, 160, 3),
        tactile (B, 180, 40, 1) uint8, rgb_flow (B, 90, 160, 2), tactile_flow (B, 180, 40, 2)
        (pooled as the batch's with `pooled_inputs`). Every stream of `config.streams` whose key
        is present is encoded; a key may be left out to skip its stream (a frame without a new
        flow pair), and keys of removed streams are not read.
        """
        features = {}
        for stream in self.config.streams:
            key = STREAM_INPUTS[stream]
            if key not in step:
                continue
            x = step[key][:, None]
            if stream.endswith("_content"):
                features[stream] = self._encoder(stream).encode_content(x, train)[:, 0]
            else:
                features[stream] = self._encoder(stream).encode_motion(x, train)[:, 0]
        return features

    def trunk_from_features(
        self,
        stream_features: Mapping[str, jax.Array],
        text: jax.Array | None = None,
        train: bool = False,
    ):
        """`trunk` after the streams: from {stream: (B, 14, stream_dim)} (`encode_streams`'s,
        exactly the streams of `config.streams`) and the text (B, 257, D) (None without text)
        to (features, aux) as `trunk`'s."""
        cfg = self.config
        _check_features(stream_features, cfg)
        features, aux = {}, {}
        if cfg.uses_visual_tactile:
            f_t = self.tactile.fuse(
                stream_features.get("tactile_content"),
                stream_features.get("tactile_motion"),
                train,
            )
            aux["tactile_features"] = f_t
            if cfg.uses_visual:
                f_v = self.visual.fuse(
                    stream_features.get("visual_content"),
                    stream_features.get("visual_motion"),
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
            if text is None:
                raise ValueError(f"ablation={cfg.ablation!r} reads the text: pass text")
            features["text_key"], features["text_value"] = self.text.keys_values(text)
        return features, aux

    def trunk(self, batch: Mapping[str, jax.Array], train: bool = False):
        """Everything below the output projections.

        Returns (features, aux): features {"vt_context", "tv_context": (B, 14, H, d/H),
        "text_key", "text_value": (B, 257, H', P/H')} (whichever exist), the input of `top`.
        """
        validate_batch(batch, self.config)
        return self.trunk_from_features(self.encode_streams(batch, train), batch.get("text"), train)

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
        keep_Bx1 = None
        if text_cols is not None and train and cfg.text_dropout > 0.0:
            # Whole windows lose their text (no rescaling), as the visual content may. Drawn
            # before the F_fused dropout, whose mask commutes with this one.
            keep_Bx1 = jax.random.bernoulli(
                self.make_rng("dropout"), 1.0 - cfg.text_dropout, (f_fused_BxF.shape[0], 1)
            ).astype(f_fused_BxF.dtype)

        def without_text(f_BxF):
            return f_BxF.at[:, text_cols[0] : text_cols[1]].multiply(keep_Bx1)

        aux["f_fused"] = f_fused_BxF if keep_Bx1 is None else without_text(f_fused_BxF)
        f_fused_BxF = self.dropout(f_fused_BxF, deterministic=not train)
        inputs = dict.fromkeys(HEAD_TASKS, f_fused_BxF)
        if keep_Bx1 is not None:
            inputs.update(dict.fromkeys(cfg.text_dropout_tasks, without_text(f_fused_BxF)))
        outputs, head_aux = self.heads(inputs)
        aux.update(head_aux)
        return outputs, aux

    def from_features(
        self,
        stream_features: Mapping[str, jax.Array],
        text: jax.Array | None = None,
        text_mask: jax.Array | None = None,
        train: bool = False,
    ):
        """The network after the streams: {stream: (B, 14, stream_dim)} (`encode_streams`'s or
        gathered rows of `encode_step`'s), text (B, 257, D) and text_mask (B, 257) (None without
        text) -> (outputs, aux) as `__call__`'s."""
        features, trunk_aux = self.trunk_from_features(stream_features, text, train)
        outputs, aux = self.top(features, text_mask if self.config.uses_text else None, train)
        return outputs, {**trunk_aux, **aux}

    def __call__(self, batch: Mapping[str, jax.Array], train: bool = False):
        validate_batch(batch, self.config)
        return self.from_features(
            self.encode_streams(batch, train), batch.get("text"), batch.get("text_mask"), train
        )


def _check_features(stream_features: Mapping[str, jax.Array], cfg: ModelConfig) -> None:
    """Refuse stream features of other streams or shapes than the configuration's (at trace
    time, naming the stream)."""
    if set(stream_features) != set(cfg.streams):
        raise KeyError(
            f"stream features of {sorted(stream_features)}; the model with "
            f"ablation={cfg.ablation!r} reads {sorted(cfg.streams)}"
        )
    sizes = set()
    for stream, x in stream_features.items():
        if x.ndim != 3 or x.shape[1:] != (NUM_FLOWS, cfg.stream_dim):
            raise ValueError(
                f"stream features {stream!r} have shape {tuple(x.shape)}; expected "
                f"(B, {NUM_FLOWS}, {cfg.stream_dim})"
            )
        sizes.add(x.shape[0])
    if len(sizes) > 1:
        raise ValueError(f"stream features disagree on the batch size B: {sorted(sizes)}")
