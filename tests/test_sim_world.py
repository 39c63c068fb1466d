"""The lab's model: catalogue, one structure for all objects, both embodiments, MJX vs C engine."""

import collections
import dataclasses

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from data_pipeline import splits
from vitacphys_jax.sim import catalogue, hand, objects, presets, rollout, tactile, world


@pytest.fixture(scope="module")
def specs():
    return catalogue.make_catalogue(0)


def test_catalogue_composition(specs):
    assert len(specs) == 72
    cats = collections.Counter(s.category for s in specs)
    assert set(cats) == set(catalogue.CATEGORIES) and len(cats) == 7
    non_ood = collections.Counter(s.category for s in specs if not s.ood_pair)
    assert min(non_ood.values()) >= 5
    mass_g = np.array([s.mass_kg for s in specs]) * 1000
    stiff = np.array([s.stiffness_n_per_mm for s in specs])
    mu = np.array([s.friction for s in specs])
    assert mass_g.min() < 20 and mass_g.max() > 800
    assert stiff.max() / stiff.min() > 100  # at least two decades of springs
    assert mu.min() <= 0.3 and mu.max() >= 1.3
    # Wide spread inside every category.
    for cat in catalogue.CATEGORIES:
        sel = [s for s in specs if s.category == cat]
        m = np.array([s.mass_kg for s in sel])
        assert m.max() / m.min() > 2.5, cat
    assert len({s.object_id for s in specs}) == 72


def test_catalogue_has_the_papers_60_objects_plus_six_ood_pairs(specs):
    """The paper's human dataset has 60 objects; the six OOD look-alike pairs come on top."""
    non_ood = [s for s in specs if not s.ood_pair]
    assert len(non_ood) == 60
    per_category = collections.Counter(s.category for s in non_ood)
    assert set(per_category) == set(catalogue.CATEGORIES)
    assert min(per_category.values()) >= 8, per_category
    # The held-out-object split (~8:1:1 per category) then trains on 46 objects, validates on 7
    # and tests on 7.
    allocation = [splits.held_out_allocation(n, c) for c, n in per_category.items()]
    assert [sum(a[i] for a in allocation) for i in range(3)] == [46, 7, 7]
    pairs = collections.defaultdict(list)
    for s in specs:
        if s.ood_pair:
            pairs[s.ood_pair].append(s)
    assert len(pairs) == 6 and all(len(members) == 2 for members in pairs.values())
    for tag, (a, b) in pairs.items():
        assert a.category == b.category and a.appearance == b.appearance, tag
    # Nominal sizes the hand can pinch (at least 40 mm wide; make_catalogue caps the width at
    # 88 mm), tall enough for the pads to reach above the table, and round objects no taller than
    # wide (their contact sphere has the width's radius: a taller drawn body would sink into the
    # table).
    for e in catalogue.ENTRIES:
        w, _, h = e.dims_mm
        assert 40 <= w <= 100 and h >= 40, e.key
        if catalogue._SHAPE[e.look] == "sphere":
            assert h <= w, e.key
    assert all(s.half[0] <= 0.044 for s in specs)


def test_new_entries_leave_the_earlier_objects_and_the_tiny_preset_alone(specs, monkeypatch):
    """make_catalogue draws in table order, so the second batch of entries sits at the end: the
    first batch draws what it drew without it, and the tiny preset keeps its 23 objects."""
    keys = [e.key for e in catalogue.ENTRIES]
    n_first = keys.index("ball_soft") + 1  # the last line of the first batch
    monkeypatch.setattr(catalogue, "ENTRIES", catalogue.ENTRIES[:n_first])
    assert catalogue.make_catalogue(0) == specs[:n_first]
    assert [s.object_id for s in catalogue.subset(specs, 3)] == [
        "mug_ceramic", "mug_stoneware", "mug_enamel", "water_full", "water_half", "water_empty",
        "flask_full", "flask_empty", "cereal_box", "tea_box", "tissue_box", "soda_can",
        "empty_can", "soup_can", "apple_red", "orange", "lemon", "kitchen_sponge", "car_sponge",
        "foam_cube", "rubber_duck", "squeaky_ball", "stress_ball",
    ]  # fmt: skip


