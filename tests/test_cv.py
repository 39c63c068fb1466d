"""The object-level cross-validation end to end, in-process, on the tiny preset and dataset.

One module-scoped run of Table III's two cheapest-to-compare rows (text only, and the full
model) under `--cv-folds 2` with one seed: two models per row. Everything else (the paired
analysis, RESULTS.md, reuse by heldout.py and by the diagnosis ladder, combining) reads that run
and trains nothing.
"""

import contextlib
import io
import json

import h5py
import jax
import numpy as np
import pytest
from cli_helpers import read, run
from scipy import stats
from sklearn import metrics as skm

from data_pipeline import learnability
from data_pipeline.dataset_format import list_episode_ids, read_objects_table
from data_pipeline.splits import make_split
from experiments import (
    ablation_modalities,
    combine_runs,
    heldout,
    ladder,
    paired,
    results_md,
    table2,
)
from experiments.cli import parse_options

FOLDS = 2


@pytest.fixture(scope="module")
def dataset(tiny_dataset):
    return tiny_dataset


def common(dataset, out, *extra):
    fixed = (
        f"--preset tiny --seeds 1 --cv-folds {FOLDS} --epochs 2 --windows-per-episode 2 "
        "--val-windows-per-episode 2 --no-progress --no-compile-cache --flow-processes 0"
    )
    return ["--data", str(dataset), "--out", str(out), *fixed.split(), *extra]


