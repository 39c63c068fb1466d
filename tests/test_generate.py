"""The dataset generator end to end on the tiny preset: format, labels, resume, determinism,
figures, and the learnability probe (touch must beat looks on mass and friction)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from farneback_parity import in_a_production_process
from scipy import stats

from data_pipeline import generate, learnability
from data_pipeline.dataset_format import (
    default_episode_id,
    episode_path,
    list_episode_ids,
    read_episode,
    read_objects_table,
)
from data_pipeline.validate import validate_dataset
from vitacphys_jax import contact
from vitacphys_jax.sim import presets

pytestmark = [pytest.mark.mjx, pytest.mark.slow]


def generate_optimised(out, **options) -> dict:
    """`generate.generate(out, "tiny", 0, ...)` in a fresh process with XLA's backend optimisation.

    The suite compiles with it off (tests/fast_compile.py): its programs are small and
    compile-bound. The simulation's programs are the exception, run time dominates them: on 2
    cores the tiny preset takes about 96 s optimised against 180 s unoptimised. The suite's other
    settings stay (the tiny preset in 107 s of CPU against 144 s with XLA's defaults; they change
    the data by float rounding, as another CPU does: touch 0.676 against majority 0.522 and
    looks 0.474, stiffness r 0.81, against 0.683 / 0.522 / 0.474 / 0.83). Every generation of
    one dataset goes through here, with the dataset's compilation cache: the rewrite loads the
    programs that wrote the episodes instead of compiling them again.
    """
    flags = os.environ.get("XLA_FLAGS", "").split()
    env = dict(
        os.environ,
        XLA_FLAGS=" ".join(f for f in flags if "xla_backend_optimization_level" not in f),
    )
    call = f"generate.generate({str(out)!r}, 'tiny', 0, progress=False, **{options!r})"
    code = f"import json; from data_pipeline import generate; print(json.dumps({call}))"
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim_tiny")
    # One process: the pinches and the episodes run one compiled rollout (compiling it twice, in
    # two processes at once, cost the loaded 2-core suite about 80 s of CPU). The main job's
    # worker path is the resume test's.
    return out, generate_optimised(out, write_processes=0)


def test_summary_and_counts(tiny):
    out, summary = tiny
    preset = presets.get("tiny")
    n_objects = summary["objects"]
    assert n_objects == 23
    assert summary["episodes"] == n_objects * 2 * preset.trials_per_protocol
    assert summary["written"] == summary["episodes"] and summary["unplaced"] == 0
    assert len(list_episode_ids(out)) == summary["episodes"]
    assert (out / "label_distributions.png").stat().st_size > 10_000
    assert (out / "contact_sheet.png").stat().st_size > 10_000


def test_dataset_validates(tiny):
    out, _ = tiny
    problems = validate_dataset(out)
    assert problems == [], "\n".join(map(str, problems))


def test_device_flow_equals_the_flow_caches_on_the_labs_frames(tiny):
    # every pair the windows read in 6 episodes of rendered wrist frames and simulated pads
    out, _ = tiny
    report = in_a_production_process(f"t.lab_parity({str(out)!r}, 6)")
    assert report["pairs"] >= 6 * 14
    # measured (174 pairs): wrist mean 8e-5 px, p99 8e-6 px, 0.08 % of pixels over 0.01 px (the
    # largest, 1.3 px, where OpenCV's own field is 4.8 px on a nearly flat patch: ill-conditioned
    # pixels amplify float32 rounding); pads mean 8e-7 px, at most one float16 step
    for kind in ("rgb", "tactile"):
        r = report[kind]
        assert r["largest_flow"] > 0.3, (kind, report)
        assert r["mean"] < 1e-3 and r["p99"] < 1e-3 and r["share_over_0.01"] < 0.01, (kind, r)
    assert report["tactile"]["max"] < 0.05, report


def test_episodes_layout_and_precontact_frames(tiny):
    out, _ = tiny
    for eid in list_episode_ids(out):
        ep = read_episode(episode_path(out, eid))
        a = ep["attrs"]
        assert ep["rgb"].shape == (35, 90, 160, 3) and ep["tactile"].shape == (35, 180, 40)
        assert a["contact_index"] == 5 and a["fps"] == 30.0 and a["embodiment"] == "human"
        np.testing.assert_array_equal(ep["precontact_rgb"], ep["rgb"][:5])
        np.testing.assert_allclose(np.diff(ep["timestamps"]), 1 / 30.0, rtol=1e-9)
        assert ep["qpos"].shape == (35, 6) and ep["action"].shape == (35, 6)
        # The stored sequence's detected onset is frame 5, and no pre-contact frame reads touch.
        assert int(contact.detect_onset(ep["tactile"])) == 5
        assert contact.response(ep["tactile"][:5]).max() <= contact.ContactConfig().threshold
        assert isinstance(a["dropped"], bool) and isinstance(a["over_force"], bool)


def test_labels_come_from_the_measurement_protocols(tiny):
    out, _ = tiny
    rows = read_objects_table(out)
    mass = np.array([[r["mass_g_mean"], r["sim_mass_g"]] for r in rows])
    np.testing.assert_allclose(mass[:, 0], mass[:, 1], rtol=0.006, atol=0.5)  # scale noise
    k = np.array([[r["stiffness_n_per_mm_mean"], r["sim_stiffness_n_per_mm"]] for r in rows])
    assert stats.spearmanr(k[:, 0], k[:, 1]).statistic > 0.9
    assert np.median(k[:, 0] / k[:, 1]) < 1.0  # contact compliance in series reads lower
    for r in rows:
        mu, measured, std = r["sim_friction"], r["friction_mean"], r["friction_std"]
        assert abs(measured - mu) < 3 * std + 0.2 * mu, r["object_id"]  # two trials only
        assert r["stiffness_n_per_mm_std"] > 0
        assert r["appearance_size_mm"].count("x") == 2
    # Two 0.1 g readings of a light object may coincide; across objects the scale noise shows.
    assert np.mean([r["mass_g_std"] > 0 for r in rows]) > 0.5


def test_resume_rewrites_only_missing_episodes_identically(tiny):
    out, _ = tiny
    ids = list_episode_ids(out)
    # Both protocols of the first object: one physics batch to redo, so the test stays quick.
    first = generate.select_objects(presets.get("tiny"), 0)[0].object_id
    victims = [default_episode_id(first, p, 0) for p in ("vertical", "shaking")]
    before = {e: read_episode(episode_path(out, e)) for e in victims}
    kept = next(e for e in ids if e not in victims)
    kept_mtime = episode_path(out, kept).stat().st_mtime_ns
    for e in victims:
        episode_path(out, e).unlink()
    # The fixture simulated in its own process and wrote inline. This rewrite takes the main job's
    # path (a worker process simulates, loading the programs from the dataset's compilation
    # cache, and 2 writer processes write), so it also checks that the two paths write the same
    # files (for several simulating processes at paper scale, where the batches spread over the
    # workers, BENCHMARKS.md compares the datasets' content digests).
    summary = generate_optimised(out, write_figs=False, write_processes=2, measure_alongside=True)
    assert summary["measurements_reused"] and summary["sim_processes"] == 1
    assert summary["written"] == 2 and summary["skipped"] == len(ids) - 2
    assert summary["unplaced"] == 0 and list_episode_ids(out) == ids
    assert episode_path(out, kept).stat().st_mtime_ns == kept_mtime
    for e in victims:
        after = read_episode(episode_path(out, e))
        for field in ("rgb", "tactile", "qpos", "action", "timestamps"):
            np.testing.assert_array_equal(after[field], before[e][field], err_msg=f"{e}:{field}")
        assert after["attrs"] == before[e]["attrs"]


def test_shards_deal_each_first_attempt_batch_to_exactly_one_worker():
    for n in (1, 2, 3, 14):
        owners = [[s for s in range(n) if generate.shard_owns(b, 0, s, n)] for b in range(31)]
        assert all(len(o) == 1 for o in owners), n
        assert sorted({o[0] for o in owners}) == list(range(min(n, 31)))  # every worker gets work
        assert [o[0] for o in owners[:n]] == list(range(n))  # round robin
    assert all(generate.shard_owns(b, 1, s, 3) for b in range(4) for s in range(3))


def test_simulating_processes_are_refused_where_they_cannot_help(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="sim_processes must be >= 1"):
        generate.generate(tmp_path, "tiny", sim_processes=0)
    with pytest.raises(SystemExit):
        generate.main(["--out", str(tmp_path), "--preset", "tiny", "--sim-processes", "0"])
    # On a GPU one process keeps the device busy: refused before anything is written.
    monkeypatch.setattr(generate, "on_gpu", lambda: True)
    with pytest.raises(ValueError, match="JAX_PLATFORMS=cpu"):
        generate.generate(tmp_path / "gpu", "tiny", sim_processes=2)
    assert not (tmp_path / "gpu").exists()


def test_measure_alongside_starts_the_episode_worker_before_measuring(tmp_path, monkeypatch):
    """With a core to spare, the one simulating process is a worker started first; the worker path
    itself (same files as one process) is checked by the resume test above."""

    class Started(Exception):
        pass

    def start_shards(*args):
        assert args[-1] == 1  # one simulating process
        raise Started

    monkeypatch.setattr(generate, "_start_shards", start_shards)
    monkeypatch.setattr(generate.os, "cpu_count", lambda: 2)
    with pytest.raises(Started):
        generate.generate(
            tmp_path / "d", "tiny", progress=False, compile_cache=False, measure_alongside=True
        )


def test_learnability_probe_touch_beats_looks(tiny):
    """Mass: touch beats looks and the majority class; stiffness: touch beats the constant.

    The margins are a fraction of what the tiny dataset shows (mass: touch 0.69 against majority
    0.52 and looks 0.47; stiffness: log r 0.81, MAPE half the constant's, on an AMD EPYC), because
    the CPU generator's floating-point sums, and so these 23-object fits, differ between CPUs.
    Friction is left out on purpose: the pads read normal force only and the demonstrator's grip
    follows mass / friction, so touch reads friction weakly, and on 23 objects no probe beats the
    majority class reliably (0.54 against 0.57 here; 0.62 against 0.47 on the 72 objects of the
    default dataset, docs/simulated_lab.md).
    """
    out, _ = tiny
    xt, xa, ym, _, groups, stiffness = learnability.episode_table(out)
    assert len(np.unique(groups)) == 23
    majority = np.bincount(ym).max() / len(ym)
    touch = np.mean([learnability.heldout_accuracy(xt, ym, groups, 5, s) for s in range(10)])
    looks = np.mean([learnability.heldout_accuracy(xa, ym, groups, 5, s) for s in range(10)])
    assert touch > majority + 0.08
    assert touch > looks + 0.08
    for g in np.unique(groups):  # stiffness is an object's label: its episodes share it
        assert len(np.unique(stiffness[groups == g])) == 1, g
    touch = [learnability.heldout_stiffness(xt, stiffness, groups, 5, s) for s in range(10)]
    constant = [learnability.heldout_stiffness(None, stiffness, groups, 5, s) for s in range(10)]
    assert np.mean([t["pearson_r_log"] for t in touch]) > 0.5
    assert np.mean([t["mape"] for t in touch]) < 0.75 * np.mean([c["mape"] for c in constant])


def test_window_probe_has_a_row_per_window_from_its_sampled_maps_only(tiny):
    out, _ = tiny
    xt_e, _, ym_e, _, groups_e, _ = learnability.episode_table(out)
    xt, _, ym, _, groups, _ = learnability.episode_table(out, windows=True)
    ids = list_episode_ids(out)
    episodes = [read_episode(episode_path(out, e), fields=("tactile",)) for e in ids]
    per_episode = [len(ep["tactile"]) - int(ep["attrs"]["contact_index"]) for ep in episodes]
    assert len(ym) == sum(per_episode) and xt.shape[1] == xt_e.shape[1]
    np.testing.assert_array_equal(ym, np.repeat(ym_e, per_episode))
    np.testing.assert_array_equal(groups, np.repeat(groups_e, per_episode))
    ends = np.cumsum(per_episode)
    for e, ep in enumerate(episodes[:3]):
        tactile, c = ep["tactile"], int(ep["attrs"]["contact_index"])
        T, protocol = len(tactile), xt_e[e, -1]
        # The paper's window: 15 of the last 30 frames, every second one, padded with frame c.
        last = [max(T - 1 - 28 + 2 * j, c) for j in range(15)]
        first = [c] * 15  # the window ending at contact repeats the contact frame
        for row, frames in ((ends[e] - 1, last), (ends[e] - per_episode[e], first)):
            expected = learnability.tactile_features(tactile[frames], 0)
            np.testing.assert_allclose(xt[row], np.concatenate([expected, [protocol]]))


def test_split_probe_scores_on_the_experiments_test_objects(tiny):
    """Against sklearn fitted by hand on the rows of the split's own training objects."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import accuracy_score

    from data_pipeline.splits import make_split

    out, _ = tiny
    xt, _, ym, yf, groups, stiffness = learnability.episode_table(out, windows=True)
    _, _, _, _, groups_e, _ = learnability.episode_table(out)
    split = make_split("held_out_object", read_objects_table(out), groups_e, seed=0)
    train, test = np.isin(groups, split.train_objects), np.isin(groups, split.test_objects)
    mu, sd = xt[train].mean(0), xt[train].std(0)
    sd[sd == 0] = 1.0
    clf = LogisticRegression(C=0.5, max_iter=2000).fit((xt[train] - mu) / sd, ym[train])
    expected = accuracy_score(ym[test], clf.predict((xt[test] - mu) / sd))
    rows_split = make_split("held_out_object", read_objects_table(out), groups, seed=0)
    got = learnability.split_scores(xt, ym, yf, stiffness, rows_split.train, rows_split.test)
    assert got["mass_acc"] == pytest.approx(expected, abs=1e-9)
    majority = np.bincount(yf[train]).argmax()
    base = learnability.split_scores(None, ym, yf, stiffness, rows_split.train, rows_split.test)
    assert base["friction_acc"] == pytest.approx(np.mean(yf[test] == majority))
    summary = learnability.split_probe(out, "held_out_object", (0, 1))
    assert set(summary) == {"tactile", "appearance", "baseline", "truth"}
    per_seed = []
    for seed in (0, 1):
        s = make_split("held_out_object", read_objects_table(out), groups, seed)
        per_seed.append(learnability.split_scores(xt, ym, yf, stiffness, s.train, s.test))
    mean, std = summary["tactile"]["mass_acc"]
    assert mean == pytest.approx(np.mean([r["mass_acc"] for r in per_seed]))
    assert std == pytest.approx(np.std([r["mass_acc"] for r in per_seed], ddof=1))
    with pytest.raises(ValueError, match="splits by object"):
        learnability.split_probe(out, "in_distribution", (0, 1))
