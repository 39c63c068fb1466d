"""The tactile sensor model: footprints, physical scaling through F = a S + b, noise, 8 bits.

Checked against independent NumPy geometry and the annotation module's calibration maths.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from vitacphys_jax import annotation
from vitacphys_jax.sim import catalogue, hand, tactile, world

CFG = tactile.TactileConfig()


def _sphere_sdf(radius, centre):
    grid = tactile.taxel_grid()
    d = np.linalg.norm(grid - np.asarray(centre), axis=-1) - radius
    return np.broadcast_to(d, (3, *d.shape)).copy()


def test_taxel_grid_lies_on_the_dome_with_half_millimetre_pitch():
    grid = tactile.taxel_grid()
    assert grid.shape == (60, 40, 3)
    np.testing.assert_allclose(np.linalg.norm(grid, axis=-1), hand.PAD_DOME_RADIUS, rtol=1e-9)
    np.testing.assert_allclose(np.diff(grid[0, :, 1]), 0.0005, rtol=1e-9)
    np.testing.assert_allclose(np.diff(grid[:, 0, 2]), -0.0005, rtol=1e-9)


def test_flat_load_calibrated_reading_recovers_the_force():
    sdf = jnp.asarray(tactile.indenter_sdf(0.006, 3e-4))
    for force in (0.5, 2.0, 8.0, 20.0):
        maps = np.asarray(tactile.pressure_maps(jax.random.key(0), jnp.full((3,), force), sdf, CFG))
        s = annotation.mean_active_reading(maps)
        recovered = np.array(CFG.calib_a) * s + np.array(CFG.calib_b)
        np.testing.assert_allclose(recovered, force, rtol=0.03, atol=0.03)


def test_dead_band_reads_zero():
    sdf = jnp.asarray(tactile.indenter_sdf(0.006, 3e-4))
    below = 0.5 * min(CFG.calib_b)
    maps = np.asarray(tactile.pressure_maps(jax.random.key(1), jnp.full((3,), below), sdf, CFG))
    assert maps.max() == 0


def test_sphere_patch_is_a_disc_that_grows_with_force():
    radius = 0.035
    centre = (hand.PAD_DOME_RADIUS + radius - 2e-4, 0.0, 0.0)  # 0.2 mm overlap at the crown
    sdf = jnp.asarray(_sphere_sdf(radius, centre))
    areas = []
    for force in (0.5, 4.0, 16.0):
        maps = np.asarray(tactile.pressure_maps(jax.random.key(2), jnp.full((3,), force), sdf, CFG))
        active = maps[0] > 0
        areas.append(active.sum())
        rows, cols = np.nonzero(active)
        # A disc centred on the pad: the active region is symmetric about the centre.
        assert abs(rows.mean() - 29.5) < 1.0 and abs(cols.mean() - 19.5) < 1.0
        assert abs(np.ptp(rows) - np.ptp(cols)) <= 2
        # Independent geometry: taxels within reach of the sphere surface. Loaded taxels never
        # lie outside it; at low force the faint rim rounds to zero in 8 bits.
        reach = CFG.reach_m + CFG.reach_per_n * force
        footprint = np.asarray(sdf[0]) < reach
        assert not (active & ~footprint).any()
        assert active.sum() >= (0.9 if force >= 4.0 else 0.6) * footprint.sum()
    assert areas[0] < areas[1] < areas[2]


def test_cylinder_patch_is_a_stripe_along_its_axis():
    grid = tactile.taxel_grid()
    r = 0.033
    # A vertical cylinder (axis along the pad's length) touching the crown.
    cx = hand.PAD_DOME_RADIUS + r - 2e-4
    d = np.hypot(grid[..., 0] - cx, grid[..., 1]) - r
    sdf = jnp.asarray(np.broadcast_to(d, (3, *d.shape)).copy())
    maps = np.asarray(tactile.pressure_maps(jax.random.key(3), jnp.full((3,), 6.0), sdf, CFG))
    active = maps[0] > 0
    width_per_row = active.sum(axis=1)
    # Contact of the dome (curved both ways) with a cylinder (curved across only) is an ellipse
    # elongated along the axis by sqrt(1 + R_dome / R_cyl) (equal gaps at the rim).
    length, width = active.any(axis=1).sum(), active.any(axis=0).sum()
    expected_ratio = np.sqrt(1.0 + hand.PAD_DOME_RADIUS / r)
    assert abs(length / width - expected_ratio) < 0.15 * expected_ratio
    assert width_per_row.argmax() in range(26, 34)
    cols = np.nonzero(active)[1]
    assert abs(cols.mean() - 19.5) < 1.0


def test_noise_quantisation_and_saturation():
    sdf = jnp.asarray(tactile.indenter_sdf(0.006, 3e-4))
    a = jnp.full((3,), 10.0)
    m1 = np.asarray(tactile.pressure_maps(jax.random.key(4), a, sdf, CFG))
    m2 = np.asarray(tactile.pressure_maps(jax.random.key(5), a, sdf, CFG))
    assert m1.dtype == np.uint8 and m1.shape == (3, 60, 40)
    assert (m1 != m2).any()  # temporal noise differs between keys
    assert ((m1 > 0) == (m2 > 0)).all()  # but the footprint is the same
    huge = np.asarray(tactile.pressure_maps(jax.random.key(6), jnp.full((3,), 1e4), sdf, CFG))
    assert huge.max() == 255


def test_stack_pads_order():
    maps = np.zeros((3, 60, 40), np.uint8)
    maps[1, 0, 0] = 7
    stacked = np.asarray(tactile.stack_pads(jnp.asarray(maps)))
    assert stacked.shape == (180, 40) and stacked[60, 0] == 7


def test_footprint_matches_numpy_geometry_in_the_lab():
    spec = next(s for s in catalogue.make_catalogue(0) if s.shape == "box")
    m = world.object_mj_model("human", spec)
    ix = world.index("human")
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    sdf = np.asarray(tactile.footprint_sdf(mjx.put_model(m), mjx.put_data(m, d), ix))
    # NumPy: taxels to world, then signed distance to the jaw-A box (thumb pad).
    pad = ix.pad_geoms[0]
    gbox = ix.jaw_geoms[0][0]
    pts = d.geom_xpos[pad] + tactile.taxel_grid().reshape(-1, 3) @ d.geom_xmat[pad].reshape(3, 3).T
    local = (pts - d.geom_xpos[gbox]) @ d.geom_xmat[gbox].reshape(3, 3)
    q = np.abs(local) - m.geom_size[gbox]
    ref = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    np.testing.assert_allclose(sdf[0].reshape(-1), ref, atol=1e-6)


def test_config_validation():
    with pytest.raises(ValueError, match="calib_a"):
        tactile.TactileConfig(calib_a=(0.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="gamma"):
        tactile.TactileConfig(gamma=0.0)