def test_ood_pairs_look_identical_and_differ_physically(specs):
    pairs = collections.defaultdict(list)
    for s in specs:
        if s.ood_pair:
            pairs[s.ood_pair].append(s)
    assert len(pairs) == 6
    for tag, (a, b) in pairs.items():
        assert a.appearance == b.appearance, tag
        assert a.parts == b.parts and a.half == b.half, tag
        ratios = [
            max(a.mass_kg, b.mass_kg) / min(a.mass_kg, b.mass_kg),
            max(a.stiffness_n_per_mm, b.stiffness_n_per_mm)
            / min(a.stiffness_n_per_mm, b.stiffness_n_per_mm),
            max(a.friction, b.friction) / min(a.friction, b.friction),
        ]
        assert max(ratios) > 2.5, tag


def test_catalogue_is_deterministic_and_seeded(specs):
    again = catalogue.make_catalogue(0)
    assert [s.mass_kg for s in again] == [s.mass_kg for s in specs]
    other = catalogue.make_catalogue(1)
    assert [s.mass_kg for s in other] != [s.mass_kg for s in specs]


def test_every_object_keeps_the_model_structure(specs):
    fields = world.object_model_fields("human", specs)
    template = world.mj_model("human")
    for name, arr in fields.items():
        assert arr.shape == (len(specs), *np.shape(getattr(template, name))), name
    # Batched fields carry the objects: the jaw springs are the catalogue's stiffness.
    ix = world.index("human")
    np.testing.assert_allclose(
        fields["jnt_stiffness"][:, ix.jaw_joints[0]] / 1000, [s.stiffness_n_per_mm for s in specs]
    )


@pytest.mark.parametrize("embodiment", ["human", "robot"])
def test_embodiments_share_the_sensors(embodiment):
    m = world.mj_model(embodiment)
    ix = world.index(embodiment)
    assert m.nu == hand.N_ACTION + len(hand.WRIST_JOINTS)
    assert len(ix.pad_geoms) == 3 and m.ncam == 1
    for g in ix.pad_geoms:
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
        assert m.geom_condim[g] == 4
    mjx.put_model(m)  # every collision pair is one MJX's JAX backend implements


def test_human_and_robot_differ_in_looks_and_kinematics():
    h, r = hand.EMBODIMENTS["human"], hand.EMBODIMENTS["robot"]
    assert h.palm_rgba != r.palm_rgba and h.link_shape != r.link_shape
    assert h.fingers[1].proximal != r.fingers[1].proximal
    assert h.fingers[1].coupling != r.fingers[1].coupling


def _pinch_lift_c(m, ix, spec, steps_close=200, steps_lift=250):
    """Scripted pinch-and-lift in the C engine: close to a fixed overshoot, then raise the wrist."""
    d = mujoco.MjData(m)
    d.qpos[ix.object_qpos : ix.object_qpos + 3] = (0.0, 0.0, spec.half[2])
    table = world.pinch_table(
        "robot" if "robot" in m.names.decode(errors="ignore")[:40] else "human"
    )
    th = np.interp(-spec.half[0], -np.abs(table["face_x"][:, 0]), table["theta"])
    zc = np.interp(th, table["theta"], table["centre_z"][:, 0])
    wz = spec.half[2] - zc
    d.qpos[ix.wrist_qpos[2]] = wz
    d.ctrl[:] = 0.0
    d.ctrl[8] = wz
    mujoco.mj_forward(m, d)
    z0 = d.qpos[ix.object_qpos + 2]
    for i in range(steps_close + steps_lift):
        d.ctrl[1:4] = min(i / 100.0, 1.0) * (th + 0.08) + (1 - min(i / 100.0, 1.0)) * (th - 0.2)
        if i >= steps_close:
            d.ctrl[8] = wz + min((i - steps_close) * 0.0004, 0.06)
        mujoco.mj_step(m, d)
    return d.qpos[ix.object_qpos + 2] - z0, d.qpos[ix.wrist_qpos[2]] - wz, d


