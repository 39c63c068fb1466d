"""The wrist-camera ray caster against MuJoCo's own C ray casting (mj_ray), and its shading."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from vitacphys_jax.sim import camera, catalogue, world

pytestmark = pytest.mark.mjx


def _scene(spec, jaw=(0.0, 0.0)):
    """A lab state with the hand open above `spec` and the wrist camera looking at it."""
    m = world.object_mj_model("human", spec)
    ix = world.index("human")
    d = mujoco.MjData(m)
    d.qpos[ix.object_qpos : ix.object_qpos + 3] = (0.005, -0.004, spec.half[2])
    d.qpos[ix.object_qpos + 3 : ix.object_qpos + 7] = (np.cos(0.2), 0, 0, np.sin(0.2))
    d.qpos[list(ix.wrist_qpos)] = (0.0, 0.0, 2 * spec.half[2] + 0.05, 0.25)
    d.qpos[list(ix.hand_qpos)] = (0.05, -0.3, -0.25, -0.25, 1.0, 1.0)
    d.qpos[list(ix.jaw_qpos)] = jaw
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    return m, d


def _pose_args(m, d, geoms, last):
    """The drawn geoms' poses and sizes, the camera pose, then `last` (jaws or visibility)."""
    return (
        jnp.asarray(d.geom_xpos[geoms]),
        jnp.asarray(d.geom_xmat[geoms].reshape(-1, 3, 3)),
        jnp.asarray(m.geom_size[geoms]),
        jnp.asarray(d.cam_xpos[0]),
        jnp.asarray(d.cam_xmat[0].reshape(3, 3)),
        jnp.asarray(last),
    )


@pytest.fixture(scope="module")
def caster():
    lay = camera.layout("human")
    geoms = np.array(lay.geoms)

    @jax.jit
    def run(xpos, xmat, size, cam_pos, cam_mat, visible):
        ext = camera._extent(np.asarray(lay.types), size)
        rays = jnp.asarray(camera.pixel_rays(lay.fovy)) @ cam_mat.T
        t, hit, _ = camera.cast(lay, xpos, xmat, ext, jnp.zeros_like(ext), visible, cam_pos, rays)
        return t, hit, rays

    return lay, geoms, run


@pytest.mark.parametrize("object_id", ["mug_ceramic", "cereal_box", "orange", "water_half"])
def test_hits_match_mj_ray(caster, object_id):
    _, geoms, run = caster
    spec = next(s for s in catalogue.make_catalogue(0) if s.object_id == object_id)
    m, d = _scene(spec)
    visible = m.geom_rgba[geoms, 3] > 0
    t, hit, rays = run(*_pose_args(m, d, geoms, visible))
    t, hit, rays = np.asarray(t), np.asarray(hit), np.asarray(rays, np.float64)
    mine = np.where(t < camera.T_MAX, geoms[hit], -1)
    group = np.zeros(6, np.uint8)
    group[[0, 1, 2]] = 1
    gid = np.zeros(1, np.int32)
    ref_id = np.empty(len(rays), int)
    ref_t = np.empty(len(rays))
    for p, ray in enumerate(rays):
        ref_t[p] = mujoco.mj_ray(m, d, d.cam_xpos[0], ray, group, 1, -1, gid)
        ref_id[p] = gid[0]
    # mj_ray also tests the invisible (alpha 0) specks of unused visual slots; they are tiny and
    # inside the object, so any disagreement is at silhouettes, a few pixels at most.
    tie = np.abs(t - ref_t) < 1e-6 * np.maximum(ref_t, 1.0)  # coincident surfaces: either is right
    same = (mine == ref_id) | ((ref_id >= 0) & (mine >= 0) & tie)
    assert same.mean() > 0.995, f"{(~same).sum()} of {len(same)} pixels disagree"
    both = same & (ref_id >= 0) & (mine >= 0)
    np.testing.assert_allclose(t[both], ref_t[both], rtol=2e-4, atol=2e-5)
    # The object is in view.
    object_geoms = set(world.index("human").slot_geoms.values())
    assert np.isin(mine, list(object_geoms)).mean() > 0.02


def test_squeezed_object_looks_narrower():
    spec = next(s for s in catalogue.make_catalogue(0) if s.object_id == "ball_soft")
    lay = camera.layout("human")
    geoms = np.array(lay.geoms)
    mats = jax.tree_util.tree_map(lambda x: x[0], camera.materials("human", [spec]))
    main = world.index("human").slot_geoms["vis_main_ell"]
    counts = []
    for jaw in ((0.0, 0.0), (0.006, 0.006)):
        m, d = _scene(spec, jaw)
        img_args = _pose_args(m, d, geoms, jaw)
        ext = camera._extent(np.asarray(lay.types), img_args[2])
        ext, off = camera.deform_sizes(lay, ext, jnp.zeros_like(ext), img_args[5])
        rays = jnp.asarray(camera.pixel_rays(lay.fovy)) @ img_args[4].T
        t, hit, _ = camera.cast(
            lay, img_args[0], img_args[1], ext, off, mats.rgba[:, 3] > 0, img_args[3], rays
        )
        counts.append(
            int((np.asarray(geoms)[np.asarray(hit)][np.asarray(t) < camera.T_MAX] == main).sum())
        )
        img = np.asarray(camera.render(lay, *img_args, mats))
        assert img.shape == (90, 160, 3) and img.dtype == np.uint8
    assert counts[1] < 0.9 * counts[0]


def test_render_is_deterministic_and_shaded():
    spec = catalogue.make_catalogue(0)[0]
    lay = camera.layout("human")
    geoms = np.array(lay.geoms)
    m, d = _scene(spec)
    mats = jax.tree_util.tree_map(lambda x: x[0], camera.materials("human", [spec]))
    args = _pose_args(m, d, geoms, np.zeros(2))
    a = np.asarray(camera.render(lay, *args, mats))
    b = np.asarray(camera.render(lay, *args, mats))
    assert np.array_equal(a, b)
    assert len(np.unique(a.reshape(-1, 3), axis=0)) > 50  # shading and textures, not flat fills
