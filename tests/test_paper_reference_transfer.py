"""Table V's transcription against the numbers the paper's text quotes from it (Sec. V-B)."""

import math

import pytest

from experiments.paper_reference import TABLE_V, TABLE_V_COLUMNS
from vitacphys_jax.metrics import TABLE_COLUMNS

ALL = ("tele", "aug", "h")


def _v(split, init, sources, column):
    return TABLE_V[(split, init, sources)].mean[column]


def test_twelve_rows_print_six_columns_and_leave_the_others_unset():
    assert len(TABLE_V) == 12
    for row in TABLE_V.values():
        printed = [c for c in TABLE_COLUMNS if not math.isnan(row.mean[c])]
        assert tuple(printed) == tuple(c for c in TABLE_COLUMNS if c in TABLE_V_COLUMNS)


def test_the_texts_fine_tuning_gains_on_ood_follow_from_the_table():
    # "pretraining followed by fine-tuning improves mass and friction-coefficient accuracy over
    # training from scratch by 36.8 and 14.0 percentage points, and reduces MAPE by 23.44"
    gain = lambda c: _v("ood", "pretrained", ALL, c) - _v("ood", "scratch", ALL, c)
    assert 100 * gain("mass_acc") == pytest.approx(36.8, abs=1e-9)
    assert 100 * gain("friction_acc") == pytest.approx(14.0, abs=1e-9)
    assert -gain("stiffness_mape") == pytest.approx(23.44, abs=1e-9)


def test_the_texts_augmentation_numbers_follow_from_the_table():
    # "adding augmented data ... improves mass accuracy from 54.4% to 63.9%, but decreases
    # friction-coefficient accuracy from 75.6% to 69.3% and increases MAPE from 20.29% to 21.54%"
    tele, aug = ("tele",), ("tele", "aug")
    assert (
        _v("ood", "pretrained", tele, "mass_acc"),
        _v("ood", "pretrained", aug, "mass_acc"),
    ) == (0.544, 0.639)
    assert (
        _v("ood", "pretrained", tele, "friction_acc"),
        _v("ood", "pretrained", aug, "friction_acc"),
    ) == (0.756, 0.693)
    assert (
        _v("ood", "pretrained", tele, "stiffness_mape"),
        _v("ood", "pretrained", aug, "stiffness_mape"),
    ) == (20.29, 21.54)