def test_robot_hand_pinches_and_lifts_in_the_c_engine(specs):
    spec = next(s for s in specs if s.object_id == "tea_box")
    m = world.object_mj_model("robot", spec)
    lift_obj, lift_wrist, _ = _pinch_lift_c(m, world.index("robot"), spec)
    assert lift_wrist > 0.05
    assert lift_obj > 0.8 * lift_wrist


@pytest.mark.mjx
def test_mjx_and_c_engine_agree_on_contacts_and_forces(specs):
    spec = next(s for s in specs if s.object_id == "soup_can")
    m = world.object_mj_model("human", spec)
    ix = world.index("human")
    _, _, d = _pinch_lift_c(m, ix, spec, steps_close=200, steps_lift=60)
    mujoco.mj_forward(m, d)
    mx = mjx.put_model(m)
    dx = jax.jit(mjx.forward)(mx, mjx.put_data(m, d))
    # Contacts: the same touching geom pairs at the same places and depths.
    c_pairs = sorted(
        (min(c.geom1, c.geom2), max(c.geom1, c.geom2), round(c.dist, 5))
        for c in d.contact[: d.ncon]
    )
    c_contacts = {(min(c.geom1, c.geom2), max(c.geom1, c.geom2)): c for c in d.contact[: d.ncon]}
    mc = dx._impl.contact
    active = np.asarray(mc.dist) < 0
    geom = np.asarray(mc.geom)[active]
    assert len(c_pairs) >= 3 and {tuple(sorted(g)) for g in geom.tolist()} == {
        p[:2] for p in c_pairs
    }
    for g, dist, pos in zip(geom, np.asarray(mc.dist)[active], np.asarray(mc.pos)[active]):
        c = c_contacts[tuple(sorted(g.tolist()))]
        if c.geom1 in ix.pad_geoms or c.geom2 in ix.pad_geoms:  # one analytic contact per pad
            np.testing.assert_allclose(dist, c.dist, atol=2e-6)
            np.testing.assert_allclose(pos, c.pos, atol=2e-5)
    # Forces: pad normal forces from the solver agree.
    normal, _ = tactile.pad_forces(mx, dx, ix)
    c_normal = []
    for pad in ix.pad_geoms:
        total = 0.0
        for k in range(d.ncon):
            if pad in (d.contact[k].geom1, d.contact[k].geom2):
                f6 = np.zeros(6)
                mujoco.mj_contactForce(m, d, k, f6)
                total += f6[0]
        c_normal.append(total)
    assert min(c_normal) > 0.5
    np.testing.assert_allclose(np.asarray(normal), c_normal, rtol=0.02, atol=0.02)
    np.testing.assert_allclose(np.asarray(dx.qacc), d.qacc, rtol=0.02, atol=0.05)


def test_object_spec_validation(specs):
    base = specs[0]
    with pytest.raises(ValueError, match="shape"):
        dataclasses.replace(base, shape="cylinder")
    with pytest.raises(ValueError, match="mass_kg"):
        dataclasses.replace(base, mass_kg=5.0)
    with pytest.raises(ValueError, match="friction"):
        dataclasses.replace(base, friction=0.0)
    with pytest.raises(ValueError, match="texture"):
        objects.VisualPart("vis_main_box", (0.01, 0.01, 0.01), texture="plaid")


def test_cpu_batches_above_the_deadlock_limit_are_refused():
    assert presets.get("default").batch_cpu <= presets.CPU_BATCH_LIMIT
    with pytest.raises(ValueError, match="batch_cpu=96 exceeds 64.*deadlocks"):
        dataclasses.replace(presets.get("default"), batch_cpu=96)


def test_simulate_refuses_cpu_batches_that_would_deadlock():
    if jax.default_backend() != "cpu":
        pytest.skip("the limit is the CPU backend's")
    n = presets.CPU_BATCH_LIMIT + 1
    # refused before any model is built, so placeholder trials suffice
    with pytest.raises(ValueError, match=f"batch of {n} trials on the CPU.*deadlocks"):
        rollout.simulate("human", [None] * n, ["vertical"] * n, None, 54)
