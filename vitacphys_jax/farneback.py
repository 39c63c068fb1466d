"""Farneback optical flow in JAX: OpenCV's `calcOpticalFlowFarneback` (flags 0) as a pure,
jittable and vmappable function, so that the flow of a closed loop or a streaming tick can run
on the accelerator beside the networks instead of through a host callback.

It follows OpenCV's algorithm step by step (Farneback 2003 as implemented in OpenCV's video
module), because the model is trained on OpenCV's flow (`vitacphys_jax.flow`, the flow cache) and
must see the same fields when deployed:

- the pyramid: as many levels as `levels` asks while the coarsest stays at least 32 pixels on
  each side (OpenCV's rule, so the 60x40 tactile pads get one level and the 160x90 wrist frame
  two); each level blurs the image with OpenCV's Gaussian for that scale (reflect-101 border),
  resizes it bilinearly (half-pixel centres) and starts from the coarser level's flow, resized
  and divided by `pyr_scale`;
- the polynomial expansion: a quadratic fitted around every pixel with Gaussian weights over a
  (2 poly_n + 1)^2 window (replicated border), as OpenCV's separable filters;
- the displacement update: both expansions compared at the current flow (the next image's
  coefficients sampled bilinearly there; OpenCV's border down-weighting of the five outer
  pixels), box-blurred over `winsize` (replicated border) and solved per pixel, `iterations`
  times.

Float32 throughout (OpenCV sums some terms in double), so the fields agree with OpenCV's to
rounding, not bitwise; tests/test_farneback.py measures the difference.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax.flow import DEFAULT_FLOW, PAD_H, FarnebackParams, FlowConfig

MIN_LEVEL_SIZE = 32  # OpenCV: no pyramid level with a side under 32 pixels
# OpenCV's weights of the five outer rows and columns in the displacement equations.
BORDER_WEIGHTS = (0.14, 0.14, 0.4472, 0.4472, 0.4472)
# getGaussianKernel's fixed kernels for sigma <= 0 (OpenCV 5 tabulates sizes up to 9; larger
# sizes take sigma from the size).
_SMALL_GAUSSIANS = {
    1: (1.0,),
    3: (0.25, 0.5, 0.25),
    5: (0.0625, 0.25, 0.375, 0.25, 0.0625),
    7: (0.03125, 0.109375, 0.21875, 0.28125, 0.21875, 0.109375, 0.03125),
    9: tuple(n / 256 for n in (4, 13, 30, 51, 60, 51, 30, 13, 4)),
}


def _round(x: float) -> int:
    """cvRound: to the nearest integer, halves to even."""
    return int(np.rint(x))


def gaussian_kernel(ksize: int, sigma: float) -> np.ndarray:
    """`(ksize,)` float32 taps of `cv2.getGaussianKernel(ksize, sigma)`."""
    if sigma <= 0 and ksize in _SMALL_GAUSSIANS:
        return np.asarray(_SMALL_GAUSSIANS[ksize], np.float32)
    if sigma <= 0:
        sigma = ((ksize - 1) * 0.5 - 1) * 0.3 + 0.8
    x = np.arange(ksize, dtype=np.float64) - (ksize - 1) * 0.5
    g = np.exp(-(x**2) / (2 * sigma**2))
    return (g / g.sum()).astype(np.float32)


def level_shapes(shape_HW: tuple[int, int], params: FarnebackParams) -> list[tuple[int, float]]:
    """[(k, scale)] of the pyramid levels OpenCV uses for an image of `shape_HW`, coarsest
    first."""
    h, w = shape_HW
    levels, scale = 0, 1.0
    while levels < params.levels:
        scale *= params.pyr_scale
        if w * scale < MIN_LEVEL_SIZE or h * scale < MIN_LEVEL_SIZE:
            break
        levels += 1
    out = []
    for k in range(levels, -1, -1):
        s = 1.0
        for _ in range(k):
            s *= params.pyr_scale
        out.append((k, s))
    return out


def _filter_1d(x: jax.Array, taps: np.ndarray, axis: int, mode: str) -> jax.Array:
    """Correlation of `x` with odd-length `taps` along `axis` (jnp.pad `mode` at the border)."""
    r = len(taps) // 2
    pad = [(0, 0)] * x.ndim
    pad[axis] = (r, r)
    padded = jnp.pad(x, pad, mode=mode)
    n = x.shape[axis]
    out = 0.0
    for i, t in enumerate(taps):
        out = out + float(t) * jax.lax.slice_in_dim(padded, i, i + n, axis=axis)
    return out


def gaussian_blur(img_HW: jax.Array, ksize: int, sigma: float) -> jax.Array:
    """`cv2.GaussianBlur(img, (ksize, ksize), sigma, sigma)` of a float32 image (reflect-101)."""
    taps = gaussian_kernel(ksize, sigma)
    return _filter_1d(_filter_1d(img_HW, taps, 1, "reflect"), taps, 0, "reflect")


def _linear_axis(n_src: int, n_dst: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV's INTER_LINEAR taps along one axis: (index0, index1, weight of index1)."""
    scale = 1.0 / (n_dst / n_src)
    f = ((np.arange(n_dst) + 0.5) * scale - 0.5).astype(np.float32)
    i0 = np.floor(f).astype(np.int64)
    w = f - i0
    low, high = i0 < 0, i0 >= n_src - 1
    w[low | high] = 0.0
    i0 = np.clip(i0, 0, n_src - 1)
    return i0, np.minimum(i0 + 1, n_src - 1), w.astype(np.float32)


