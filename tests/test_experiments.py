"""The experiment scripts end to end, in-process, on the tiny preset and a tiny synthetic dataset.

One session-scoped dataset (conftest's `tiny_dataset`, shared with tests/test_cv.py: its flow and
text caches are built by the first run and reused) and one module-scoped uninterrupted held-out
run that the resume tests compare against. All runs use the same model, seed count and epoch
count (the learning-rate schedule is part of the compiled step), so the jitted steps compile once
per protocol for the whole module (except the cross-entropy row, a different model); the tests
that call the training loop directly build its inputs as the runner does, so they reuse them too.
Rows with the settings of a finished row are copied from it (`--reuse`) rather than trained again.
"""

import contextlib
import hashlib
import io
import json
import os
import shutil
import types

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cli_helpers import read, run
from scipy import stats
from sklearn import metrics as skm

from data_pipeline.dataset_format import list_episode_ids, read_objects_table, write_manifest
from data_pipeline.splits import make_split
from data_pipeline.synthetic import PRESETS, SyntheticConfig, write_synthetic_dataset
from data_pipeline.validate import validate_dataset
from experiments import (
    ablation_losses,
    ablation_modalities,
    combine_runs,
    default_data,
    heldout,
    in_distribution,
    one_shot,
    per_object,
    results_md,
    sweep,
    table2,
    table5,
    tables,
)
from experiments import training as training_module
from experiments.cli import INCOMPLETE_EXIT_CODE, parse_options
from experiments.data_prep import DataIdentity, describe_text_source, prepare_data
from experiments.run_record import PhaseTimer
from experiments.runner import plan_rows
from experiments.training import (
    Controls,
    RunIncomplete,
    StepInputs,
    plan_epochs,
    train_seeds,
)
from vitacphys_jax import checkpoint, windows
from vitacphys_jax.batch_spec import batch_spec
from vitacphys_jax.config import train_preset
from vitacphys_jax.inference import load_predictor
from vitacphys_jax.metrics import TABLE_COLUMNS, table_row
from vitacphys_jax.predictor import ViTacPhys
from vitacphys_jax.train import NonFiniteLossError


@pytest.fixture(scope="session")
def dataset(tiny_dataset):
    return tiny_dataset


def common(dataset, out, *extra):
    # Two windows per training and validation episode keep each epoch to a few steps.
    fixed = (
        "--preset tiny --seeds 2 --epochs 2 --windows-per-episode 2 --val-windows-per-episode 2 "
        "--no-progress --no-compile-cache --flow-processes 0"
    )
    return ["--data", str(dataset), "--out", str(out), *fixed.split(), *extra]


