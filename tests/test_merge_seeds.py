"""experiments.merge_seeds: one run per seed gathered into the run of all those seeds."""

import json

import numpy as np
import pytest

from experiments import merge_seeds

COLUMNS = ("mass_acc", "stiffness_mape", "friction_acc")


def _run(root, name, seeds, metrics, *, lr=0.003, manifest="abc", complete=True):
    """A finished one-row heldout run folder of `seeds` with per-seed `metrics` (dicts)."""
    run = root / name
    run.mkdir()
    argv = ["--seeds", str(len(seeds)), "--first-seed", str(seeds[0]), "--learning-rate", str(lr),
            "--out", str(run), "--time-budget-s", "500"]
    options = {"seeds": len(seeds), "first_seed": seeds[0], "learning_rate": lr, "out": str(run),
               "time_budget_s": 500.0, "preset": "paper"}
    dataset = {"dir": "d", "manifest_sha256": manifest}
    row = {"key": "held_out_object", "label": "Held-out-object", "seeds": seeds,
           "per_seed": metrics, "mean": {}, "std": {}, "fingerprint": f"fp-{name}",
           "n_seeds": len(seeds), "train_seconds": 10.0, "test_seconds": 1.0}
    config = {
        "script": "heldout",
        "argv": argv,
        "options": options,
        "dataset": dataset,
        "seeds": seeds,
        "rows": {
            "held_out_object": {"label": "x", "payload": {}, "fingerprint": row["fingerprint"]}
        },
    }
    results = {"script": "heldout", "title": "Held-out", "complete": complete, "note": None,
               "command": f"python experiments/heldout.py {' '.join(argv)}", "preset": "paper",
               "device": {"label": "one GPU"}, "dataset": dataset, "rows": [row],
               "wall_time_s": 100.0, "finished": "t"}
    (run / "config.json").write_text(json.dumps(config))
    (run / "results.json").write_text(json.dumps(results))
    for s in seeds:
        (run / f"metrics_seed{s}.json").write_text(json.dumps({"seed": s}))
    return run


def _metrics(rng):
    return {c: float(v) for c, v in zip(COLUMNS, rng.uniform(0, 1, len(COLUMNS)))}


def test_merged_seeds_are_in_seed_order_with_numpys_mean_and_sample_std(tmp_path):
    rng = np.random.default_rng(0)
    per_seed = {s: _metrics(rng) for s in range(3)}
    runs = [
        _run(tmp_path, "s2", [2], [per_seed[2]]),
        _run(tmp_path, "s01", [0, 1], [per_seed[0], per_seed[1]]),
    ]
    results = merge_seeds.merge(runs, tmp_path / "merged")
    row = results["rows"][0]
    assert row["seeds"] == [0, 1, 2] and row["n_seeds"] == 3
    for c in COLUMNS:
        values = np.array([per_seed[s][c] for s in range(3)])
        assert row["mean"][c] == pytest.approx(values.mean(), rel=1e-12)
        assert row["std"][c] == pytest.approx(values.std(ddof=1), rel=1e-12)
    merged = tmp_path / "merged"
    assert sorted(p.name for p in merged.glob("metrics_seed*.json")) == [
        f"metrics_seed{s}.json" for s in range(3)
    ]
    config = json.loads((merged / "config.json").read_text())
    assert config["seeds"] == [0, 1, 2] and config["options"]["first_seed"] == 0
    assert [m["seeds"] for m in results["merged_from"]] == [[0, 1], [2]]
    assert row["fingerprint"].startswith("merged-") and row["train_seconds"] == 20.0


@pytest.mark.parametrize(
    "other, message",
    [
        ({"seeds": [0]}, "seed 0 is also in"),
        ({"lr": 0.001}, "options differ.*learning_rate"),
        ({"manifest": "def"}, "another dataset"),
        ({"complete": False}, "run incomplete"),
    ],
)
def test_runs_of_other_trainings_or_overlapping_seeds_are_refused(tmp_path, other, message):
    rng = np.random.default_rng(1)
    a = _run(tmp_path, "a", [0], [_metrics(rng)])
    seeds = other.pop("seeds", [1])
    b = _run(tmp_path, "b", seeds, [_metrics(rng)], **other)
    with pytest.raises(ValueError, match=message):
        merge_seeds.merge([a, b], tmp_path / "merged")
    assert merge_seeds.main([str(a), str(b), "--out", str(tmp_path / "m2")]) == 2