def resize_linear(x: jax.Array, h: int, w: int) -> jax.Array:
    """`cv2.resize(x, (w, h), interpolation=INTER_LINEAR)` of an `(H, W, ...)` float array."""
    if x.shape[:2] == (h, w):
        return x
    extra = (1,) * (x.ndim - 2)
    i0, i1, wy = _linear_axis(x.shape[0], h)
    x = x[i0] * (1 - wy).reshape(-1, 1, *extra) + x[i1] * wy.reshape(-1, 1, *extra)
    j0, j1, wx = _linear_axis(x.shape[1], w)
    return x[:, j0] * (1 - wx).reshape(1, -1, *extra) + x[:, j1] * wx.reshape(1, -1, *extra)


@functools.cache
def _poly_kernels(n: int, sigma: float):
    """OpenCV's FarnebackPrepareGaussian: the taps g, x g, x^2 g over [-n, n] (float32) and the
    four entries of the inverted normal matrix the expansion needs."""
    if sigma < np.finfo(np.float32).eps:
        sigma = n * 0.3
    x = np.arange(-n, n + 1)
    g = np.exp(-(x**2) / (2 * sigma * sigma)).astype(np.float32)
    g = (g * (1.0 / g.astype(np.float64).sum())).astype(np.float32)
    xg, xxg = (x * g).astype(np.float32), (x * x * g).astype(np.float32)
    gd, xd = g.astype(np.float64), x.astype(np.float64)
    gg = np.outer(gd, gd)  # [y, x]
    yy, xx = np.meshgrid(xd, xd, indexing="ij")
    G = np.zeros((6, 6))
    G[0, 0] = gg.sum()
    G[1, 1] = (gg * xx**2).sum()
    G[3, 3] = (gg * xx**4).sum()
    G[5, 5] = (gg * xx**2 * yy**2).sum()
    G[2, 2] = G[0, 3] = G[0, 4] = G[3, 0] = G[4, 0] = G[1, 1]
    G[4, 4] = G[3, 3]
    G[3, 4] = G[4, 3] = G[5, 5]
    inv = np.linalg.inv(G)
    return g[n:], xg[n:], xxg[n:], inv[1, 1], inv[0, 3], inv[3, 3], inv[5, 5]


