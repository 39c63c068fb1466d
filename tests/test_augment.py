"""Colour augmentation of the wrist frames against a NumPy re-computation from the same draws."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax import augment


def _draws(key, b):
    """The permutation, gains and offsets colour_jitter draws for a batch of b windows."""
    k_perm, k_gain, k_offset = jax.random.split(key, 3)
    perm = np.asarray(jax.vmap(lambda k: jax.random.permutation(k, 3))(jax.random.split(k_perm, b)))
    gain = np.asarray(
        jax.random.uniform(
            k_gain, (b, 1, 1, 1, 3), minval=1 - augment.GAIN, maxval=1 + augment.GAIN
        )
    )
    offset = np.asarray(
        jax.random.uniform(
            k_offset, (b, 1, 1, 1, 1), minval=-augment.OFFSET, maxval=augment.OFFSET
        )
    )
    return perm, gain, offset


def test_colour_jitter_matches_numpy_and_is_constant_within_a_window():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (4, 15, 6, 8, 3), dtype=np.uint8)
    key = jax.random.key(7)
    got = np.asarray(augment.colour_jitter(key, jnp.asarray(rgb)))
    perm, gain, offset = _draws(key, 4)
    expected = np.empty_like(rgb)
    for b in range(4):
        x = rgb[b][..., perm[b]].astype(np.float64) * gain[b] + offset[b]
        expected[b] = np.clip(np.round(x), 0, 255).astype(np.uint8)
    # float32 against float64 can round a half the other way: allow one count, rarely
    diff = np.abs(got.astype(int) - expected.astype(int))
    assert diff.max() <= 1 and (diff > 0).mean() < 1e-3
    assert got.dtype == np.uint8 and got.shape == rgb.shape
    # every channel permutation is a bijection of the three channels
    assert all(sorted(p) == [0, 1, 2] for p in perm)
    # a constant frame stays constant over time within one window (one draw per window)
    flat = np.full((2, 15, 4, 4, 3), 100, np.uint8)
    out = np.asarray(augment.colour_jitter(key, jnp.asarray(flat)))
    assert (out == out[:, :1]).all()


def test_augment_batch_touches_rgb_only_and_refuses_unknown_modes():
    batch = {
        "rgb": jnp.full((2, 15, 4, 4, 3), 50, jnp.uint8),
        "tactile": jnp.full((2, 15, 4, 4, 1), 9, jnp.uint8),
    }
    out = augment.augment_batch(jax.random.key(0), batch, "colour")
    assert out["tactile"] is batch["tactile"]
    assert augment.augment_batch(jax.random.key(0), batch, "none")["rgb"] is batch["rgb"]
    with pytest.raises(ValueError, match="rgb_augment"):
        augment.augment_batch(jax.random.key(0), batch, "blur")
