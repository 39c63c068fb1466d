"""Visual-tactile encoders (paper: "Visual-Tactile Encoders").

Per modality, a content stream encodes sampled frames and a motion stream encodes flow fields; each
is a ResNet (basic blocks, NHWC) followed by a projection. Content and motion features are
concatenated, projected to `model_dim` and run through a GRU that returns every hidden state:
F (B, 14, model_dim). The time axis is folded into the batch for the ResNets, so each stream is one
batched convolution stack and the only loop over time is the GRU's scan.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from vitacphys_jax import batch_norm, pooling
from vitacphys_jax.config import POOL_FORMS


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions with batch norm and an identity (or 1x1)
    shortcut."""

    features: int
    strides: int = 1
    dtype: Any = jnp.float32
    fused_batch_norm: bool = False

    @nn.compact
    def __call__(self, x_NxHxWxC: jax.Array, train: bool) -> jax.Array:
        conv = functools.partial(nn.Conv, use_bias=False, dtype=self.dtype)
        norm = _batch_norm(self.fused_batch_norm, train, self.dtype)
        y = conv(self.features, (3, 3), (self.strides, self.strides), padding=((1, 1), (1, 1)))(
            x_NxHxWxC
        )
        y = nn.relu(norm()(y))
        y = conv(self.features, (3, 3), padding=((1, 1), (1, 1)))(y)
        # Zero-initialised last scale: every block starts as the identity (Goyal et al. 2017),
        # which keeps the deep stacks trainable at the paper's small learning rate.
        y = norm(scale_init=nn.initializers.zeros)(y)
        shortcut = x_NxHxWxC
        if shortcut.shape != y.shape:
            shortcut = conv(self.features, (1, 1), (self.strides, self.strides), name="shortcut")(
                shortcut
            )
            shortcut = norm(name="shortcut_norm")(shortcut)
        return nn.relu(shortcut + y)


def _batch_norm(fused: bool, train: bool, dtype: Any):
    """The ResNets' batch norm (momentum 0.9, epsilon 1e-5): flax's, or `batch_norm.BatchNorm`."""
    layer = batch_norm.BatchNorm if fused else nn.BatchNorm
    return functools.partial(
        layer, use_running_average=not train, momentum=0.9, epsilon=1e-5, dtype=dtype
    )


def stem_space_to_depth(x_NxHxWxC: jax.Array, kernel_7x7xCxF: jax.Array) -> jax.Array:
    """The ResNet stem, a 7x7 stride-2 convolution with padding 3, as a 4x4 stride-1 convolution.

    Padding by 3 and folding each 2x2 pixel block into channels turns the strided 7x7 convolution
    over C channels into a dense 4x4 one over 4C channels (the kernel zero-padded to 8x8 and folded
    alike): the same sums, but GPU convolution kernels run the few-channel stems (C = 1, 2, 3)
    several times faster in this form. H and W must be even. (N, H, W, C) -> (N, H/2, W/2, F).
    """
    n, h, w, c = x_NxHxWxC.shape
    f = kernel_7x7xCxF.shape[-1]
    if kernel_7x7xCxF.shape[:3] != (7, 7, c) or h % 2 or w % 2:
        raise ValueError(
            f"space-to-depth stem needs a (7, 7, {c}, F) kernel and even H, W; got kernel "
            f"{kernel_7x7xCxF.shape} on input {x_NxHxWxC.shape}"
        )
    x = jnp.pad(x_NxHxWxC, ((0, 0), (3, 3), (3, 3), (0, 0)))
    hh, ww = (h + 6) // 2, (w + 6) // 2
    x = x.reshape(n, hh, 2, ww, 2, c).transpose(0, 1, 3, 2, 4, 5).reshape(n, hh, ww, 4 * c)
    k = jnp.pad(kernel_7x7xCxF, ((0, 1), (0, 1), (0, 0), (0, 0)))
    k = k.reshape(4, 2, 4, 2, c, f).transpose(0, 2, 1, 3, 4, 5).reshape(4, 4, 4 * c, f)
    return jax.lax.conv_general_dilated(
        x, k, (1, 1), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
    )


