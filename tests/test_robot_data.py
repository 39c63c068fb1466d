"""The robot side of the simulated lab: the object rule, the presets, the measurement of a subset,
and robot teleoperation episodes written by the generator (`robot-tiny`) in the dataset format.

The generator test reuses the robot program tests/test_sim_outcomes.py compiles (batch 4, 1-s
hold). To stay within a test budget it writes objects.csv itself (truth-based labels), which the
generator takes over as it does on resume; the measurement of a subset is checked separately
against the measurement of the whole catalogue, with the physics stubbed.
"""

import collections
import math

import jax
import numpy as np
import pytest
from outcome_reference import brute_force_gbar

from data_pipeline import generate, robot_episodes, transfer_data
from data_pipeline.dataset_format import (
    OBJECTS_FILE,
    episode_path,
    list_episode_ids,
    read_episode,
    read_objects_table,
    write_objects_table,
)
from data_pipeline.dataset_layout import OUTCOMES
from data_pipeline.validate import validate_dataset
from vitacphys_jax import contact
from vitacphys_jax.sim import (
    catalogue,
    measurement,
    outcomes,
    presets,
    robot_objects,
    teleop,
    world,
)

# --- the object rule ------------------------------------------------------------------------------


def test_apportion_by_largest_remainder_hand_worked():
    # Quotas 15/7 = 2.14, 2.14, 0.71: floors 2, 2, 0 and the one seat left to the largest remainder.
    assert robot_objects.apportion(5, {"a": 3, "b": 3, "c": 1}) == {"a": 2, "b": 2, "c": 1}
    # Quotas 1.5 each: two seats by floors, the third to the first of the tied remainders.
    assert robot_objects.apportion(3, {"a": 2, "b": 2}) == {"a": 2, "b": 1}
    with pytest.raises(ValueError):
        robot_objects.apportion(3, {"a": 1, "b": 1, "c": 0})


def _hand_rule(spec):
    """The rule's numbers recomputed from the module docstring, in float64 NumPy."""
    f_need = 1.5 * spec.mass_kg * (9.81 + 2.5) / (2.0 * spec.friction)
    f_crush = (
        spec.stiffness_n_per_mm * spec.crush_mm / 2.0 if math.isfinite(spec.crush_mm) else np.inf
    )
    face_x_open = world.pinch_table("robot")["face_x"][0]
    w_max = 2 * (min(abs(face_x_open[0]), abs(face_x_open[1])) - 0.018)
    limit = 0.5 * 3.6 / 0.075
    eligible = 0.02 <= spec.width_m <= w_max and f_need <= limit and f_crush >= 1.5 * f_need
    return eligible, min(limit / f_need, f_crush / f_need)


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_robot_object_rule(seed):
    specs = catalogue.make_catalogue(seed)
    chosen = robot_objects.robot_objects(seed)
    assert chosen == robot_objects.robot_objects(seed)  # deterministic
    ood = [s for s in chosen if s.ood_pair]
    ids = [s for s in chosen if not s.ood_pair]
    assert len(ids) == 40 and len(ood) == 12 and len(chosen) == 52
    assert [s.object_id for s in chosen] == [
        s.object_id for s in specs if s in chosen
    ]  # catalogue order
    rule = {s.object_id: _hand_rule(s) for s in specs}
    assert all(rule[s.object_id][0] for s in ids)
    counts = collections.Counter(s.category for s in ids)
    eligible = collections.Counter(
        s.category for s in specs if not s.ood_pair and rule[s.object_id][0]
    )
    total = sum(eligible.values())
    for cat in catalogue.CATEGORIES:
        quota = 40 * eligible[cat] / total
        assert math.floor(quota) <= counts[cat] <= math.ceil(quota), cat
        assert counts[cat] >= 3, cat  # a held-out split per category
        # Within a category the chosen objects have the largest margins.
        taken = [rule[s.object_id][1] for s in ids if s.category == cat]
        left = [
            rule[s.object_id][1]
            for s in specs
            if s.category == cat and not s.ood_pair and rule[s.object_id][0] and s not in chosen
        ]
        assert not left or max(left) <= min(taken), cat