def poly_expansion(img_HW: jax.Array, n: int, sigma: float) -> jax.Array:
    """`(H, W, 5)` coefficients (y, x, y^2, x^2, xy; OpenCV's order, the constant dropped) of the
    quadratic fitted around each pixel (OpenCV's FarnebackPolyExp, replicated border)."""
    g, xg, xxg, ig11, ig03, ig33, ig55 = _poly_kernels(n, float(sigma))
    h, w = img_HW.shape
    rows = jnp.pad(img_HW, ((n, n), (0, 0)), mode="edge")

    def row(k):
        return rows[n + k : n + k + h]

    v0, v1, v2 = img_HW * g[0], 0.0, 0.0
    for k in range(1, n + 1):
        up, down = row(-k), row(k)
        v0 = v0 + g[k] * (up + down)
        v1 = v1 + xg[k] * (down - up)
        v2 = v2 + xxg[k] * (up + down)
    v0, v1, v2 = (jnp.pad(v, ((0, 0), (n, n)), mode="edge") for v in (v0, v1, v2))

    def col(v, k):
        return v[:, n + k : n + k + w]

    b1, b3, b5 = col(v0, 0) * g[0], col(v1, 0) * g[0], col(v2, 0) * g[0]
    b2 = b4 = b6 = 0.0
    for k in range(1, n + 1):
        right, left = col(v0, k), col(v0, -k)
        b1 = b1 + (right + left) * g[k]
        b4 = b4 + (right + left) * xxg[k]
        b2 = b2 + (right - left) * xg[k]
        b3 = b3 + (col(v1, k) + col(v1, -k)) * g[k]
        b6 = b6 + (col(v1, k) - col(v1, -k)) * xg[k]
        b5 = b5 + (col(v2, k) + col(v2, -k)) * g[k]
    f = np.float32
    return jnp.stack(
        [
            b3 * f(ig11),
            b2 * f(ig11),
            b1 * f(ig03) + b5 * f(ig33),
            b1 * f(ig03) + b4 * f(ig33),
            b6 * f(ig55),
        ],
        axis=-1,
    )


def _border_scale(h: int, w: int) -> np.ndarray:
    def axis(n):
        s = np.ones(n, np.float32)
        for i, b in enumerate(BORDER_WEIGHTS):
            if i < n:
                s[i] *= b
                s[n - 1 - i] *= b
        return s

    return axis(h)[:, None] * axis(w)[None, :]


def update_matrices(r0: jax.Array, r1: jax.Array, flow_HW2: jax.Array) -> jax.Array:
    """`(H, W, 5)` terms of the displacement equations at the current flow (OpenCV's
    FarnebackUpdateMatrices): G11, G12, G22, h1, h2 per pixel."""
    h, w = flow_HW2.shape[:2]
    dx, dy = flow_HW2[..., 0], flow_HW2[..., 1]
    fx = jnp.arange(w, dtype=jnp.float32)[None, :] + dx
    fy = jnp.arange(h, dtype=jnp.float32)[:, None] + dy
    x1, y1 = jnp.floor(fx), jnp.floor(fy)
    ax, ay = (fx - x1)[..., None], (fy - y1)[..., None]
    x1, y1 = x1.astype(jnp.int32), y1.astype(jnp.int32)
    inside = (x1 >= 0) & (x1 < w - 1) & (y1 >= 0) & (y1 < h - 1)
    xc, yc = jnp.clip(x1, 0, w - 2), jnp.clip(y1, 0, h - 2)
    sample = (
        (1 - ax) * (1 - ay) * r1[yc, xc]
        + ax * (1 - ay) * r1[yc, xc + 1]
        + (1 - ax) * ay * r1[yc + 1, xc]
        + ax * ay * r1[yc + 1, xc + 1]
    )
    s2, s3, s4, s5, s6 = (sample[..., i] for i in range(5))
    r4 = jnp.where(inside, (r0[..., 2] + s4) * 0.5, r0[..., 2])
    r5 = jnp.where(inside, (r0[..., 3] + s5) * 0.5, r0[..., 3])
    r6 = jnp.where(inside, (r0[..., 4] + s6) * 0.25, r0[..., 4] * 0.5)
    r2 = (r0[..., 0] - jnp.where(inside, s2, 0.0)) * 0.5 + r4 * dy + r6 * dx
    r3 = (r0[..., 1] - jnp.where(inside, s3, 0.0)) * 0.5 + r6 * dy + r5 * dx
    scale = _border_scale(h, w)
    r2, r3, r4, r5, r6 = (r * scale for r in (r2, r3, r4, r5, r6))
    g11, g12, g22 = r4 * r4 + r6 * r6, (r4 + r5) * r6, r5 * r5 + r6 * r6
    return jnp.stack([g11, g12, g22, r4 * r2 + r6 * r3, r6 * r2 + r5 * r3], axis=-1)