def max_pool_3x3_s2(x_NxHxWxC: jax.Array) -> jax.Array:
    """3x3 stride-2 max pooling with padding 1, as the maximum of nine strided slices.

    The forward values are nn.max_pool's. The gradient differs only at ties, which it splits
    evenly (nn.max_pool's select-and-scatter gives it all to one element); after a ReLU the ties
    are at zero, where the ReLU passes no gradient anyway. On GPUs the backward pass is a fused
    elementwise kernel instead of a slow scatter. (N, H, W, C) -> (N, ceil(H/2), ceil(W/2), C).
    """
    _, h, w, _ = x_NxHxWxC.shape
    ho, wo = (h - 1) // 2 + 1, (w - 1) // 2 + 1
    x = jnp.pad(x_NxHxWxC, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-jnp.inf)
    out = None
    for di in range(3):
        for dj in range(3):
            part = x[:, di : di + 2 * ho - 1 : 2, dj : dj + 2 * wo - 1 : 2]
            out = part if out is None else jnp.maximum(out, part)
    return out


def relu_max_pool(x_NxHxWxC: jax.Array, form: str) -> jax.Array:
    """The ResNet's ReLU and 3x3 stride-2 max pool (padding 1) in one of POOL_FORMS.

    "reduce_window": flax's `max_pool`; "slices": `max_pool_3x3_s2` (the `max_pool_by_slices`
    setting); "blocks": `pooling.max_pool_3x3_s2` (`max_pool_block_gradient`), with the ReLU
    after the pool, which gives the same values since the ReLU commutes with the max, on a
    quarter of the elements. (N, H, W, C) -> (N, ceil(H/2), ceil(W/2), C).
    """
    if form == "reduce_window":
        return nn.max_pool(nn.relu(x_NxHxWxC), (3, 3), (2, 2), padding=((1, 1), (1, 1)))
    if form == "slices":
        return max_pool_3x3_s2(nn.relu(x_NxHxWxC))
    if form == "blocks":
        return nn.relu(pooling.max_pool_3x3_s2(x_NxHxWxC))
    raise ValueError(f"unknown pool form {form!r}; expected one of {POOL_FORMS}")


class Stem(nn.Module):
    """7x7 stride-2 convolution without bias (padding 3), optionally computed by space-to-depth.

    Its parameter is the 7x7 kernel either way ("kernel", as nn.Conv names it, with nn.Conv's
    initialiser), so the two forms are interchangeable on the same parameters.
    """

    features: int
    space_to_depth: bool = False
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x_NxHxWxC: jax.Array) -> jax.Array:
        c = x_NxHxWxC.shape[-1]
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(), (7, 7, c, self.features), jnp.float32
        )
        x, kernel = x_NxHxWxC.astype(self.dtype), kernel.astype(self.dtype)
        if self.space_to_depth and x.shape[1] % 2 == 0 and x.shape[2] % 2 == 0:
            return stem_space_to_depth(x, kernel)
        return jax.lax.conv_general_dilated(
            x, kernel, (2, 2), ((3, 3), (3, 3)), dimension_numbers=("NHWC", "HWIO", "NHWC")
        )


class ResNet(nn.Module):
    """ResNet of basic blocks on (N, H, W, C) images -> (N, widths[-1]) pooled features.

    widths (64, 128, 256, 512) with blocks (2, 2, 2, 2) is ResNet-18: a 7x7 stride-2 stem, a 3x3
    stride-2 max pool, four stages (stride 2 from the second on), global average pooling.
    With `pooled=False` the global average is skipped and the last stage's feature map
    (N, h, w, widths[-1]) float32 is returned (the policy's image tokens; 3x5 for a 90x160 input
    through four stages); the parameters are the same either way.
    """

    widths: tuple[int, ...]
    blocks: tuple[int, ...]
    dtype: Any = jnp.float32
    space_to_depth_stem: bool = False
    max_pool_by_slices: bool = False
    fused_batch_norm: bool = False
    max_pool_block_gradient: bool = False
    pooled: bool = True

    @nn.compact
    def __call__(self, x_NxHxWxC: jax.Array, train: bool) -> jax.Array:
        x = Stem(self.widths[0], self.space_to_depth_stem, self.dtype, name="stem")(x_NxHxWxC)
        x = _batch_norm(self.fused_batch_norm, train, self.dtype)(name="stem_norm")(x)
        if self.max_pool_block_gradient:  # takes precedence over max_pool_by_slices
            pool = "blocks"
        else:
            pool = "slices" if self.max_pool_by_slices else "reduce_window"
        x = relu_max_pool(x, pool)
        for stage, (width, num_blocks) in enumerate(zip(self.widths, self.blocks)):
            for block in range(num_blocks):
                strides = 2 if stage > 0 and block == 0 else 1
                x = BasicBlock(
                    width,
                    strides,
                    self.dtype,
                    self.fused_batch_norm,
                    name=f"stage{stage}_block{block}",
                )(x, train)
        if not self.pooled:
            return x.astype(jnp.float32)
        return jnp.mean(x.astype(jnp.float32), axis=(1, 2))