@pytest.fixture(scope="module")
def cv_run(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "ablation_modalities-cv"
    with jax.numpy_rank_promotion("raise"):
        code, stdout, stderr = run(
            ablation_modalities.main, common(dataset, out, "--rows", "text_only,ours")
        )
    assert code == 0, stderr[-3000:]
    return {"out": out, "stdout": stdout, "stderr": stderr}


def _labels(dataset):
    """Per episode id: its object and labels, from objects.csv and ontology.json."""
    objects = {r["object_id"]: r for r in read_objects_table(dataset)}
    onto = read(dataset / "ontology.json")
    labels = {}
    for eid in list_episode_ids(dataset):
        with h5py.File(dataset / "episodes" / f"{eid}.hdf5", "r") as f:
            obj = f.attrs["object_id"]
        r = objects[obj]
        labels[eid] = {
            "object": obj,
            "mass": int(np.searchsorted(onto["mass_boundaries"], r["mass_g_mean"], "right")),
            "friction": int(
                np.searchsorted(onto["friction_boundaries"], r["friction_mean"], "right")
            ),
            "stiffness": r["stiffness_n_per_mm_mean"],
        }
    return objects, labels


@pytest.mark.slow
def test_cv_rows_train_a_model_per_fold_and_pool_the_folds(cv_run, dataset):
    out, stdout = cv_run["out"], cv_run["stdout"]
    objects, labels = _labels(dataset)
    ids = list_episode_ids(dataset)
    non_ood = {o for o, r in objects.items() if not r.get("ood_pair")}
    config = read(out / "config.json")
    for key in ("text_only", "ours"):
        payload = config["rows"][key]["payload"]
        assert (payload["protocol"], payload["cv_folds"], payload["seeds"]) == ("object_cv", 2, [0])
        folder = out / key
        row = read(folder / "row_result.json")
        assert row["seeds"] == [0] and row["n_seeds"] == 1
        assert row["cv"]["folds"] == FOLDS and row["cv"]["models"] == [0, 1]
        tested, windows = [], []
        for model in (0, 1):
            record = read(folder / f"metrics_seed{model}.json")
            split = record["split"]
            assert (split["split_seed"], split["fold"], split["folds"]) == (0, model, FOLDS)
            want = make_split(
                "object_cv",
                list(objects.values()),
                [labels[e]["object"] for e in ids],
                0,
                fold=model,
                folds=FOLDS,
            )
            assert tuple(split["test_objects"]) == want.test_objects
            assert record["test"] == row["cv"]["per_model"][model]
            assert sorted(record["per_object"]) == sorted(want.test_objects)
            tested += split["test_objects"]
            windows.append(np.load(folder / f"predictions_seed{model}.npz", allow_pickle=False))
        assert sorted(tested) == sorted(non_ood)  # every object once over the seed's folds
        # the seed's metrics: its folds' pooled windows, computed here independently
        eids = np.concatenate([p["episode_id"] for p in windows])
        pred = {
            k: np.concatenate([p[f"pred_{k}"] for p in windows])
            for k in ("mass_class", "friction_class", "stiffness")
        }
        y_mass = np.array([labels[e]["mass"] for e in eids])
        y_fric = np.array([labels[e]["friction"] for e in eids])
        y_k = np.array([labels[e]["stiffness"] for e in eids])
        _, inverse, counts = np.unique(eids, return_inverse=True, return_counts=True)
        w = 1.0 / counts[inverse]
        k = pred["stiffness"].astype(np.float64)
        pooled = row["per_seed"][0]
        expected = {
            "mass_acc": skm.accuracy_score(y_mass, pred["mass_class"], sample_weight=w),
            "friction_acc": skm.accuracy_score(y_fric, pred["friction_class"], sample_weight=w),
            "mass_f1": skm.f1_score(y_mass, pred["mass_class"], average="macro"),
            "stiffness_mape": 100 * skm.mean_absolute_percentage_error(y_k, k),
            "stiffness_pearson_r": stats.pearsonr(k, y_k)[0],
        }
        for name, value in expected.items():
            assert pooled[name] == pytest.approx(value, rel=2e-5, abs=1e-6), (key, name)
        assert row["mean"] == pooled
        # per-object scores: the object's windows, episode-balanced accuracy, mean APE
        objs = np.array([labels[e]["object"] for e in eids])
        scores = {**read(folder / "metrics_seed0.json")["per_object"]}
        scores.update(read(folder / "metrics_seed1.json")["per_object"])
        for o in sorted(set(objs)):
            m = objs == o
            got = scores[o]
            assert got["windows"] == m.sum()
            assert got["mass_acc"] == pytest.approx(
                skm.accuracy_score(y_mass[m], pred["mass_class"][m], sample_weight=w[m])
            )
            assert got["stiffness_mape"] == pytest.approx(
                100 * skm.mean_absolute_percentage_error(y_k[m], k[m]), rel=2e-5
            )
    assert "Table III: input-modality ablation" in stdout and "2-fold cross-validation" in stdout
    assert "Ours (object-level CV) — ours (1 seed x 2 folds)" in stdout
    assert "Ours — paper (Table III, for its held-out-object protocol)" in stdout
    assert "Text only (object-level CV) — ours (1 seed x 2 folds)" in stdout


@pytest.mark.slow
def test_paired_analysis_and_results_md_show_the_interval(cv_run, tmp_path):
    out = cv_run["out"]
    rows = {k: read(out / k / "row_result.json") for k in ("ours", "text_only")}
    per_object = {k: paired.load_per_object(out / k, r) for k, r in rows.items()}
    result = paired.paired_comparison(per_object["ours"], per_object["text_only"])
    for metric, p in result.items():
        a = paired.mean_over_seeds(per_object["ours"], metric)
        b = paired.mean_over_seeds(per_object["text_only"], metric)
        d = np.array([a[o] - b[o] for o in sorted(a)])
        assert p["objects"] == d.size == 12  # the tiny dataset's non-OOD objects
        ci = stats.ttest_1samp(d, 0.0).confidence_interval(0.95)
        if np.std(d) > 0:
            assert (p["low"], p["high"]) == (pytest.approx(ci.low), pytest.approx(ci.high))
    code, stdout, err = run(paired.main, [str(out / "ours"), str(out / "text_only")])
    assert code == 0, err
    assert stdout.count("paired per-object difference") == 3
    code, _, err = run(paired.main, [str(out / "ours"), str(tmp_path)])
    assert code == 2 and "no row_result.json" in err

    target, archive = tmp_path / "RESULTS.md", tmp_path / "results"
    argv = [str(out), "--out", str(target), "--archive", str(archive)]
    assert results_md.main(argv) == 0
    text = target.read_text()
    line = next(
        ln for ln in text.splitlines() if ln.startswith("  - Ours, ablation_modalities-cv/ours")
    )
    assert "vs ablation_modalities-cv/text_only" in line and "within seed spread" not in line
    assert line.count("paired per-object difference") == 3 and "95% CI [" in line
    assert "over 12 objects" in line and ("resolved" in line)
    assert "Student t interval over objects" in text
    # no predictions are archived, and the archived record rebuilds the same findings
    copy = archive / out.name
    assert not list(copy.rglob("*.npz")) and (copy / "ours" / "metrics_seed1.json").is_file()
    rebuilt = tmp_path / "rebuilt.md"
    assert results_md.main([str(copy), "--out", str(rebuilt)]) == 0
    assert rebuilt.read_text().splitlines()[3:] == text.splitlines()[3:]


@pytest.mark.slow
def test_heldout_cv_reuses_the_same_training_and_combine_keeps_the_protocol(
    cv_run, dataset, tmp_path
):
    # heldout.py's CV row is Table III's CV "ours": the same fingerprint, reused, not trained
    out = tmp_path / "heldout-cv"
    code, stdout, err = run(heldout.main, common(dataset, out, "--reuse", str(cv_run["out"])))
    assert code == 0, err[-2000:]
    assert "reusing it (--reuse)" in err and "seeds x 2 epochs" not in err
    assert "Object-level CV — ours (1 seed x 2 folds)" in stdout
    assert "— paper (Table II, for its held-out-object protocol)" in stdout
    combined = tmp_path / "combined"
    code, stdout, err = run(combine_runs.main, ["--out", str(combined), str(cv_run["out"])])
    assert code == 0, err
    results = read(combined / "results.json")
    assert results["rows_not_run"] == [
        k for k in ablation_modalities.ROW_KEYS if k not in ("text_only", "ours")
    ]
    assert "2-fold cross-validation" in results["title"]
    assert {r["key"] for r in results["rows"]} == {"text_only", "ours"}


@pytest.mark.slow
def test_ladder_reuses_the_cv_row_and_scores_the_probe_on_its_folds(cv_run, dataset, tmp_path):
    # the ladder's "ours" is Table III's CV "ours" (same fingerprint): reused, so nothing trains
    out = tmp_path / "ladder-cv"
    argv = common(dataset, out, "--rows", "ours", "--reuse", str(cv_run["out"]))
    code, stdout, err = run(ladder.main, argv)
    assert code == 0, err[-2000:]
    assert "reusing it (--reuse)" in err and "seeds x 2 epochs" not in err
    results = read(out / "results.json")
    assert [r["key"] for r in results["rows"]] == ["ours"]
    probe = results["probe"]
    # the synthetic dataset has no appearance columns (no appearance probe) but the simulator's
    # parameters (the truth ceiling)
    assert set(probe) == {"tactile", "baseline", "truth"}
    # the probe's seed is the rungs' split seed, scored on the pooled test objects of its folds
    again = learnability.split_probe_rows(dataset, "object_cv", (0,), True, folds=FOLDS)
    for name, rows in again.items():
        assert len(probe[name]["per_seed"]) == 1
        for got, want in zip(probe[name]["per_seed"], rows):
            for k, v in want.items():
                assert got[k] == pytest.approx(v, nan_ok=True)
    assert "Diagnosis ladder" in stdout
    assert "first below the probe" in stdout or "every rung beats the probe" in stdout
    md = results_md.build([out], str(out))
    assert "| Probe: logistic / ridge on tactile summaries (1 seed) |" in md
    assert np.isfinite(probe["tactile"]["mean"]["mass_acc"])


def test_cv_probe_pools_every_object_once(dataset):
    """Under object_cv a seed's probe scores are those of its folds' pooled test rows: equal to
    scoring the concatenated per-fold predictions, which cover every non-OOD row exactly once."""
    xt, _, ym, yf, groups, stiffness = learnability.episode_table(dataset, windows=True)
    objects = read_objects_table(dataset)
    got = learnability.split_probe_rows(dataset, "object_cv", (0,), True, folds=2)["tactile"][0]
    splits = [make_split("object_cv", objects, groups, 0, fold=f, folds=2) for f in range(2)]
    test = np.concatenate([s.test for s in splits])
    ood = {r["object_id"] for r in objects if r.get("ood_pair")}
    assert sorted(test) == [i for i, g in enumerate(groups) if g not in ood]
    parts = [learnability.split_predictions(xt, ym, yf, stiffness, s.train, s.test) for s in splits]
    mass = np.concatenate([p["mass"] for p in parts])
    assert got["mass_acc"] == pytest.approx(np.mean(mass == ym[test]))
    with pytest.raises(ValueError, match="folds"):
        learnability.split_probe_rows(dataset, "held_out_object", (0,), True, folds=2)


def test_cv_folds_is_refused_where_there_are_no_cv_rows(dataset, tmp_path):
    for argv, message in (
        (["--cv-folds", "2"], "table2.py has no cross-validation rows"),
        (["--cv-folds", "1"], "must be >= 2"),
    ):
        err = io.StringIO()
        with pytest.raises(SystemExit) as exit_info, contextlib.redirect_stderr(err):
            table2.main(["--data", str(dataset), "--out", str(tmp_path / "x"), *argv])
        assert exit_info.value.code == 2 and message in err.getvalue()
    options = parse_options(["--cv-folds", "3"], heldout.SPEC)
    assert options.cv_folds == 3 and str(options.out) == "runs/heldout-cv"
    assert parse_options([], heldout.SPEC).cv_folds is None


def test_probe_table_keeps_overflowing_cells_apart_and_writes_json(tmp_path, monkeypatch, capsys):
    # a look-based MAPE can reach 1e12 (results/probe-paper-v3): the cell before it must still
    # end where the next one begins
    r = {
        "tactile": {c: (0.5, 0.25) for c in learnability._SPLIT_COLUMNS},
        "appearance": {
            "mass_acc": (0.714, 0.0),
            "friction_acc": (0.619, 0.082),
            "stiffness_pearson_r": (0.031, 0.444),
            "stiffness_mape": (3709044602956.896, 6424253654721.183),
        },
        "baseline": {
            "mass_acc": (0.571, 0.143),
            "friction_acc": (0.476, 0.165),
            "stiffness_pearson_r": (float("nan"), float("nan")),
            "stiffness_mape": (346.194, 248.805),
        },
    }
    text = learnability.format_split_table(r, "held_out_object", (0, 1), "windows")
    rows = {line.split()[0]: line.split()[1:] for line in text.splitlines()[2:]}
    assert rows["appearance"][6:9] == ["0.031", "+-", "0.444"]
    assert rows["appearance"][9:] == ["3709044602956.896", "+-", "6424253654721.183"]
    assert rows["baseline"][6] == "-"
    monkeypatch.setattr(learnability, "split_probe", lambda *a, **k: r)
    out = tmp_path / "probe.json"
    args = ["DATA", "--windows", "--split", "held_out_object", "--seeds", "0,1", "--json", str(out)]
    assert learnability.main(args) == 0
    assert text in capsys.readouterr().out
    got = json.loads(out.read_text())
    assert got["protocol"] == "held_out_object" and got["seeds"] == [0, 1]
    assert got["features"]["tactile"]["mass_acc"] == {"mean": 0.5, "std": 0.25}
    assert got["features"]["baseline"]["stiffness_pearson_r"] == {"mean": None, "std": None}
    assert got["features"]["appearance"]["stiffness_mape"]["mean"] == 3709044602956.896
