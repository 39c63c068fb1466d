"""The ResNet stem's 3x3 stride-2 max pool with a hand-written backward pass (a GPU speed setting).

Padded by one -inf row and column in front (and enough behind), the input viewed as 2x2 blocks,
`(N, A, 2, B, 2, C)` with A = Ho + 1 and B = Wo + 1, is a free reshape, and output window
(j, k) covers block rows j (both parities) and j + 1 (parity 0), and the same for columns. So
each of the nine window offsets is a plain slice of the block view, and the backward pass is:
for each offset, the upstream gradient where that element equals its window's maximum (divided
by how many elements of the window do: ties share the gradient evenly), shifted back by at most
one block. Automatic differentiation of the maximum of nine strided slices reaches the same
gradient (up to tie splitting) through a chain of eight selects and nine interior-padded
transposes, which XLA fuses into the preceding batch norm's backward reduction; on a GPU that
reduction is the slowest kernel of the paper preset's step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Window offset 0, 1, 2 along an axis -> (block shift, parity) in the 2x2 block view.
_OFFSETS = ((0, 0), (0, 1), (1, 0))


def _out_size(n: int) -> int:
    return (n - 1) // 2 + 1


def _blocks(x_NxHxWxC: jax.Array) -> jax.Array:
    """(N, H, W, C) -> (N, Ho + 1, 2, Wo + 1, 2, C), -inf padded: one row/column in front."""
    n, h, w, c = x_NxHxWxC.shape
    ho, wo = _out_size(h), _out_size(w)
    pad = ((0, 0), (1, 2 * ho + 1 - h), (1, 2 * wo + 1 - w), (0, 0))
    x = jnp.pad(x_NxHxWxC, pad, constant_values=-jnp.inf)
    return x.reshape(n, ho + 1, 2, wo + 1, 2, c)


def _window_views(blocks: jax.Array) -> list[list[jax.Array]]:
    """The nine (N, Ho, Wo, C) slices of the block view, [row offset][column offset]."""
    ho, wo = blocks.shape[1] - 1, blocks.shape[3] - 1
    return [
        [blocks[:, sr : sr + ho, pr, sc : sc + wo, pc] for sc, pc in _OFFSETS]
        for sr, pr in _OFFSETS
    ]


@jax.custom_vjp
def max_pool_3x3_s2(x_NxHxWxC: jax.Array) -> jax.Array:
    """3x3 stride-2 max pooling with padding 1: (N, H, W, C) -> (N, ceil(H/2), ceil(W/2), C).

    The values are `flax.linen.max_pool`'s; the gradient is its gradient wherever a window's
    maximum is unique, and is split evenly over the tied elements where it is not.
    """
    out = None
    for row in _window_views(_blocks(x_NxHxWxC)):
        for part in row:
            out = part if out is None else jnp.maximum(out, part)
    return out


def _fwd(x_NxHxWxC):
    y = max_pool_3x3_s2(x_NxHxWxC)
    return y, (x_NxHxWxC, y)


def _bwd(residuals, g_NxHoxWoxC):
    x, y = residuals
    n, h, w, c = x.shape
    views = _window_views(_blocks(x))
    hits = [[v == y for v in row] for row in views]
    count = sum(m.astype(jnp.float32) for row in hits for m in row)
    share = (g_NxHoxWoxC.astype(jnp.float32) / count).astype(g_NxHoxWoxC.dtype)
    # parts[pr][pc]: the gradient of the block-view elements of parity (pr, pc), (N, A, B, C).
    parts = [[None, None], [None, None]]
    for (sr, pr), row in zip(_OFFSETS, hits):
        for (sc, pc), hit in zip(_OFFSETS, row):
            grad = jnp.where(hit, share, jnp.zeros_like(share))
            grad = jnp.pad(grad, ((0, 0), (sr, 1 - sr), (sc, 1 - sc), (0, 0)))
            parts[pr][pc] = grad if parts[pr][pc] is None else parts[pr][pc] + grad
    blocks = jnp.stack([jnp.stack(parts[pr], axis=3) for pr in (0, 1)], axis=2)
    ho, wo = y.shape[1], y.shape[2]
    full = blocks.reshape(n, 2 * ho + 2, 2 * wo + 2, c)
    return (full[:, 1 : 1 + h, 1 : 1 + w],)


max_pool_3x3_s2.defvjp(_fwd, _bwd)
