"""The diagnosis ladder's verdict logic by hand (end to end, reusing a trained row: test_cv.py)."""

from experiments import ladder_table


def _row(key, mass, fric, r, mape, per_seed=None):
    mean = {
        "mass_acc": mass,
        "friction_acc": fric,
        "stiffness_pearson_r": r,
        "stiffness_mape": mape,
    }
    return {
        "key": key,
        "label": key,
        "n_seeds": 2,
        "mean": mean,
        "std": dict.fromkeys(mean, 0.0),
        "per_seed": per_seed or [mean, mean],
    }


def test_first_rung_below_the_probe_per_metric_by_hand():
    probe = _row("probe", 0.80, 0.60, 0.70, 120.0)
    rows = [
        _row("a", 0.85, 0.55, 0.75, 110.0),  # below on friction only
        _row("b", 0.70, 0.65, 0.72, 130.0),  # below on mass and MAPE
        _row("c", 0.90, 0.70, 0.60, 100.0),  # below on r
    ]
    assert ladder_table.below_probe(rows[0], probe) == ["friction_acc"]
    assert ladder_table.below_probe(rows[1], probe) == ["mass_acc", "stiffness_mape"]
    assert ladder_table.first_below(rows, probe) == {
        "mass_acc": "b",
        "friction_acc": "a",
        "stiffness_pearson_r": "c",
        "stiffness_mape": "b",
    }
    # equal to the probe is not beating it
    assert ladder_table.below_probe(_row("d", 0.80, 0.61, 0.71, 119.0), probe) == ["mass_acc"]
    seeds = [dict(probe["mean"], mass_acc=0.9), dict(probe["mean"], mass_acc=0.7)]
    assert ladder_table.seeds_beating(_row("e", 0, 0, 0, 0, seeds), probe, "mass_acc") == (1, 2)