def scale_frames(frames_uint8: jax.Array, scale: str) -> jax.Array:
    """8-bit readings to float32 in [0, 1]: x / 255 ("linear", the paper's), or
    log(1 + x) / log(256) ("log"), which spreads the faint end (a 2-5 N grip reads 8-20 counts
    of 255) over a third of the range instead of a twentieth."""
    x = frames_uint8.astype(jnp.float32)
    if scale == "linear":
        return x / 255.0
    if scale == "log":
        return jnp.log1p(x) / jnp.log(256.0)
    raise ValueError(f"unknown input scale {scale!r}; expected 'linear' or 'log'")


def downscale(x_NxTxHxWxC: jax.Array, factor: int) -> jax.Array:
    """Average-pool the two spatial axes of (N, T, H, W, C) by an integer factor (no overlap)."""
    if factor == 1:
        return x_NxTxHxWxC
    n, t, h, w, c = x_NxTxHxWxC.shape
    if h % factor or w % factor:
        raise ValueError(f"frames of size {h}x{w} are not divisible by input_downscale={factor}")
    x = x_NxTxHxWxC.reshape(n, t, h // factor, factor, w // factor, factor, c)
    return jnp.mean(x, axis=(3, 5))


def pool_content(frames_NxTxHxWxC: jax.Array, factor: int, scale: str = "linear") -> jax.Array:
    """What a content stream feeds its ResNet: uint8 frames scaled (`scale_frames`) and
    average-pooled by `factor`, float32 (N, T, H/factor, W/factor, C)."""
    return downscale(scale_frames(frames_NxTxHxWxC, scale), factor).astype(jnp.float32)


def pool_motion(flow_NxTxHxWx2: jax.Array, factor: int) -> jax.Array:
    """What a motion stream feeds its ResNet: flow in pixels of the full-size frame, pooled by
    `factor` and divided by it (pooling shrinks pixels by the same factor), float32."""
    return downscale(flow_NxTxHxWx2.astype(jnp.float32), factor) / factor


class Stream(nn.Module):
    """One stream: a ResNet on every time step, then a projection.

    (B, T, H, W, C) -> (B, T, out_dim).
    """

    widths: tuple[int, ...]
    blocks: tuple[int, ...]
    out_dim: int
    dtype: Any = jnp.float32
    space_to_depth_stem: bool = False
    max_pool_by_slices: bool = False
    fused_batch_norm: bool = False
    max_pool_block_gradient: bool = False

    @nn.compact
    def __call__(self, x_BxTxHxWxC: jax.Array, train: bool) -> jax.Array:
        b, t = x_BxTxHxWxC.shape[:2]
        x_NxHxWxC = x_BxTxHxWxC.reshape(b * t, *x_BxTxHxWxC.shape[2:])
        resnet = ResNet(
            self.widths,
            self.blocks,
            self.dtype,
            self.space_to_depth_stem,
            self.max_pool_by_slices,
            self.fused_batch_norm,
            self.max_pool_block_gradient,
            name="resnet",
        )
        feat_NxC = resnet(x_NxHxWxC, train)
        feat_BxTxC = feat_NxC.reshape(b, t, -1)
        return nn.relu(nn.Dense(self.out_dim, dtype=self.dtype, name="proj")(feat_BxTxC))


class ModalityEncoder(nn.Module):
    """Content and/or motion stream of one modality, joint projection and GRU.

    Inputs: frames (B, 15, H, W, C) uint8 and flow (B, 14, H, W, 2) in pixels per frame pair; either
    may be None when its stream is removed (and must be None exactly then). The first frame's
    content is never encoded: content and motion align on the 14 later steps.
    Returns F (B, 14, model_dim) float32, the GRU's hidden state at every step.
    `content_dropout`: in training, the probability that a window's content features are zeroed
    (a "dropout" rng is then needed). `input_scale`: how frames become floats (`scale_frames`).
    `pooled_inputs`: frames and flow arrive as `pool_content` / `pool_motion` made them (float32,
    pooled by `downscale`), so the encoder does not scale or pool them again.

    The call is three pieces, also usable alone (`method=`): `encode_content` and
    `encode_motion`, the per-step streams (B, T, ...) -> (B, T, stream_dim), and `fuse`, the
    rest. A stream encodes every step on its own (its batch norms run on their running
    statistics outside training), so a step's features do not depend on the other steps of the
    window: the streaming predictor encodes each frame and flow pair once and keeps the features.
    """

    use_content: bool
    use_motion: bool
    widths: tuple[int, ...]
    blocks: tuple[int, ...]
    stream_dim: int
    model_dim: int
    downscale: int = 1
    dtype: Any = jnp.float32
    rnn_unroll: int = 1
    space_to_depth_stem: bool = False
    max_pool_by_slices: bool = False
    fused_batch_norm: bool = False
    max_pool_block_gradient: bool = False
    content_dropout: float = 0.0
    input_scale: str = "linear"
    pooled_inputs: bool = False

    def setup(self):
        if not (self.use_content or self.use_motion):
            raise ValueError("a modality encoder needs at least one of its two streams")
        stream = functools.partial(
            Stream,
            self.widths,
            self.blocks,
            self.stream_dim,
            self.dtype,
            self.space_to_depth_stem,
            self.max_pool_by_slices,
            self.fused_batch_norm,
            self.max_pool_block_gradient,
        )
        # The attribute names are the parameter names of the compact form this replaced
        # ("content", "motion", "proj", "gru"), so that existing checkpoints load.
        if self.use_content:
            self.content = stream()
        if self.use_motion:
            self.motion = stream()
        self.proj = nn.Dense(self.model_dim, dtype=self.dtype)
        # The cell is the encoder's child "gru" (nn.RNN holds no parameters of its own).
        self.gru = nn.GRUCell(self.model_dim, dtype=self.dtype, param_dtype=jnp.float32)
        self.rnn = nn.RNN(self.gru, unroll=self.rnn_unroll)

    def encode_content(self, frames_BxTxHxWxC: jax.Array, train: bool = False) -> jax.Array:
        """The content stream on T frames (uint8, or pooled with `pooled_inputs`): (B, T,
        stream_dim) in the compute dtype. No content dropout (that is `fuse`'s)."""
        content = frames_BxTxHxWxC
        if not self.pooled_inputs:
            content = pool_content(content, self.downscale, self.input_scale)
        return self.content(content.astype(self.dtype), train)

    def encode_motion(self, flow_BxTxHxWx2: jax.Array, train: bool = False) -> jax.Array:
        """The motion stream on T flow fields (pixels, or pooled with `pooled_inputs`): (B, T,
        stream_dim) in the compute dtype."""
        motion = flow_BxTxHxWx2
        if not self.pooled_inputs:
            motion = pool_motion(motion, self.downscale)
        return self.motion(motion.astype(self.dtype), train)

    def fuse(
        self, content_BxTxS: jax.Array | None, motion_BxTxS: jax.Array | None, train: bool = False
    ) -> jax.Array:
        """From the streams' features (None exactly for a removed stream) to F (B, T, model_dim)
        float32: content dropout in training, concatenation, projection, GRU."""
        if (content_BxTxS is None) == self.use_content or (motion_BxTxS is None) == self.use_motion:
            raise ValueError(
                f"the encoder has content={self.use_content}, motion={self.use_motion}: pass "
                "features for exactly those streams"
            )
        parts = []
        if self.use_content:
            if train and self.content_dropout > 0.0:
                # Whole windows lose their content features (no rescaling): the joint projection
                # must then predict from the motion stream and the other modality alone.
                keep = jax.random.bernoulli(
                    self.make_rng("dropout"),
                    1.0 - self.content_dropout,
                    (content_BxTxS.shape[0], 1, 1),
                )
                content_BxTxS = content_BxTxS * keep.astype(content_BxTxS.dtype)
            parts.append(content_BxTxS)
        if self.use_motion:
            parts.append(motion_BxTxS)
        z_BxTxD = self.proj(jnp.concatenate(parts, axis=-1))
        return self.rnn(z_BxTxD).astype(jnp.float32)

    def __call__(self, frames: jax.Array | None, flow: jax.Array | None, train: bool) -> jax.Array:
        # Dropped before the ResNet, not after: identical result, a fifteenth less work.
        content = self.encode_content(frames[:, 1:], train) if self.use_content else None
        motion = self.encode_motion(flow, train) if self.use_motion else None
        return self.fuse(content, motion, train)
