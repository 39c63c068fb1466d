"""Training-time augmentation of the wrist-camera frames (`TrainConfig.rgb_augment`).

In the simulated lab an object's colour is drawn at random from its catalogue entry's candidates,
so colour tells objects apart without telling anything about their mass, stiffness or friction; a
network trained on a few dozen objects can learn each object's colour as a shortcut to its
labels. "colour" breaks it: each training window gets its own random permutation of the RGB
channels, per-channel gains in [1 - GAIN, 1 + GAIN] and one brightness offset in
[-OFFSET, OFFSET] (of the 0-255 range), the same for all 15 frames of the window, so that the
motion within the window (and its precomputed optical flow, which the augmentation leaves alone)
stays consistent. Evaluation never augments.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from vitacphys_jax.config import RGB_AUGMENTS

GAIN = 0.25
OFFSET = 25.0


def colour_jitter(key: jax.Array, rgb_BxTxHxWx3: jax.Array) -> jax.Array:
    """Per window: permuted channels, per-channel gain, brightness offset; uint8 in and out."""
    b = rgb_BxTxHxWx3.shape[0]
    k_perm, k_gain, k_offset = jax.random.split(key, 3)
    perm_Bx3 = jax.vmap(lambda k: jax.random.permutation(k, 3))(jax.random.split(k_perm, b))
    gain = jax.random.uniform(k_gain, (b, 1, 1, 1, 3), minval=1.0 - GAIN, maxval=1.0 + GAIN)
    offset = jax.random.uniform(k_offset, (b, 1, 1, 1, 1), minval=-OFFSET, maxval=OFFSET)
    permuted = jnp.take_along_axis(rgb_BxTxHxWx3, perm_Bx3[:, None, None, None, :], axis=-1)
    x = permuted.astype(jnp.float32) * gain + offset
    return jnp.clip(jnp.round(x), 0.0, 255.0).astype(jnp.uint8)


def augment_batch(key: jax.Array, batch: Mapping[str, jax.Array], mode: str) -> dict:
    """The batch with its "rgb" frames augmented by `mode` (one of RGB_AUGMENTS)."""
    if mode not in RGB_AUGMENTS:
        raise ValueError(f"rgb_augment must be one of {RGB_AUGMENTS}, got {mode!r}")
    out = dict(batch)
    if mode == "colour" and "rgb" in batch:
        out["rgb"] = colour_jitter(key, batch["rgb"])
    return out