def test_the_rule_raises_when_too_few_objects_are_eligible():
    specs = catalogue.make_catalogue(0)
    with pytest.raises(ValueError, match="robot-graspable"):
        robot_objects.select(specs, (0.02, 0.09), grip_limit=1.0)


# --- presets --------------------------------------------------------------------------------------


def test_robot_presets():
    full, small, tiny = (presets.get(n) for n in ("robot", "robot-default", "robot-tiny"))
    assert full.trials_per_protocol == 10 and small.trials_per_protocol == 2
    assert all(
        p.embodiment == "robot" and p.protocols == ("vertical",) for p in (full, small, tiny)
    )
    assert full.hold_s == small.hold_s == 5.0 and tiny.hold_s == 1.0
    assert len(generate.select_objects(full, 0)) * full.trials_per_protocol == 520
    assert [s.object_id for s in generate.select_objects(tiny, 0)] == [
        "mug_ceramic", "water_empty", "flask_full", "flask_empty"]
    with pytest.raises(ValueError):
        presets.GeneratorPreset(
            name="x", per_category=None, trials_per_protocol=1, embodiment="robot", hold_s=5.0
        )
    with pytest.raises(ValueError):
        presets.GeneratorPreset(name="x", per_category=None, trials_per_protocol=1, hold_s=5.0)
    with pytest.raises(ValueError, match="one process"):
        generate.generate("unused", "robot-tiny", sim_processes=2)


# --- measuring a subset ---------------------------------------------------------------------------


def test_measuring_a_subset_gives_its_objects_the_draws_of_the_whole_catalogue(
    tmp_path, monkeypatch
):
    """Each object's pinch key, scale readings and friction draws follow from its catalogue index,
    so the robot set's labels are those a whole-catalogue measurement gives the same objects."""

    def fake_batch(embodiment, specs, trials, seed, batch, n_frames):
        assert embodiment == "human" and n_frames == 54  # the human rig's pinch
        sep = np.stack([np.asarray(jax.random.key_data(t.key(seed)), np.float64) for t in trials])
        return {"tactile": np.zeros((len(trials), 1)), "separation_m": sep}, None

    def fake_stiffness(rng, tactile, separation, a, b, cfg):
        return float(separation.sum() % 997) + rng.random()

    def fake_friction(rng, mu, cfg):
        return mu[:, None] * np.exp(0.05 * rng.standard_normal((len(mu), cfg.n_trials)))

    monkeypatch.setattr(generate, "_run_batch", fake_batch)
    monkeypatch.setattr(measurement, "stiffness_from_pinch", fake_stiffness)
    monkeypatch.setattr(measurement, "friction_trials", fake_friction)
    preset = presets.get("robot-tiny")
    population = catalogue.make_catalogue(0)
    subset = generate.select_objects(preset, 0)
    whole, _ = generate.measure_objects(tmp_path / "all", population, preset, 0, 16, False)
    part, _ = generate.measure_objects(
        tmp_path / "sub", subset, preset, 0, 4, False, population=population
    )
    by_id = {r["object_id"]: r for r in whole}
    assert [r["object_id"] for r in part] == [s.object_id for s in subset]
    for row in part:
        assert row == by_id[row["object_id"]]


def test_measured_beliefs_take_the_measured_labels():
    spec = catalogue.make_catalogue(0)[0]
    row = {
        "object_id": spec.object_id,
        "mass_g_mean": 250.0,
        "stiffness_n_per_mm_mean": 7.5,
        "friction_mean": 0.4,
    }
    (belief,) = teleop.measured_beliefs([spec], [row])
    assert (belief.mass_kg, belief.stiffness_n_per_mm, belief.friction) == (0.25, 7.5, 0.4)
    assert belief.half == spec.half and belief.crush_mm == spec.crush_mm


# --- the generator on robot-tiny ------------------------------------------------------------------