@pytest.fixture(scope="module")
def held(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "heldout"
    # Module fixtures start before the autouse rank-promotion fixture: set it here too, so that
    # the compiled steps are reused by the tests (the setting is part of JAX's cache key).
    with jax.numpy_rank_promotion("raise"):
        code, stdout, stderr = run(heldout.main, common(dataset, out))
    assert code == 0, stderr[-3000:]
    return {"out": out, "stdout": stdout, "stderr": stderr}


def test_heldout_writes_outputs_and_prints_the_table_with_every_column(held):
    out = held["out"]
    for name in (
        "config.json",
        "results.json",
        "table.md",
        "phases.json",
        "label_distributions.png",
        "training_curves.png",
        "row_result.json",
        "metrics_seed0.json",
        "metrics_seed1.json",
        "predictions_seed0.npz",
    ):
        assert (out / name).is_file(), name
    table_lines = [ln for ln in held["stdout"].splitlines() if ln.startswith("| ")]
    header = table_lines[0]
    for _, title, _, _ in tables.COLUMNS:
        assert title in header
    assert any("Held-out-object — ours (2 seeds)" in ln for ln in table_lines)
    assert any(
        "Held-out-object — paper (Table II)" in ln and "0.875 ± 0.019" in ln for ln in table_lines
    )
    results = read(out / "results.json")
    assert results["complete"] and len(results["rows"]) == 1
    row = results["rows"][0]
    assert set(row["mean"]) == set(TABLE_COLUMNS) and row["n_seeds"] == 2
    config = read(out / "config.json")
    assert config["seeds"] == [0, 1] and len(config["dataset"]["manifest_sha256"]) == 64
    assert config["versions"]["jax"] and config["device"]["backend"] == "cpu"
    assert config["rows"]["held_out_object"]["payload"]["model"]["text_dim"] == 384
    assert "train" in results["phases_s"] and "text features" in results["phases_s"]
    history = read(out / "metrics_seed0.json")["history"]
    assert [h["epoch"] for h in history] == [1, 2] and history[0]["val"] is not None


def test_per_object_puts_the_network_beside_the_probes_of_the_same_split(held, dataset, tmp_path):
    from data_pipeline import learnability

    out = tmp_path / "per_object.json"
    code, stdout, stderr = run(per_object.main, [str(held["out"]), "--data", str(dataset),
                                                 "--json", str(out), "--plot",
                                                 str(tmp_path / "per_object.png")])
    assert code == 0, stderr
    assert (tmp_path / "per_object.png").stat().st_size > 10_000
    result = read(out)
    assert result["protocol"] == "held_out_object" and result["seeds"] == [0, 1]
    overall = learnability.split_probe_rows(dataset, "held_out_object", (0, 1), True)
    for seed in (0, 1):
        rows = [r for r in result["rows"] if r["seed"] == seed]
        # the run's own per-object records, object for object
        recorded = read(held["out"] / f"metrics_seed{seed}.json")["per_object"]
        assert {r["object"] for r in rows} == set(recorded)
        for r in rows:
            assert r["network"] == recorded[r["object"]]
        # the probes' per-object accuracies, weighted by windows, are their whole-split scores
        # (the synthetic objects table has no appearance columns: no appearance probe; the
        # truth ceiling is not one of per_object's readers)
        for name in set(overall) - {"baseline", "truth"}:
            w = np.array([r[name]["windows"] for r in rows], float)
            for key in ("mass_acc", "friction_acc"):
                acc = np.array([r[name][key] for r in rows])
                np.testing.assert_allclose((w * acc).sum() / w.sum(), overall[name][seed][key])
    for task, key in (("mass", "mass_acc"), ("friction", "friction_acc")):
        s = result["summary"][task]
        net = [r["network"][key] >= 0.5 for r in result["rows"]]
        tact = [r["tactile"][key] >= 0.5 for r in result["rows"]]
        assert s["network_only"] == sum(a and not b for a, b in zip(net, tact))
        assert s["tactile_only"] == sum(b and not a for a, b in zip(net, tact))
        assert s["mean"]["network"] == pytest.approx(np.mean([r["network"][key]
                                                              for r in result["rows"]]))
        # the paired difference is over objects, each averaged over the seeds that tested it
        objects = sorted({r["object"] for r in result["rows"]})
        diff = [np.mean([r["network"][key] - r["tactile"][key] for r in result["rows"]
                         if r["object"] == o]) for o in objects]
        assert s["paired"]["objects"] == len(objects)
        assert s["paired"]["mean"] == pytest.approx(np.mean(diff))
    assert "| friction |" in stdout and "network only" in stdout
    # a run pooled with itself repeats its seeds: refused
    code, _, stderr = run(per_object.main, [str(held["out"]), str(held["out"]), "--data",
                                            str(dataset)])
    assert code == 2 and "overlap" in stderr
    # another dataset than the run's is refused, naming the manifest
    other = tmp_path / "other"
    shutil.copytree(dataset, other)
    (other / "manifest.json").write_text("{}")
    code, _, stderr = run(per_object.main, [str(held["out"]), "--data", str(other)])
    assert code == 2 and "manifest.json" in stderr and "not the run's dataset" in stderr


def _independent_labels(dataset):
    """Episode labels from objects.csv and ontology.json, without the loader."""
    objects = {r["object_id"]: r for r in read_objects_table(dataset)}
    onto = read(dataset / "ontology.json")
    labels = {}
    for eid in list_episode_ids(dataset):
        with h5py.File(dataset / "episodes" / f"{eid}.hdf5", "r") as f:
            obj, c, n = f.attrs["object_id"], int(f.attrs["contact_index"]), f["rgb"].shape[0]
        r = objects[obj]
        labels[eid] = {
            "object": obj,
            "contact": c,
            "length": n,
            "mass": int(np.searchsorted(onto["mass_boundaries"], r["mass_g_mean"], "right")),
            "friction": int(
                np.searchsorted(onto["friction_boundaries"], r["friction_mean"], "right")
            ),
            "stiffness": r["stiffness_n_per_mm_mean"],
        }
    return objects, labels


def test_test_metrics_cover_every_window_and_match_an_independent_computation(held, dataset):
    objects, labels = _independent_labels(dataset)
    ids = list_episode_ids(dataset)
    for seed in (0, 1):
        split = make_split(
            "held_out_object", list(objects.values()), [labels[e]["object"] for e in ids], seed
        )
        want = {
            (ids[i], t)
            for i in split.test
            for t in range(labels[ids[i]]["contact"], labels[ids[i]]["length"])
        }
        p = np.load(held["out"] / f"predictions_seed{seed}.npz", allow_pickle=False)
        got = list(zip(p["episode_id"].tolist(), p["t"].tolist()))
        assert len(got) == len(set(got)) and set(got) == want  # every window once, no padding
        eids = p["episode_id"]
        y_mass = np.array([labels[e]["mass"] for e in eids])
        y_fric = np.array([labels[e]["friction"] for e in eids])
        y_k = np.array([labels[e]["stiffness"] for e in eids])
        _, inverse, counts = np.unique(eids, return_inverse=True, return_counts=True)
        w = 1.0 / counts[inverse]
        k = p["pred_stiffness"].astype(np.float64)
        rel = np.abs(k - y_k) / y_k
        expected = {
            "mass_acc": skm.accuracy_score(y_mass, p["pred_mass_class"], sample_weight=w),
            "mass_f1": skm.f1_score(y_mass, p["pred_mass_class"], average="macro"),
            "friction_acc": skm.accuracy_score(y_fric, p["pred_friction_class"], sample_weight=w),
            "friction_f1": skm.f1_score(y_fric, p["pred_friction_class"], average="macro"),
            "stiffness_mae": skm.mean_absolute_error(y_k, k),
            "stiffness_rmse": np.sqrt(skm.mean_squared_error(y_k, k)),
            "stiffness_mape": 100 * skm.mean_absolute_percentage_error(y_k, k),
            "stiffness_pearson_r": stats.pearsonr(k, y_k)[0],
            "stiffness_within_10": 100 * np.mean(rel < 0.1),
            "stiffness_within_20": 100 * np.mean(rel < 0.2),
        }
        test = read(held["out"] / f"metrics_seed{seed}.json")["test"]
        for key, value in expected.items():
            assert test[key] == pytest.approx(value, rel=2e-5, abs=1e-6), key
        assert np.all(p["mass_class"] == y_mass) and np.allclose(p["stiffness"], y_k)
    rows = read(held["out"] / "results.json")["rows"][0]
    seeds = [read(held["out"] / f"metrics_seed{s}.json")["test"]["mass_acc"] for s in (0, 1)]
    assert rows["mean"]["mass_acc"] == pytest.approx(np.mean(seeds))
    assert rows["std"]["mass_acc"] == pytest.approx(np.std(seeds, ddof=1))


def _per_seed(out):
    return read(out / "results.json")["rows"][0]["per_seed"]


def test_resume_after_an_epoch_ends_with_the_uninterrupted_metrics(held, dataset, tmp_path):
    out = tmp_path / "resumed"
    code, _, err = run(heldout.main, common(dataset, out, "--stop-after-epoch", "1"))
    assert code == INCOMPLETE_EXIT_CODE and "--resume" in err
    assert not read(out / "results.json")["complete"]
    code, _, err = run(heldout.main, common(dataset, out, "--resume"))
    assert code == 0, err[-2000:]
    assert "resumed from step" in err
    assert _per_seed(out) == _per_seed(held["out"])
    assert "over 2 invocations (this one" in (out / "table.md").read_text()
    assert (
        read(out / "metrics_seed1.json")["history"][0]["train"]
        == read(held["out"] / "metrics_seed1.json")["history"][0]["train"]
    )


def test_time_budget_stops_mid_epoch_and_resume_finishes_it(held, dataset, tmp_path):
    out = tmp_path / "budget"
    code, _, err = run(heldout.main, common(dataset, out, "--time-budget-s", "0.01"))
    assert code == INCOMPLETE_EXIT_CODE and "time budget" in err
    steps = read(out / "metrics_seed0.json") if (out / "metrics_seed0.json").exists() else None
    assert steps is None  # nothing evaluated yet
    manager = checkpoint.checkpoint_manager(out / "checkpoints")
    spe = read(held["out"] / "metrics_seed0.json")["steps_per_epoch"]
    assert 0 < checkpoint.latest_epoch(manager) < spe  # a mid-epoch checkpoint
    code, _, err = run(heldout.main, common(dataset, out, "--resume"))
    assert code == 0, err[-2000:]
    assert _per_seed(out) == _per_seed(held["out"])


def test_existing_run_needs_resume_and_resume_needs_the_same_settings(held, dataset):
    code, _, err = run(heldout.main, common(dataset, held["out"]))
    assert code == 2 and "--resume" in err and "--overwrite" in err
    code, _, err = run(heldout.main, common(dataset, held["out"], "--resume", "--epochs", "3"))
    assert code == 2 and "train.epochs: 2 -> 3" in err
    code, _, err = run(heldout.main, common(dataset, held["out"], "--resume"))
    assert code == 0 and "already finished" in err
    assert _per_seed(held["out"]) == read(held["out"] / "row_result.json")["per_seed"]
    # speed-only settings (config.EXECUTION_FIELDS) are not part of what a checkpoint depends on
    fast = ("--set", "model.rnn_unroll=14", "--set", "model.space_to_depth_stem=True")
    code, _, err = run(heldout.main, common(dataset, held["out"], "--resume", *fast))
    assert code == 0 and "already finished" in err


def test_seed_loop_option_reaches_the_train_step(dataset, tmp_path, monkeypatch):
    seen = []

    class Reached(Exception):
        pass

    def make_train_step(*args, **kwargs):
        seen.append(kwargs["seed_loop"])
        raise Reached  # stop before anything compiles

    monkeypatch.setattr(training_module.train, "make_train_step", make_train_step)
    with pytest.raises(Reached):
        run(heldout.main, common(dataset, tmp_path / "loop", "--seed-loop", "vmap"))
    assert seen == ["vmap"]
    err = io.StringIO()
    with pytest.raises(SystemExit) as exit_info, contextlib.redirect_stderr(err):
        heldout.main(common(dataset, tmp_path / "bad", "--seed-loop", "pmap"))
    assert exit_info.value.code == 2 and "--seed-loop" in err.getvalue()


def test_bad_data_folder_fails_with_the_validators_messages(dataset, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(dataset, bad, ignore=shutil.ignore_patterns("cache"))
    episode = min((bad / "episodes").iterdir())
    episode.write_bytes(episode.read_bytes()[:200])  # truncated file
    (bad / "ontology.json").unlink()
    problems = validate_dataset(bad)
    assert problems
    code, _, err = run(heldout.main, common(bad, tmp_path / "out"))
    assert code == 1 and "is not a valid dataset" in err
    for problem in problems:
        assert str(problem) in err
    code, _, err = run(heldout.main, common(tmp_path / "missing", tmp_path / "out2"))
    assert code == 1 and "does not exist" in err


@pytest.fixture(scope="module")
def table2_run(held, dataset, tmp_path_factory):
    # Its held-out row has the held-out run's settings, so it is copied from there (--reuse);
    # the other two protocols train.
    out = tmp_path_factory.mktemp("runs") / "table2"
    with jax.numpy_rank_promotion("raise"):
        code, stdout, err = run(table2.main, common(dataset, out, "--reuse", str(held["out"])))
    assert code == 0, err[-2000:]
    return {"out": out, "stdout": stdout, "stderr": err}


def test_table2_runs_the_three_protocols(table2_run, tmp_path):
    out, stdout = table2_run["out"], table2_run["stdout"]
    results = read(out / "results.json")
    assert [r["key"] for r in results["rows"]] == ["in_distribution", "held_out_object", "one_shot"]
    assert [r.get("reused_from") is not None for r in results["rows"]] == [False, True, False]
    lines = [ln for ln in stdout.splitlines() if ln.startswith("| ") and "—" in ln]
    assert len(lines) == 6 and sum("— paper (Table II)" in ln for ln in lines) == 3
    assert "**" in stdout and "<ins>" in stdout  # best and second best marked
    for key in ("in_distribution", "held_out_object", "one_shot"):
        assert (out / key / "metrics_seed1.json").is_file()
    # one-shot has no validation objects; its curves have no validation entries
    assert read(out / "one_shot" / "metrics_seed0.json")["history"][0]["val"] is None
    target = tmp_path / "RESULTS.md"
    notes = tmp_path / "notes.md"
    notes.write_text("## Not run yet\n\nThe paper-scale runs.\n")
    argv = [str(out), str(tmp_path / "never_run"), "--out", str(target), "--notes", str(notes)]
    assert results_md.main(argv) == 0
    text = target.read_text()
    # the notes explain the findings: after them, before the runs' own sections
    findings, notes, runs = (
        text.index(s) for s in ("## The paper's findings", "The paper-scale runs.", "\n# Runs\n")
    )
    assert findings < notes < runs
    assert text.index("## Summary") < findings
    one_shot_acc = results["rows"][2]["mean"]["mass_acc"]
    assert f"{one_shot_acc:.3f}" in text and "never_run: no results.json" in text
    assert "held-out objects are harder than in-distribution episodes" in text
    assert "with the paper." in text  # a computed verdict for the protocol findings


def test_single_protocol_scripts_run(table2_run, dataset, tmp_path):
    # The rows table2 trained have these scripts' settings: reused, so nothing trains here.
    for main, name in ((in_distribution.main, "in_distribution"), (one_shot.main, "one_shot")):
        out = tmp_path / name
        code, stdout, err = run(main, common(dataset, out, "--reuse", str(table2_run["out"])))
        assert code == 0, err[-2000:]
        assert "reusing it (--reuse)" in err
        row = read(out / "results.json")["rows"][0]
        assert row["protocol"] == name and row["reused_from"] == f"table2/{name}"
        assert "— paper (Table II)" in stdout


def test_combine_runs_gathers_rows_trained_as_separate_runs(held, table2_run, dataset, tmp_path):
    # Table II's rows as two separate runs (copied from finished rows, so nothing trains here).
    first, second = tmp_path / "t2-held", tmp_path / "t2-rest"
    for out, rows, source in (
        (first, "held_out_object", held["out"]),
        (second, "in_distribution,one_shot", table2_run["out"]),
    ):
        code, _, err = run(
            table2.main, common(dataset, out, "--rows", rows, "--reuse", str(source))
        )
        assert code == 0, err[-2000:]
    # As if `first` had trained elsewhere: its packages must reach the combined record as its own.
    first_config = read(first / "config.json")
    first_config["versions"] = {**first_config["versions"], "jax": "0.0-elsewhere"}
    first_config["source"] = {**first_config["source"], "dirty": True}
    (first / "config.json").write_text(json.dumps(first_config))
    combined = tmp_path / "table2-combined"
    code, stdout, err = run(combine_runs.main, ["--out", str(combined), str(first), str(second)])
    assert code == 0, err
    results = read(combined / "results.json")
    whole = read(table2_run["out"] / "results.json")
    assert [r["key"] for r in results["rows"]] == ["in_distribution", "held_out_object", "one_shot"]
    assert [r["per_seed"] for r in results["rows"]] == [r["per_seed"] for r in whole["rows"]]
    assert [r["fingerprint"] for r in results["rows"]] == [r["fingerprint"] for r in whole["rows"]]
    assert results["rows_not_run"] == []
    assert [(s["run"], s["rows"]) for s in results["combined_from"]] == [
        ("t2-rest", ["in_distribution", "one_shot"]),
        ("t2-held", ["held_out_object"]),
    ]
    # Each source keeps the packages it trained with, not those of the combining process.
    assert results["combined_from"][1]["versions"]["jax"] == "0.0-elsewhere"
    assert results["combined_from"][0]["versions"] == read(second / "config.json")["versions"]
    assert results["combined_from"][1]["source_dirty"] is True
    for key in ("in_distribution", "held_out_object", "one_shot"):
        assert (combined / key / "metrics_seed1.json").is_file()
    assert not any(combined.rglob("checkpoints"))
    assert (combined / "table.md").read_text() in stdout and "— paper (Table II)" in stdout
    # RESULTS.md shows one table with every source run's command, and checks the findings.
    target = tmp_path / "RESULTS.md"
    assert results_md.main([str(combined), "--out", str(target)]) == 0
    text = target.read_text()
    assert (
        "(table2-combined)" in text and "- Combined by `python -m experiments.combine_runs" in text
    )
    held_line = next(ln for ln in text.splitlines() if "Row `held_out_object` from `t2-held`" in ln)
    assert (
        held_line.startswith("  - ")
        and "`python experiments/table2.py --data <...>/tiny" in held_line
    )
    assert "--rows held_out_object" in held_line and held_line.endswith("(with local changes)")
    assert str(tmp_path) not in "\n".join(text.splitlines()[3:])  # only in the command line
    # the protocol findings pair the combined rows (in distribution vs held out, and so on)
    assert "- Ours, table2-combined/in_distribution (tiny, " in text
    # Its archived record regenerates the same file.
    kept = tmp_path / "kept.md"
    assert (
        results_md.main([str(combined), "--out", str(kept), "--archive", str(tmp_path / "r")]) == 0
    )
    assert kept.read_text().splitlines()[3:] == text.splitlines()[3:]
    # The archived record stands in for the run: a later session that trains only the missing
    # rows combines them with the archived ones.
    archived = tmp_path / "r" / combined.name
    argv = ["--out", str(tmp_path / "c0"), str(second), "--reuse", str(archived)]
    assert run(combine_runs.main, argv)[0] == 0
    again = read(tmp_path / "c0" / "results.json")
    assert again["rows_not_run"] == []
    held_row = next(r for r in again["rows"] if r["key"] == "held_out_object")
    assert held_row["reused_from"] == "table2-combined/held_out_object"
    # The row keeps the run that trained it (its command, packages), not the folder that held it.
    assert [(e["run"], e["rows"]) for e in again["combined_from"]] == [
        ("t2-rest", ["in_distribution", "one_shot"]),
        ("t2-held", ["held_out_object"]),
    ]
    assert again["combined_from"][1]["versions"]["jax"] == "0.0-elsewhere"
    assert held_row["per_seed"] == next(
        r["per_seed"] for r in whole["rows"] if r["key"] == "held_out_object"
    )

    # A missing row stays missing, or comes from --reuse: here the held-out run of heldout.py.
    code, _, err = run(combine_runs.main, ["--out", str(tmp_path / "c2"), str(second)])
    assert code == 0, err
    assert read(tmp_path / "c2" / "results.json")["rows_not_run"] == ["held_out_object"]
    assert "- Not run: `held_out_object`" in (tmp_path / "c2" / "table.md").read_text()
    argv = ["--out", str(tmp_path / "c3"), str(second), "--reuse", str(held["out"])]
    assert run(combine_runs.main, argv)[0] == 0
    rows = {r["key"]: r for r in read(tmp_path / "c3" / "results.json")["rows"]}
    assert rows["held_out_object"]["reused_from"] == held["out"].name
    assert rows["held_out_object"]["paper"]["table"] == "Table II"

    # Refused: an existing --out, a run of another script, an unfinished run, other settings.
    code, _, err = run(combine_runs.main, ["--out", str(tmp_path / "c2"), str(second)])
    assert code == 2 and "already holds a run" in err
    code, _, err = run(
        combine_runs.main, ["--out", str(tmp_path / "c4"), str(first), str(held["out"])]
    )
    assert code == 2 and "a run of heldout.py, not of table2.py" in err
    unfinished = tmp_path / "unfinished"
    shutil.copytree(first, unfinished)
    record = read(unfinished / "results.json")
    (unfinished / "results.json").write_text(json.dumps({**record, "complete": False}))
    code, _, err = run(combine_runs.main, ["--out", str(tmp_path / "c5"), str(unfinished)])
    assert code == 2 and f"{unfinished}: run incomplete" in err
    other = tmp_path / "t2-seeds"  # seeds 1 and 2: the same compiled step, other training
    code, _, err = run(
        table2.main, common(dataset, other, "--rows", "one_shot", "--first-seed", "1")
    )
    assert code == 0, err[-2000:]
    code, _, err = run(combine_runs.main, ["--out", str(tmp_path / "c6"), str(first), str(other)])
    assert code == 2 and f"{other}: row 'one_shot' was trained with other settings" in err
    assert "seeds: [0, 1] -> [1, 2]" in err
    assert not (tmp_path / "c6").exists()


def test_training_argv_drops_only_where_and_how_long_a_run_went():
    argv = [
        "--rows",
        "ours",
        "--out=/x",
        "--data",
        "d",
        "--resume",
        "--time-budget-s",
        "9",
        "--reuse",
        "r",
        "--seeds",
        "3",
        "--overwrite",
    ]
    assert combine_runs.training_argv(argv) == ["--data", "d", "--seeds", "3"]


@pytest.mark.slow
def test_ablation_scripts_train_their_rows_and_share_ours(dataset, tmp_path):
    first = tmp_path / "modalities"
    # the held-out run's settings: after the module's held-out run, no new compile
    code, stdout, err = run(ablation_modalities.main, common(dataset, first, "--rows", "ours"))
    assert code == 0, err[-2000:]
    assert "Ours — paper (Table III)" in stdout
    # Table IV's ours is Table III's (the same settings): reused; cross entropy, a different
    # model (three logits per class task) with its own compilation, trains.
    out = tmp_path / "losses"
    argv = common(dataset, out, "--rows", "cross_entropy,ours", "--reuse", str(first))
    code, stdout, err = run(ablation_losses.main, argv)
    assert code == 0, err[-2000:]
    assert "Ours — paper (Table IV)" in stdout and "Cross entropy — paper (Table IV)" in stdout
    rows = {r["key"]: r for r in read(out / "results.json")["rows"]}
    assert rows["ours"]["reused_from"] == "modalities/ours"
    assert "reused_from" not in rows["cross_entropy"]
    assert rows["cross_entropy"]["head"] == "ce"
    assert rows["cross_entropy"]["paper"]["label"] == "Cross entropy"
    assert read(out / "config.json")["rows"]["cross_entropy"]["payload"]["model"]["head"] == "ce"


def test_reuse_copies_a_finished_row_of_the_same_settings_instead_of_training(
    held, dataset, tmp_path
):
    # Table IV's "ours" is the held-out run's configuration: taken from the finished run.
    out = tmp_path / "losses"
    argv = common(dataset, out, "--rows", "ours", "--reuse", str(held["out"]))
    code, stdout, err = run(ablation_losses.main, argv)
    assert code == 0, err[-2000:]
    assert "reusing it (--reuse)" in err and "seeds x 2 epochs" not in err  # no training
    assert "Ours — paper (Table IV)" in stdout
    mine, theirs = (
        read(out / "results.json")["rows"][0],
        read(held["out"] / "results.json")["rows"][0],
    )
    assert mine["per_seed"] == theirs["per_seed"] and mine["key"] == "ours"
    for seed in (0, 1):
        assert read(out / "ours" / f"metrics_seed{seed}.json") == read(
            held["out"] / f"metrics_seed{seed}.json"
        )
    assert read(out / "ours" / "row_result.json")["reused_from"] == held["out"].name
    assert mine["reused_from"] == held["out"].name
    assert results_md.main([str(out), "--out", str(tmp_path / "RESULTS.md")]) == 0
    assert (
        f"reused from earlier runs (`--reuse`): ours from `{held['out'].name}`"
        in (tmp_path / "RESULTS.md").read_text()
    )
    # Other settings (here seeds 1 and 2 instead of 0 and 1) are not the same row: nothing is
    # reused. (Other seeds keep the compiled step; another epoch count would compile anew.)
    out = tmp_path / "losses-1"
    argv = common(dataset, out, "--rows", "ours", "--reuse", str(held["out"]), "--first-seed", "1")
    code, _, err = run(ablation_losses.main, argv)
    assert code == 0, err[-2000:]
    assert "seeds x 2 epochs" in err and "--reuse" not in err
    assert "reused_from" not in read(out / "ours" / "row_result.json")


def test_results_md_archive_keeps_portable_records_that_regenerate_the_same_file(held, tmp_path):
    archive = tmp_path / "records"
    direct, kept = tmp_path / "direct.md", tmp_path / "kept.md"
    assert results_md.main([str(held["out"]), "--out", str(direct)]) == 0
    assert results_md.main([str(held["out"]), "--out", str(kept), "--archive", str(archive)]) == 0
    copy = archive / held["out"].name
    seeds = [f"metrics_seed{s}.json" for s in (0, 1)]
    assert sorted(p.name for p in copy.iterdir()) == [
        "config.json",
        *seeds,
        "phases.json",
        "results.json",
        "row_result.json",
    ]
    assert read(copy / seeds[1])["history"] == read(held["out"] / seeds[1])["history"]
    # No absolute path of this machine survives in the record (the dataset folder, the command).
    for name in ("config.json", "results.json", "phases.json", "row_result.json", *seeds):
        text = (copy / name).read_text()
        assert str(tmp_path) not in text and str(held["out"].parent) not in text, name
    assert "<...>/tiny" in (copy / "config.json").read_text()
    # The tables, devices and findings are the same, whether built from the run or its record.
    assert direct.read_text().splitlines()[3:] == kept.read_text().splitlines()[3:]
    assert f"results_md {copy} --out" in kept.read_text().splitlines()[2]
    # Regenerating from the archive itself works, and another run of the same name is refused.
    assert results_md.main([str(copy), "--out", str(kept), "--archive", str(archive)]) == 0
    other = tmp_path / "other" / held["out"].name
    other.mkdir(parents=True)
    for name in ("results.json", "config.json"):
        record = read(held["out"] / name)
        record["created"] = "2000-01-01T00:00:00+00:00"
        (other / name).write_text(json.dumps(record))
    with pytest.raises(FileExistsError, match="another run named"):
        results_md.main([str(other), "--out", str(kept), "--archive", str(archive)])


def test_reuse_of_a_folder_that_holds_no_run_is_refused(dataset, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        ablation_losses.main(common(dataset, tmp_path / "o", "--reuse", str(tmp_path / "none")))
    assert exit_info.value.code == 2
    assert "not a run folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "windows, scan_steps, chunk_steps, chunks",
    # (windows of the largest seed at batch 4, requested K) -> K used x chunks, by hand
    [
        (48, 8, 6, 2),
        (48, 16, 12, 1),
        (48, 1, 1, 12),
        (68, 8, 1, 17),
        (256, 16, 16, 4),
        (3, 4, 1, 1),
    ],
)
def test_steps_per_epoch_do_not_depend_on_scan_steps(windows, scan_steps, chunk_steps, chunks):
    host = types.SimpleNamespace(length=None, contact=None)
    train = train_preset("tiny", windows_per_episode=1)
    episodes = [np.arange(windows), np.arange(windows // 2)]
    plan = plan_epochs(host, episodes, train, scan_steps)
    assert train.batch_size == 4
    assert (plan.chunk_steps, plan.chunks_per_epoch) == (chunk_steps, chunks)
    assert plan.steps_per_epoch == max(1, windows // 4)
    assert plan.windows_per_seed == (windows, windows // 2)


def _direct_training(dataset, tmp_path):
    """`train_seeds` keyword arguments of the module's held-out run: its row's configs, plan and
    step inputs (the dataset pooled once), as the runner builds them, so that its compiled steps
    serve these tests too."""
    data = prepare_data(dataset, PhaseTimer(), flow_processes=0, progress=False, log=lambda m: None)
    options = parse_options(common(dataset, tmp_path / "unused"), heldout.SPEC)
    seeds = [0, 1]
    (row,) = plan_rows(options, heldout.rows(options), data.identity(), seeds, tmp_path, True)
    splits = [data.loaded.split("held_out_object", s) for s in seeds]
    model_cfg, windows_dataset = StepInputs(data.loaded.windows, len(seeds))(row.model, row.train)
    return {
        "dataset": windows_dataset,
        "host": data.host,
        "seeds": seeds,
        "splits": splits,
        "model_cfg": model_cfg,
        "train_cfg": row.train,
        "plan": plan_epochs(data.host, [s.train for s in splits], row.train, options.scan_steps),
        "checkpoint_dir": tmp_path / "ckpt",
        "fingerprint": "f",
        "val_cap": 0,
        "eval_batch": options.eval_batch_size,
    }


def _wrap_train_step(monkeypatch, wrap):
    """Make the training loop's step `wrap(step)` (wrap gets and returns a step function)."""
    real = training_module.train.make_train_step
    monkeypatch.setattr(
        training_module.train, "make_train_step", lambda *a, **k: wrap(real(*a, **k))
    )


def test_nan_loss_names_step_and_task_and_keeps_the_last_good_checkpoint(dataset, tmp_path):
    kwargs = _direct_training(dataset, tmp_path)
    spe = kwargs["plan"].steps_per_epoch
    with pytest.raises(RunIncomplete, match="after epoch 1"):
        train_seeds(resume=False, controls=Controls(stop_after_epoch=1, progress=False), **kwargs)
    good = kwargs.pop("dataset")
    poisoned = good._replace(stiffness=-good.stiffness)  # log of a negative stiffness: NaN
    with pytest.raises(
        NonFiniteLossError,
        match=rf"stiffness loss .* at step {spe} of seed 0.*last good checkpoint: step {spe}",
    ):
        train_seeds(dataset=poisoned, resume=True, controls=Controls(progress=False), **kwargs)
    manager = checkpoint.checkpoint_manager(tmp_path / "ckpt")
    assert checkpoint.latest_epoch(manager) == spe


def test_nan_in_an_epochs_last_chunk_is_caught_before_its_checkpoint(
    dataset, tmp_path, monkeypatch
):
    # The loop reads a chunk's losses while the next one runs; the last chunk of an epoch must
    # still be checked before the epoch's checkpoint is written.
    kwargs = _direct_training(dataset, tmp_path)
    assert kwargs["plan"].chunks_per_epoch > 1
    last = kwargs["plan"].steps_per_epoch - 1

    def poisoning(step_fn):
        def step(*args):
            states, metrics = step_fn(*args)
            nan = jnp.where(metrics["step"] == last, jnp.nan, metrics["loss/mass"])
            return states, dict(metrics, **{"loss/mass": nan})

        return step

    _wrap_train_step(monkeypatch, poisoning)
    with pytest.raises(
        NonFiniteLossError, match=rf"mass loss .* at step {last} of seed 0.*none yet"
    ):
        train_seeds(resume=False, controls=Controls(progress=False), **kwargs)
    manager = checkpoint.checkpoint_manager(tmp_path / "ckpt")
    assert checkpoint.latest_epoch(manager) is None


def test_time_budget_does_not_take_the_compiling_call_for_a_chunks_time(
    dataset, tmp_path, monkeypatch
):
    # A fake clock: the first call (the compiling one) takes 100 s, every later one 1 s. With a
    # budget of 150 s the run has time for all its chunks (2 epochs x 3), so it must not stop
    # after the first one, as it would if 100 s per chunk were expected.
    kwargs = _direct_training(dataset, tmp_path)
    assert kwargs["plan"].chunks_per_epoch * kwargs["train_cfg"].epochs == 6
    clock = {"now": 0.0, "calls": 0}

    def timed(step_fn):
        def step(*args):
            clock["now"] += 100.0 if clock["calls"] == 0 else 1.0
            clock["calls"] += 1
            return step_fn(*args)

        return step

    _wrap_train_step(monkeypatch, timed)
    monkeypatch.setattr(
        training_module, "time", types.SimpleNamespace(monotonic=lambda: clock["now"])
    )
    result = train_seeds(resume=False, controls=Controls(deadline=150.0, progress=False), **kwargs)
    assert len(result.history) == 2 and clock["calls"] == 6
    # and a budget that the chunks after the compiling one would overrun still stops the run
    clock.update(now=0.0, calls=0)
    with pytest.raises(RunIncomplete, match="time budget"):
        train_seeds(
            resume=False,
            controls=Controls(deadline=103.0, progress=False),
            **dict(kwargs, checkpoint_dir=tmp_path / "ckpt2"),
        )
    assert clock["calls"] < 6


def test_default_dataset_is_generated_once_atomically(tmp_path, monkeypatch):
    monkeypatch.setenv("VITACPHYS_CACHE", str(tmp_path / "cache"))
    calls = []

    def fake_generate(partial, preset, progress):
        calls.append(partial)
        write_synthetic_dataset(partial, PRESETS["tiny"])

    monkeypatch.setattr(default_data, "_generate", fake_generate)
    folder, kind, generated = default_data.ensure_default_dataset(
        progress=False, log=lambda m: None
    )
    assert generated and folder == default_data.default_dataset_dir()
    assert folder.parent == tmp_path / "cache" / "datasets" and (folder / "manifest.json").exists()
    assert calls[0].name.startswith(".") and not calls[0].exists()  # generated aside, renamed
    again = default_data.ensure_default_dataset(progress=False, log=lambda m: None)
    assert again == (folder, kind, False) and len(calls) == 1


def test_text_source_follows_the_encoders_content_not_its_folder(tmp_path):
    """Run fingerprints include the text source: the same weights under another path must give
    the same source (resume and --reuse keep working), changed weights a different one."""
    from vitacphys_jax.text.weights import default_encoder_dir

    bundled = default_encoder_dir()
    linked = tmp_path / "linked"
    os.symlink(bundled, linked)
    copied = tmp_path / "my-encoder"
    shutil.copytree(bundled, copied)
    default, via_link, via_copy = (describe_text_source("scene", e) for e in (None, linked, copied))
    assert default["encoder"] == "all-MiniLM-L6-v2" and via_copy["encoder"] == "my-encoder"
    assert default["encoder_fingerprint"] == via_link["encoder_fingerprint"]
    assert default["encoder_fingerprint"] == via_copy["encoder_fingerprint"]
    weights = copied / "model.safetensors"
    want = hashlib.sha256(weights.read_bytes()).hexdigest()
    assert default["encoder_fingerprint"]["weights_sha256"] == want
    assert not any(str(tmp_path) in str(v) for v in via_copy.values())

    blob = bytearray(weights.read_bytes())
    blob[-1] ^= 1  # one bit of the last tensor: still a readable file, other features
    weights.write_bytes(bytes(blob))
    changed = describe_text_source("scene", copied)
    assert changed["encoder_fingerprint"]["weights_sha256"] != want
    assert describe_text_source("vlm", None)["describer"] == "vlm"

    # The row fingerprint follows: the encoder's name does not enter it, its weights do.
    def row_fingerprint(source):
        data = DataIdentity(manifest_sha256="m", flow_key="f", text_source=source, text_dim=384)
        options = parse_options(["--preset", "tiny"], heldout.SPEC)
        (plan,) = plan_rows(options, heldout.rows(options), data, [0], tmp_path / "o", True)
        return plan.fingerprint

    assert row_fingerprint(default) == row_fingerprint(via_copy)
    assert row_fingerprint(default) != row_fingerprint(changed)


# Table V (human-to-robot transfer): fine-tuned from table2's in-distribution row, which has the
# objects and labels of the transfer dataset (the synthetic writer draws them before episodes).

# Per object: vertical trials 0-3 are teleoperation (trial 0 flagged as a failure), shaking trial
# 1 a robot-style demonstration, and shaking trials 0, 2, 3 stay human (matched-action) ones.
TRANSFER_ROLES = {("vertical", k): "robot" for k in range(4)} | {
    ("shaking", 1): "human-robot-style"
}


@pytest.fixture(scope="module")
def table5_run(table2_run, dataset, tmp_path_factory):
    transfer = tmp_path_factory.mktemp("data") / "transfer"
    write_synthetic_dataset(transfer, SyntheticConfig(trials_per_protocol=4))
    assert read_objects_table(transfer) == read_objects_table(dataset)
    for eid in list_episode_ids(transfer):
        with h5py.File(transfer / "episodes" / f"{eid}.hdf5", "r+") as f:
            role = TRANSFER_ROLES.get((f.attrs["protocol"], int(f.attrs["trial"])))
            if role is None:
                continue
            f.attrs["embodiment"] = role
            if role == "robot":
                failed = int(f.attrs["trial"]) == 0
                f.attrs["outcome"] = "failure" if failed else "clean"
                f.attrs["dropped"] = failed
    write_manifest(transfer)
    assert validate_dataset(transfer, processes=0) == []
    out = tmp_path_factory.mktemp("runs") / "table5"
    # One training (fine-tuned from table2's seed 0) keeps the test short; from-scratch rows are
    # the usual training path.
    settings = [
        "--pretrained", str(table2_run["out"]), "--seeds", "1",
        "--set", "train.model_selection=val_loss",
    ]  # fmt: skip
    argv = common(transfer, out, "--rows", "ft-tele-aug-h", *settings)
    with jax.numpy_rank_promotion("raise"):
        code, stdout, err = run(table5.main, argv)
    assert code == 0, err[-3000:]
    # the run's options but its folder and rows, as experiments/sweep.py passes them on
    others = common(transfer, out, *settings)
    del others[others.index("--out") : others.index("--out") + 2]
    return {"out": out, "stdout": stdout, "data": transfer, "options": others}


def test_table5_tests_each_training_on_id_and_ood_episodes(table5_run):
    out = table5_run["out"]
    results = read(out / "results.json")
    assert [r["key"] for r in results["rows"]] == ["ft-tele-aug-h", "ft-tele-aug-h-ood"]
    assert [r["paper"]["mean"]["mass_acc"] for r in results["rows"]] == [0.910, 0.780]
    assert [r["split"] for r in results["rows"]] == ["id", "ood"]
    for row in results["rows"]:
        assert row["n_seeds"] == 1 and np.isfinite(row["mean"]["mass_acc"])
    objects = {r["object_id"]: r for r in read_objects_table(table5_run["data"])}
    m = read(out / "ft-tele-aug-h" / "metrics_seed0.json")
    ood = read(out / "ft-tele-aug-h" / "ood" / "metrics_seed0.json")
    assert not any(objects[o]["ood_pair"] for o in m["split"]["test_objects"])
    assert all(objects[o]["ood_pair"] for o in ood["split"]["test_objects"])
    n_id = sum(not r["ood_pair"] for r in objects.values())
    # per ID object 3 clean teleoperation episodes (the failure is in no subset): 1 test, 1 val,
    # 1 train; its 3 H and 1 Aug episodes train too
    assert (m["split"]["test"]["episodes"], m["split"]["val"]["episodes"]) == (n_id, n_id)
    assert m["split"]["train"]["episodes"] == 5 * n_id
    assert ood["split"]["test"]["episodes"] == 3 * (len(objects) - n_id)
    config = read(out / "config.json")
    payload = config["rows"]["ft-tele-aug-h"]["payload"]["transfer"]
    assert payload["init"] == "pretrained" and payload["sources"] == ["tele", "aug", "h"]
    assert payload["pretrained"]["row"] == "in_distribution"
    assert "OOD, Fine-tuned, Tele+Aug+H" in table5_run["stdout"]
    target = out.parent / "RESULTS-table5.md"
    assert results_md.main([str(out), "--out", str(target)]) == 0
    text = target.read_text()
    assert "| OOD, Fine-tuned, Tele+Aug+H — ours (1 seed)" in text
    assert "| OOD, fine-tuned, Tele+Aug+H — paper (Table V)" in text


def test_sweep_scores_the_row_on_its_validation_episodes_at_the_selected_epoch(
    table5_run, tmp_path
):
    # Two spellings of the tiny preset's learning rate are one setting: both values are copied
    # from the module's Table V run (`--reuse`, nothing trains), through the script's own main.
    assert train_preset("tiny").learning_rate == 0.001
    out = tmp_path / "sweep"
    argv = [
        "table5", "--row", "ft-tele-aug-h", "--field", "train.learning_rate",
        "--values", "0.001,1e-3", "--sweep-out", str(out),
        "--", *table5_run["options"], "--reuse", str(table5_run["out"]),
    ]  # fmt: skip
    code, stdout, err = run(sweep.main, argv)
    assert code == 0, err[-3000:]
    assert err.count("reusing it (--reuse)") == 2 and "seeds x 2 epochs" not in err
    assert (out / "train.learning_rate=0.001" / "ft-tele-aug-h" / "row_result.json").exists()
    m = read(table5_run["out"] / "ft-tele-aug-h" / "metrics_seed0.json")
    (entry,) = [h for h in m["history"] if h["epoch"] == m["selected_epoch"]]
    want = {k: entry["val"][k] for k in ("loss", "mass_acc", "friction_acc", "stiffness_mape")}
    result = read(out / "sweep.json")
    assert [r["value"] for r in result["rows"]] == [0.001, 0.001]
    for row in result["rows"]:
        (seed,) = row["seeds"]
        assert seed["seed"] == 0 and seed["epoch"] == m["selected_epoch"]
        assert {k: seed[k] for k in want} == want
    assert result["choice"] == {"value": 0.001, "val_loss": want["loss"]}
    assert "train.learning_rate = 0.001" in (out / "table.md").read_text() in stdout
    assert (out / "sweep.png").stat().st_size > 0


def test_combine_runs_takes_table5_rows_with_their_ood_tests(table5_run, held, tmp_path):
    out = table5_run["out"]
    pretrained = read(out / "config.json")["options"]["pretrained"]
    # the pretrained run as copied from another machine: its records under another folder
    moved = tmp_path / "pretrained-copy"
    moved.mkdir()
    shutil.copy2(os.path.join(pretrained, "config.json"), moved / "config.json")
    combined = tmp_path / "combined"
    argv = ["--out", str(combined), "--pretrained", str(moved), str(out)]
    code, stdout, err = run(combine_runs.main, argv)
    assert code == 0, err[-3000:]
    results = read(combined / "results.json")
    assert [r["key"] for r in results["rows"]] == ["ft-tele-aug-h", "ft-tele-aug-h-ood"]
    for name in ("metrics_seed0.json", "ood/metrics_seed0.json"):
        assert read(combined / "ft-tele-aug-h" / name) == read(out / "ft-tele-aug-h" / name)
    want = read(out / "results.json")["rows"]
    assert [r["mean"] for r in results["rows"]] == [r["mean"] for r in want]
    assert "OOD, Fine-tuned, Tele+Aug+H" in stdout
    # another pretrained run is another training: its rows are refused, not relabelled
    other = read(moved / "config.json")
    other["rows"]["in_distribution"]["fingerprint"] = "0" * 16
    (moved / "config.json").write_text(json.dumps(other))
    code, _, err = run(
        combine_runs.main, ["--out", str(tmp_path / "c2"), "--pretrained", str(moved), str(out)]
    )
    assert code == 2 and "trained with other settings" in err and "pretrained" in err
    # and a folder that holds no pretrained run is named in a clear error
    argv = ["--out", str(tmp_path / "c3"), "--pretrained", str(held["out"]), str(out)]
    code, _, err = run(combine_runs.main, argv)
    assert code == 2 and "in_distribution" in err


def test_fine_tuning_needs_a_run_with_an_in_distribution_row(table5_run, held, tmp_path):
    for pretrained, message in (
        (tmp_path, "not a run folder"),
        (held["out"], "without an 'in_distribution' row"),
    ):
        argv = common(table5_run["data"], tmp_path / "t5", "--pretrained", str(pretrained))
        code, _, err = run(table5.main, argv)
        assert code == 2 and message in err


def _stored_and_loaded(run_dir, row, seed, data):
    predict, variables, _, info = load_predictor(run_dir, seed, row=row)
    folder = run_dir / row if row else run_dir
    stored = np.load(folder / f"predictions_seed{seed}.npz")
    index_of = {e: i for i, e in enumerate(data.loaded.episodes.episode_id)}
    episode_M = np.array([index_of[e] for e in stored["episode_id"]], np.int32)
    batch = windows.gather(data.loaded.windows, episode_M, stored["t"])
    return stored, episode_M, jax.device_get(jax.jit(predict)(variables, batch)), info


@pytest.mark.parametrize("which", ["held", "table5"])
def test_loaded_predictor_reproduces_the_runs_test_predictions_and_metrics(
    which, held, table5_run, dataset
):
    # held reports its last epoch; the table5 row (fine-tuned) its epoch of lowest validation loss
    run_dir, row, data_dir = {
        "held": (held["out"], None, dataset),
        "table5": (table5_run["out"], "ft-tele-aug-h", table5_run["data"]),
    }[which]
    data = prepare_data(
        data_dir, PhaseTimer(), flow_processes=0, progress=False, log=lambda m: None
    )
    for seed in (0, 1) if which == "held" else (0,):
        stored, episode_M, predictions, info = _stored_and_loaded(run_dir, row, seed, data)
        metrics = read((run_dir / row if row else run_dir) / f"metrics_seed{seed}.json")
        assert info["seed"] == seed
        if which == "table5":
            assert (
                info["checkpoint"].endswith("best") and info["epoch"] == metrics["selected_epoch"]
            )
        for task in ("mass", "friction"):
            np.testing.assert_array_equal(
                predictions[f"{task}_class"], stored[f"pred_{task}_class"]
            )
            np.testing.assert_allclose(
                predictions[f"{task}_probs"], stored[f"pred_{task}_probs"], rtol=1e-5, atol=1e-6
            )
        np.testing.assert_allclose(predictions["stiffness"], stored["pred_stiffness"], rtol=1e-5)
        labels = {k: stored[k] for k in ("mass_class", "friction_class", "stiffness")}
        row_metrics = table_row(predictions, {**labels, "episode": episode_M})
        for name, value in metrics["test"].items():
            assert row_metrics[name] == pytest.approx(value, rel=1e-5, abs=1e-6), name


def test_loaded_variables_fit_a_fresh_model_and_name_what_is_missing(held, tmp_path):
    # so that fine-tuning can start from them: same collections, structure and shapes
    _, variables, model_cfg, _ = load_predictor(held["out"], 1)
    example = {k: np.ones(s.shape, s.dtype) for k, s in batch_spec(model_cfg, 1).items()}
    fresh = jax.eval_shape(
        lambda key: ViTacPhys(model_cfg).init(key, example, train=False), jax.random.key(0)
    )
    for name in ("params", "batch_stats"):
        shapes = jax.tree.map(lambda x: (x.shape, x.dtype), variables[name])
        assert shapes == jax.tree.map(lambda x: (x.shape, x.dtype), fresh[name])
    assert variables["normalizer"].mu.shape == () and variables["normalizer"].sigma.shape == ()
    with pytest.raises(ValueError, match="no seed 5"):
        load_predictor(held["out"], 5)
    with pytest.raises(ValueError, match="no row 'x'"):
        load_predictor(held["out"], 0, row="x")
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        load_predictor(tmp_path, 0)