def solve_flow(m_HW5: jax.Array, winsize: int) -> jax.Array:
    """`(H, W, 2)` flow from the box-blurred equations (OpenCV's FarnebackUpdateFlow_Blur: a
    `winsize` window, replicated border, 1e-3 added to the determinant)."""
    half = winsize // 2
    taps = np.ones(2 * half + 1, np.float32)
    blurred = _filter_1d(_filter_1d(m_HW5, taps, 0, "edge"), taps, 1, "edge")
    g11, g12, g22, h1, h2 = (blurred[..., i] / (winsize * winsize) for i in range(5))
    idet = 1.0 / (g11 * g22 - g12 * g12 + 1e-3)
    return jnp.stack([(g11 * h2 - g12 * h1) * idet, (g22 * h1 - g12 * h2) * idet], axis=-1)


@functools.partial(jax.jit, static_argnames="params")
def farneback(prev_HW: jax.Array, next_HW: jax.Array, params: FarnebackParams) -> jax.Array:
    """`(H, W, 2)` float32 flow (dx, dy) from one gray image to the next, as
    `vitacphys_jax.flow.farneback` (OpenCV) computes it; uint8 or float images, any leading
    batch through vmap."""
    if params.flags != 0:
        raise ValueError(f"flags={params.flags}: only OpenCV's default flags (0) are implemented")
    h, w = prev_HW.shape
    images = [jnp.asarray(x, jnp.float32) for x in (prev_HW, next_HW)]
    flow = None
    for k, scale in level_shapes((h, w), params):
        sigma = (1.0 / scale - 1.0) * 0.5
        ksize = max(_round(sigma * 5) | 1, 3)
        lh, lw = _round(h * scale), _round(w * scale)
        if flow is None:
            flow = jnp.zeros((lh, lw, 2), jnp.float32)
        else:
            flow = resize_linear(flow, lh, lw) * np.float32(1.0 / params.pyr_scale)
        r0, r1 = (
            poly_expansion(
                resize_linear(gaussian_blur(x, ksize, sigma), lh, lw),
                params.poly_n,
                params.poly_sigma,
            )
            for x in images
        )
        m = update_matrices(r0, r1, flow)
        for i in range(params.iterations):
            flow = solve_flow(m, params.winsize)
            if i < params.iterations - 1:
                m = update_matrices(r0, r1, flow)
    return flow


def to_gray(rgb_HW3: jax.Array) -> jax.Array:
    """`(H, W)` uint8 gray of `(H, W, 3)` uint8 RGB, bit for bit `cv2.cvtColor(.., RGB2GRAY)`
    (OpenCV 5's fixed-point weights 9798, 19235, 3735 of 2^15, rounded; OpenCV 4 used 14-bit
    ones, 4899, 9617, 1868, which round about one colour in 400 differently; tests compare
    against the installed OpenCV)."""
    c = jnp.asarray(rgb_HW3).astype(jnp.int32)
    gray = (c[..., 0] * 9798 + c[..., 1] * 19235 + c[..., 2] * 3735 + (1 << 14)) >> 15
    return gray.astype(jnp.uint8)


def rgb_pair_flow(prev_rgb_HW3, next_rgb_HW3, config: FlowConfig = DEFAULT_FLOW) -> jax.Array:
    """`(H, W, 2)` float16 wrist-camera flow of two RGB frames: `vitacphys_jax.flow.rgb_pair_flow`
    of their `to_gray`, on the device."""
    flow = farneback(to_gray(prev_rgb_HW3), to_gray(next_rgb_HW3), config.rgb)
    return flow.astype(jnp.float16)


def tactile_pair_flow(prev_HW, next_HW, config: FlowConfig = DEFAULT_FLOW) -> jax.Array:
    """`(180, 40, 2)` float16 tactile flow of two stacked maps, per pad as
    `vitacphys_jax.flow.tactile_pair_flow`, on the device."""
    if not config.tactile_per_pad:
        return farneback(prev_HW, next_HW, config.tactile).astype(jnp.float16)
    h, w = prev_HW.shape
    pads = h // PAD_H

    def split(x):
        return jnp.reshape(x, (pads, PAD_H, w))

    flow = jax.vmap(lambda a, b: farneback(a, b, config.tactile))(split(prev_HW), split(next_HW))
    return jnp.reshape(flow, (h, w, 2)).astype(jnp.float16)