def _truth_rows(specs, trials=2):
    """objects.csv rows with labels near the truth (the stand-in for the measurement here)."""
    rng = np.random.default_rng(0)
    rows = []
    for s in specs:
        mass = 1000.0 * s.mass_kg * (1 + 0.001 * rng.standard_normal(trials))
        stiff = 0.8 * s.stiffness_n_per_mm * (1 + 0.02 * rng.standard_normal(trials))
        fric = s.friction * (1 + 0.02 * rng.standard_normal(trials))
        rows.append(measurement.object_row(s, mass, stiff, fric))
    return rows


@pytest.fixture(scope="module")
def robot_tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("robot_tiny")
    preset = presets.get("robot-tiny")
    write_objects_table(out, _truth_rows(generate.select_objects(preset, 0)))
    summary = generate.generate(
        out,
        "robot-tiny",
        0,
        progress=False,
        write_figs=False,
        compile_cache=False,
        write_processes=0,
    )
    return out, summary


@pytest.mark.mjx
def test_robot_tiny_is_written_and_validates(robot_tiny):
    out, summary = robot_tiny
    assert summary["measurements_reused"] and summary["written"] == summary["episodes"] == 4
    assert summary["unplaced"] == 0
    assert summary["clean"] + summary["over_force"] + summary["failure"] == 4
    assert [r["object_id"] for r in read_objects_table(out)] == [
        "mug_ceramic", "water_empty", "flask_full", "flask_empty"]
    assert (out / "ontology.json").is_file()
    # Four objects leave no held-out split per category; everything else must hold.
    problems = validate_dataset(out, held_out=False)
    assert problems == [], "\n".join(map(str, problems))
    assert sorted(list_episode_ids(out)) == sorted(
        f"{o}-vertical-00-robot"
        for o in ("mug_ceramic", "water_empty", "flask_full", "flask_empty")
    )


@pytest.mark.mjx
def test_robot_episodes_are_whole_trials_with_the_verdict(robot_tiny):
    out, _ = robot_tiny
    cfg = teleop.outcome_config(1.0)
    n = teleop.trial_frames(1.0)
    for eid in list_episode_ids(out):
        ep = read_episode(episode_path(out, eid))
        a = ep["attrs"]
        assert ep["rgb"].shape == (n, 90, 160, 3) and ep["tactile"].shape == (n, 180, 40)
        assert ep["qpos"].shape == ep["action"].shape == (n, 6)
        np.testing.assert_allclose(ep["timestamps"], np.arange(n) / 30.0)
        assert a["embodiment"] == "robot" and a["protocol"] == "vertical" and a["trial"] == 0
        c = a["contact_index"]
        assert c == int(contact.detect_onset(ep["tactile"])) and 5 <= c <= robot_episodes.MAX_ONSET
        np.testing.assert_array_equal(ep["precontact_rgb"], ep["rgb"][c - 5 : c])
        assert a["outcome"] in OUTCOMES
        assert not a["dropped"] or a["outcome"] == "failure"
        assert a["over_force"] or a["outcome"] != "over_force"
        assert not a["over_force"] or a["outcome"] != "clean"
        if a["outcome"] != "failure":
            assert a["held_s"] > 1.0 and 0 <= a["judged_index"] < n
        # g-bar from the stored maps alone (NumPy), up to the judgement.
        s_T3 = ep["tactile"].reshape(n, 3, 60, 40)
        s_T3 = np.where(
            (s_T3 > 0).sum(axis=(2, 3)) > 0,
            s_T3.sum(axis=(2, 3), dtype=np.float64)
            / np.maximum((s_T3 > 0).sum(axis=(2, 3)), 1)
            / 255.0,
            0.0,
        )
        calib_a, calib_b = np.array(cfg.calib_a), np.array(cfg.calib_b)
        f_T = np.where(s_T3 > 0, calib_a * s_T3 + calib_b, 0.0).sum(axis=1)
        last = a["judged_index"] if a["judged_index"] >= 0 else n - 1
        gbar, gbar_n, _ = brute_force_gbar(
            s_T3.sum(axis=1), f_T, last, cfg.window_frames, cfg.search_frames
        )
        assert a["gbar"] == pytest.approx(gbar, rel=1e-5) and a["gbar_n"] == pytest.approx(
            gbar_n, rel=1e-5
        )
    # The look-alike flasks (0.75 and 0.26 kg): the heavier one is held with more force.
    heavy = read_episode(episode_path(out, "flask_full-vertical-00-robot"), fields=())["attrs"]
    light = read_episode(episode_path(out, "flask_empty-vertical-00-robot"), fields=())["attrs"]
    if heavy["outcome"] == light["outcome"] == "clean":
        assert heavy["gbar_n"] > light["gbar_n"]


