"""experiments/sweep.py's scoring on hand-made row folders (the end-to-end run through a real
script is in tests/test_experiments.py, on the module's Table V run)."""

import json

import pytest
from cli_helpers import run

from experiments import sweep

VAL_KEYS = ("loss", "mass_acc", "friction_acc", "stiffness_pearson_r", "stiffness_mape")


def _val(loss, acc=0.5):
    return dict(zip(VAL_KEYS, (loss, acc, 0.4, 0.3, 120.0)))


def _row(folder, key, histories, selected=None):
    """A finished row folder: per seed a history of (epoch, val) pairs."""
    folder.mkdir(parents=True)
    (folder / "row_result.json").write_text(json.dumps({"key": key, "complete": True}))
    for seed, history in enumerate(histories):
        record = {
            "seed": seed,
            "selected_epoch": selected,
            "history": [{"epoch": e, "train": {}, "val": v} for e, v in history],
        }
        (folder / f"metrics_seed{seed}.json").write_text(json.dumps(record))


def test_scores_are_the_reported_epochs_and_the_lowest_mean_loss_wins(tmp_path):
    # value 1e-4: seeds at 0.5 and 0.7 on their last epoch (mean 0.6, std 0.1414);
    # value 1e-3: one seed lower than any other (0.4) but a mean of 0.65; under model
    # selection value 1e-3's seeds report epoch 1, whose losses are 0.9 and 0.2 (mean 0.55).
    a, b = tmp_path / "a" / "r", tmp_path / "b" / "r"
    _row(a, "r", [[(1, _val(0.9)), (2, _val(0.5, 0.6))], [(1, _val(0.8)), (2, _val(0.7, 0.8))]])
    _row(b, "r", [[(1, _val(0.9)), (2, _val(0.4))], [(1, _val(0.2)), (2, _val(0.9))]])
    folder, done = sweep.row_folder(a.parent, "r")
    assert folder == a and done["complete"]
    scores = {"1e-4": sweep.seed_scores(a), "1e-3": sweep.seed_scores(b)}
    assert [s["loss"] for s in scores["1e-4"]] == [0.5, 0.7]
    assert [s["epoch"] for s in scores["1e-4"]] == [2, 2]
    result = sweep.summarise("train.learning_rate", ["1e-4", "1e-3"], scores)
    first, second = result["rows"]
    assert first["value"] == 1e-4 and first["mean"]["loss"] == pytest.approx(0.6)
    assert first["std"]["loss"] == pytest.approx(0.2 / 2**0.5)
    assert first["mean"]["mass_acc"] == pytest.approx(0.7)
    assert second["mean"]["loss"] == pytest.approx(0.65)
    assert result["choice"] == {"value": 1e-4, "val_loss": pytest.approx(0.6)}
    text = sweep.table_markdown(result)
    assert "| 0.0001 | 0.6000 ± 0.1414 | 0.700 ± 0.141 |" in text
    assert "train.learning_rate = 0.0001 (0.6000)" in text

    c = tmp_path / "c" / "r"
    _row(c, "r", [[(1, _val(0.9)), (2, _val(0.4))], [(1, _val(0.2)), (2, _val(0.9))]], selected=1)
    assert [s["loss"] for s in sweep.seed_scores(c)] == [0.9, 0.2]


def test_rows_without_validation_or_unfinished_are_refused_by_name(tmp_path):
    none = tmp_path / "none" / "r"
    _row(none, "r", [[(1, None), (2, None)]])
    with pytest.raises(sweep.SweepError, match=r"metrics_seed0.json: field history\[epoch=2\]"):
        sweep.seed_scores(none)
    (none / "row_result.json").write_text(json.dumps({"key": "r", "complete": False}))
    with pytest.raises(sweep.SweepError, match="did not finish"):
        sweep.row_folder(none.parent, "r")
    with pytest.raises(sweep.SweepError, match="row 'other'"):
        sweep.row_folder(none.parent, "other")


@pytest.mark.parametrize(
    "options, message",
    [
        ("--field train.no_such --values 1,2", "train config has no field 'no_such'"),
        ("--field train.epochs --values 1", "at least two values"),
        ("--field epochs --values 1,2", "expected train.FIELD or model.FIELD"),
        ("--field train.epochs --values 1,2", "name the one to sweep with --row"),
        ("--row x --field train.epochs --values 1,2 -- --out y", "--out after --"),
        (
            "--row x --field train.epochs --values 1,2 -- --set train.epochs=3",
            "the sweep sets train.epochs",
        ),
    ],
)
def test_bad_sweeps_stop_before_training_with_a_clear_error(options, message, tmp_path):
    argv = ["table5", "--sweep-out", str(tmp_path), *options.split()]
    code, _, err = run(sweep.main, argv)
    assert code == 2 and message in err
