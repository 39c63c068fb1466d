"""The grasp evaluator (`sim/outcomes.py`): hand-worked trajectories, g-bar against a brute-force
NumPy search, and robot teleoperation trials that end clean, over-force and failed.

The simulated trials share one compiled robot program (batch 4, the `robot-tiny` preset's 1-s
hold) with tests/test_robot_data.py, so the two files compile it once per session.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from outcome_reference import brute_force_gbar

from vitacphys_jax import annotation
from vitacphys_jax.sim import catalogue, demonstrator, env, objects, outcomes, robot_objects, teleop

CFG = outcomes.OutcomeConfig(hold_s=1.0, gbar_window_s=0.6, gbar_search_s=1.0)  # 30, 18, 30 frames
T = 80


def _trial(lift_at=None, drop_at=None, comp_mm=None, tactile=None, n=T):
    """Per-frame arrays of a synthetic trial: the wrist rises 5 cm from frame `lift_at` over 10
    frames carrying the object (which falls back to the table at `drop_at`)."""
    wrist = np.zeros((n, 3), np.float32)
    wrist[:, 2] = 0.10
    obj = np.zeros((n, 3), np.float32)
    obj[:, 2] = 0.05
    if lift_at is not None:
        rise = np.clip((np.arange(n) - lift_at + 1) / 10.0, 0.0, 1.0) * 0.05
        wrist[:, 2] += rise
        obj[:, 2] += rise
    if drop_at is not None:
        obj[drop_at:, 2] = 0.05
    comp = np.zeros(n, np.float32) if comp_mm is None else np.asarray(comp_mm, np.float32) / 1000.0
    tac = np.zeros((n, 180, 40), np.uint8) if tactile is None else tactile
    return obj, wrist, comp, tac


def _judge(obj, wrist, comp, tac, crush_mm, cfg=CFG):
    state = jax.jit(lambda *a: outcomes.scan(*a, config=cfg))(
        obj, wrist, comp, tac, jnp.float32(crush_mm)
    )
    return jax.tree_util.tree_map(np.asarray, outcomes.summary(state, cfg))


def _first_lift_frame(lift_at):
    # Object height above the start: 5 cm * (t - lift_at + 1) / 10 > 2 cm first at t = lift_at + 4.
    return lift_at + 4


def test_never_lifted_is_a_failure():
    s = _judge(*_trial(), crush_mm=1e6)
    assert int(s["outcome"]) == outcomes.FAILURE
    assert not s["lifted"] and not s["dropped"] and not s["judged"] and s["held_s"] == 0.0


def test_held_past_the_hold_time_is_clean_and_judged_then():
    s = _judge(*_trial(lift_at=10), crush_mm=1e6)
    lift = _first_lift_frame(10)
    # Held frames count from the lift frame (1 there); success needs 31 / 30 s > 1 s.
    assert int(s["outcome"]) == outcomes.CLEAN
    assert int(s["judged_frame"]) == lift + 30
    assert s["held_s"] == pytest.approx(31 / 30)


def test_a_hold_too_short_is_a_failure():
    lift = _first_lift_frame(10)
    s = _judge(*_trial(lift_at=10, n=lift + 30), crush_mm=1e6)  # frames up to lift + 29: 30 held
    assert int(s["outcome"]) == outcomes.FAILURE and s["lifted"] and not s["judged"]
    assert s["held_s"] == pytest.approx(30 / 30)


def test_a_drop_before_the_judgement_fails_and_one_after_it_is_ignored():
    lift = _first_lift_frame(10)
    early = _judge(*_trial(lift_at=10, drop_at=lift + 15), crush_mm=1e6)
    assert int(early["outcome"]) == outcomes.FAILURE and early["dropped"]
    assert int(early["judged_frame"]) == lift + 15
    late = _judge(*_trial(lift_at=10, drop_at=lift + 31), crush_mm=1e6)
    assert int(late["outcome"]) == outcomes.CLEAN and not late["dropped"]


def test_compression_past_the_crush_limit_before_the_judgement_is_over_force():
    lift = _first_lift_frame(10)
    comp = np.full(T, 3.0)
    comp[lift + 20] = 6.5  # one frame past a 6 mm limit, inside the hold
    s = _judge(*_trial(lift_at=10, comp_mm=comp), crush_mm=6.0)
    assert int(s["outcome"]) == outcomes.OVER_FORCE and s["over_force"]
    assert s["max_compression_mm"] == pytest.approx(6.5, rel=1e-6)
    # The same squeeze on a rigid object (no crush limit), or after the judgement, is clean.
    assert int(_judge(*_trial(lift_at=10, comp_mm=comp), crush_mm=1e6)["outcome"]) == outcomes.CLEAN
    later = np.full(T, 3.0)
    later[lift + 31] = 9.0
    s = _judge(*_trial(lift_at=10, comp_mm=later), crush_mm=6.0)
    assert int(s["outcome"]) == outcomes.CLEAN and s["max_compression_mm"] == pytest.approx(3.0)


def test_pad_readings_and_calibrated_force_match_numpy():
    rng = np.random.default_rng(0)
    maps = rng.integers(0, 256, (5, 180, 40)).astype(np.uint8)
    maps[:, :, :30] = 0  # sparse patches
    maps[1, 60:120] = 0  # index pad off: S = 0, no force (below the dead band)
    s_5x3 = np.asarray(jax.vmap(outcomes.pad_readings)(maps))
    ref = annotation.mean_active_reading(maps.reshape(5, 3, 60, 40))
    np.testing.assert_allclose(s_5x3, ref, rtol=1e-6)
    a, b = np.array(CFG.calib_a), np.array(CFG.calib_b)
    f_ref = np.where(ref > 0, a * ref + b, 0.0).sum(axis=1)
    np.testing.assert_allclose(
        np.asarray(jax.vmap(outcomes.grasp_force_n)(s_5x3)), f_ref, rtol=1e-5
    )
    assert s_5x3[1, 1] == 0.0


def _maps_for(thumb, index):
    """Maps with one 10 x 10 patch per pad at the given 8-bit values (middle untouched)."""
    tac = np.zeros((len(thumb), 180, 40), np.uint8)
    tac[:, 20:30, 10:20] = np.asarray(thumb, np.uint8)[:, None, None]
    tac[:, 80:90, 10:20] = np.asarray(index, np.uint8)[:, None, None]
    return tac


def test_gbar_is_the_steadiest_interval_of_the_final_stretch():
    rng = np.random.default_rng(1)
    lift = _first_lift_frame(10)
    judged = lift + 30
    thumb = rng.integers(60, 200, T)
    index = rng.integers(60, 200, T)
    steady = slice(judged - 25, judged - 25 + 18)  # an exactly constant stretch, not at the end
    thumb[steady], index[steady] = 120, 90
    tac = _maps_for(thumb, index)
    s = _judge(*_trial(lift_at=10, tactile=tac), crush_mm=1e6)
    g = thumb / 255.0 + index / 255.0
    a, b = CFG.calib_a, CFG.calib_b
    f = a[0] * thumb / 255.0 + b[0] + a[1] * index / 255.0 + b[1]
    want = brute_force_gbar(g, f, judged, CFG.window_frames, CFG.search_frames)
    assert int(s["gbar_start"]) == want[2] == judged - 25
    assert s["gbar"] == pytest.approx(want[0], rel=1e-5)
    assert s["gbar_n"] == pytest.approx(want[1], rel=1e-5)
    # Random readings throughout: the brute force's choice again (distinct deviations).
    thumb = rng.integers(0, 256, T)
    index = rng.integers(1, 256, T)
    s = _judge(*_trial(lift_at=10, tactile=_maps_for(thumb, index)), crush_mm=1e6)
    g = thumb / 255.0 + index / 255.0
    f = np.where(thumb > 0, a[0] * thumb / 255.0 + b[0], 0.0) + a[1] * index / 255.0 + b[1]
    want = brute_force_gbar(g, f, judged, CFG.window_frames, CFG.search_frames)
    assert int(s["gbar_start"]) == want[2]
    assert s["gbar"] == pytest.approx(want[0], rel=1e-5) and s["gbar_n"] == pytest.approx(
        want[1], rel=1e-5
    )


def test_gbar_ties_take_the_latest_interval_and_is_nan_before_a_full_one():
    tac = _maps_for(np.full(T, 100), np.full(T, 50))
    s = _judge(*_trial(tactile=tac), crush_mm=1e6)  # never judged: the last 30 of 80 frames
    assert int(s["gbar_start"]) == T - CFG.window_frames
    assert s["gbar"] == pytest.approx(150 / 255.0, rel=1e-6)
    short = _judge(*_trial(tactile=tac[:10], n=10), crush_mm=1e6)
    assert np.isnan(short["gbar"]) and int(short["gbar_start"]) == -1


def test_configs_reject_bad_values():
    with pytest.raises(ValueError):
        outcomes.OutcomeConfig(hold_s=0.0)
    with pytest.raises(ValueError):
        outcomes.OutcomeConfig(gbar_window_s=3.0, gbar_search_s=2.0)
    with pytest.raises(ValueError):
        env.EnvConfig(outcome=outcomes.OutcomeConfig(calib_a=(1.0, 1.0, 1.0)))
    assert (
        teleop.outcome_config(5.0).window_frames == 90
        and teleop.outcome_config(5.0).search_frames == 150
    )
    assert teleop.trial_frames(5.0) == 240


# --- simulated robot trials -----------------------------------------------------------------------

TINY = teleop.TeleopConfig(hold_s=1.0)


def _spec(object_id):
    return next(s for s in catalogue.make_catalogue(0) if s.object_id == object_id)


def _heavy_slippery_box():
    base = _spec("tea_box")
    half, mass = (0.032, 0.05, 0.04), 1.0
    return dataclasses.replace(
        base,
        object_id="probe_box",
        half=half,
        mass_kg=mass,
        inertia=objects.box_inertia(mass, half),
        com=(0.0, 0.0, 0.0),
        friction=0.2,
        stiffness_n_per_mm=40.0,
        crush_mm=objects.NO_CRUSH,
        max_compression_mm=0.6,
    )


@pytest.fixture(scope="module")
def robot_trials():
    mug, sponge = _spec("mug_ceramic"), _spec("kitchen_sponge")
    box = _heavy_slippery_box()
    specs = [mug, sponge, box, sponge]
    beliefs = [
        mug,
        # Taken for a heavy, stiff, slippery object: squeezed far past its 28 mm limit.
        dataclasses.replace(
            sponge, mass_kg=1.0, friction=0.2, stiffness_n_per_mm=60.0, crush_mm=objects.NO_CRUSH
        ),
        # Taken for a light grippy one: far too weak a grip.
        dataclasses.replace(box, mass_kg=0.01, friction=1.5),
        sponge,
    ]
    keys = jax.random.split(jax.random.key(5), len(specs))
    rec = teleop.simulate(specs, beliefs, keys, TINY)
    return specs, rec


@pytest.mark.mjx
def test_robot_trials_end_clean_over_force_and_failed(robot_trials):
    specs, rec = robot_trials
    final = rec["outcome/outcome"][:, -1]
    assert final.tolist() == [outcomes.CLEAN, outcomes.OVER_FORCE, outcomes.FAILURE, outcomes.CLEAN]
    assert rec["outcome/max_compression_mm"][1, -1] > specs[1].crush_mm
    assert rec["outcome/max_compression_mm"][3, -1] < specs[3].crush_mm
    # The failed grasp lost the object: it never rose the full lift with the wrist (which starts
    # the approach above the grasp).
    wrist_rise = rec["wrist_pos"][2, -1, 2] - rec["wrist_pos"][2, :, 2].min()
    obj_rise = rec["object_pos"][2, -1, 2] - rec["object_pos"][2, 0, 2]
    assert wrist_rise > 0.05 and obj_rise < wrist_rise - 0.03


@pytest.mark.mjx
def test_in_loop_verdict_equals_the_offline_scan_and_rewards_sum_to_the_score(robot_trials):
    specs, rec = robot_trials
    for b, spec in enumerate(specs):
        off = _judge(
            rec["object_pos"][b], rec["wrist_pos"][b], rec["compression_m"][b], rec["tactile"][b],
            min(spec.crush_mm, 1e6), TINY.env_config.outcome,
        )
        for name in ("outcome", "dropped", "over_force", "judged_frame", "gbar_start"):
            assert off[name] == rec[f"outcome/{name}"][b, -1], (b, name)
        for name in ("held_s", "max_compression_mm", "gbar", "gbar_n"):
            np.testing.assert_allclose(off[name], rec[f"outcome/{name}"][b, -1], rtol=1e-6)
        score = {outcomes.CLEAN: 1.0, outcomes.OVER_FORCE: 0.5, outcomes.FAILURE: 0.0}[
            int(off["outcome"])
        ]
        assert rec["reward"][b].sum() == pytest.approx(score)
        assert rec["done"][b, -1] == float(off["judged"])
    # Successes are judged inside the trial, with a full g-bar interval before the judgement.
    for b in (0, 1, 3):
        assert 0 <= rec["outcome/gbar_start"][b, -1] <= rec["outcome/judged_frame"][b, -1] - 17
        assert rec["outcome/gbar_n"][b, -1] > 0


def test_robot_operator_is_the_demonstrator_with_other_values():
    op, person = teleop.ROBOT_OPERATOR, demonstrator.HUMAN_OPERATOR
    # 3.6 N m thumb torque over a 75 mm lever, halved.
    assert op.max_pinch_n == robot_objects.grip_limit_n() == pytest.approx(0.5 * 3.6 / 0.075)
    assert op.force_sigma > 0 and person.force_sigma == 0
    # It knows the measured labels: closer estimates than the person's guesses.
    assert op.mass_sigma < person.mass_sigma and op.friction_sigma < person.friction_sigma


@pytest.mark.mjx
def test_closed_loop_replaying_the_teleoperator_reproduces_its_trials(robot_trials):
    """The closed loop's environment wiring (reset from the trial key, one step per frame, the
    evaluator) against the teleoperation rollout: replaying the recorded actions as a controller
    gives the same pad forces and the same clean / over-force / failure verdicts.

    The two are different XLA programs, so their float rounding may differ with the compiler's
    settings (the suite's, tests/fast_compile.py, or another CPU's), and contact amplifies it:
    held grasps then agree to a few hundredths of a newton (0.035 N at most, measured), a slipping
    one (the failed trial) not at all after it starts to slip. Before contact the trajectories
    agree to float precision. Replaying the actions a frame late fails both checks: the first
    contact frame moves by 0.014 N, held forces by 1.7 to 2.4 N."""
    from vitacphys_jax.policy import closed_loop
    from vitacphys_jax.sim import world
    from vitacphys_jax.sim.rollout import StaticAxes, episodes_from_specs

    specs, rec = robot_trials
    b = len(specs)

    def replay(variables, state, obs, belief):
        t, actions = state
        return (t + 1, actions), actions[t], {}

    loop = closed_loop.LoopConfig(hold_s=TINY.hold_s, render=False)
    run = closed_loop.compiled(loop, replay)
    mx = world.mjx_model("robot")
    mx_b, in_axes = world.batched_model(mx, world.object_model_fields("robot", specs))
    keys = jax.random.split(jax.random.key(5), b)
    states = (jnp.zeros(b, jnp.int32), jnp.asarray(rec["action"]))
    out = run(
        mx_b, StaticAxes(in_axes), None, keys, episodes_from_specs(specs, ["vertical"] * b),
        jnp.zeros((b, 3), jnp.int32), states, None,
    )
    out = jax.tree.map(np.asarray, out)
    verdicts = rec["outcome/outcome"][:, -1]
    assert out["summary"]["outcome"].tolist() == verdicts.tolist()
    force, reference = out["frames"]["pad_force"], rec["pad_force"]
    touched = (reference.sum(axis=2) > 0).any(axis=0)
    first_contact = int(np.argmax(touched))
    assert first_contact > 0
    np.testing.assert_allclose(
        force[:, : first_contact + 1], reference[:, : first_contact + 1], atol=1e-4
    )
    held = verdicts != outcomes.FAILURE
    assert held.sum() == 3
    np.testing.assert_allclose(force[held], reference[held], atol=0.2)
    np.testing.assert_allclose(
        out["summary"]["gbar_n"][held], rec["outcome/gbar_n"][held, -1], rtol=2e-3
    )