@pytest.mark.mjx
def test_rerun_keeps_the_episodes(robot_tiny):
    out, _ = robot_tiny
    again = generate.generate(
        out,
        "robot-tiny",
        0,
        progress=False,
        write_figs=False,
        compile_cache=False,
        write_processes=0,
    )
    assert again["skipped"] == 4 and again["written"] == 0
    assert (out / OBJECTS_FILE).is_file()
    assert outcomes.OUTCOMES == OUTCOMES


# --- the transfer dataset (Tele, H, Aug) built on robot-tiny -----------------------------------


@pytest.fixture(scope="module")
def transfer_tiny(robot_tiny, tmp_path_factory):
    robot, _ = robot_tiny
    # The "human dataset" only lends its objects table and ontology: the robot one's will do.
    human = tmp_path_factory.mktemp("human")
    for name in (OBJECTS_FILE, "ontology.json"):
        (human / name).write_bytes((robot / name).read_bytes())
    out = tmp_path_factory.mktemp("transfer")
    config = transfer_data.TransferConfig(h_per_object=1, aug_per_object=1)
    counts = transfer_data.build(robot, human, out, config, progress=False)
    return robot, out, counts


@pytest.mark.mjx
def test_transfer_data_clips_teleoperation_and_adds_matched_and_robot_style_episodes(transfer_tiny):
    robot, out, counts = transfer_tiny
    # two ID objects (mug, empty water bottle): one H and one Aug each; the flasks are OOD
    assert (counts["tele"], counts["h"], counts["aug"], counts["episodes"]) == (4, 2, 2, 8)
    problems = validate_dataset(out, held_out=False)
    assert problems == [], "\n".join(map(str, problems))
    by_role = collections.defaultdict(list)
    for eid in list_episode_ids(out):
        ep = read_episode(episode_path(out, eid))
        by_role[ep["attrs"]["embodiment"]].append((eid, ep))
    for eid, ep in by_role["robot"]:  # the first 5 + 30 frames around the onset, verdict kept
        src = read_episode(episode_path(robot, eid))
        c = src["attrs"]["contact_index"]
        np.testing.assert_array_equal(ep["rgb"], src["rgb"][c - 5 : c + 30])
        np.testing.assert_array_equal(ep["tactile"], src["tactile"][c - 5 : c + 30])
        assert ep["attrs"]["contact_index"] == 5 and ep["attrs"]["source_contact_index"] == c
        assert ep["attrs"]["outcome"] == src["attrs"]["outcome"]
    assert sorted(e for e, _ in by_role["human"]) == [
        "mug_ceramic-vertical-matched-00", "water_empty-vertical-matched-00"]
    for _, ep in by_role["human"]:
        assert ep["attrs"]["matched_teleoperation_trial"] == 0
        np.testing.assert_array_equal(ep["precontact_rgb"], ep["rgb"][:5])
    for eid, ep in by_role["human-robot-style"]:
        # post-contact video in the robot's looks, pre-contact frames (the describer's) in the
        # human's: the same frames c-5..c-1 rendered both ways differ
        assert eid.endswith("-vertical-00-human-robot-style")
        assert ep["attrs"]["source_episode_id"] == eid.replace("-human-robot-style", "")
        assert ep["rgb"].shape == (35, 90, 160, 3) and ep["attrs"]["contact_index"] == 5
        assert np.abs(ep["rgb"][:5].astype(int) - ep["precontact_rgb"].astype(int)).mean() > 1.0
        assert int(contact.detect_onset(ep["tactile"])) == 5
