"""The paper's own results, transcribed from ViTacPhys.tex, for printing beside ours.

- Table II ("Physical-property prediction results averaged over three independent training runs"):
  one row per protocol. The paper gives mean +- std for mass accuracy, stiffness MAE and MAPE and
  friction accuracy, and means only for the other columns (their std is None here).
- Table III ("Input-modality ablation", held-out-object protocol): eight rows, means only.
- Table IV ("Ablation of multi-task loss weighting strategies and loss functions", held-out-object
  protocol): four rows, means only.
- Table V ("Human-to-robot transfer"): twelve rows (ID and OOD robot episodes x initialisation x
  training data), means of six columns only (mass acc and F1, stiffness MAE and MAPE, friction
  acc and F1); the columns Table V does not print are NaN.

Units are the paper's: accuracies and macro-F1 as fractions, MAE and RMSE in N/mm, MAPE and
Within-10/20 in percent, Pearson r unitless. Column keys are `vitacphys_jax.metrics.TABLE_COLUMNS`.
The "Ours" rows of Tables III and IV repeat Table II's held-out-object row.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from data_pipeline.splits import OBJECT_CV
from vitacphys_jax.metrics import TABLE_COLUMNS


class PaperRow(NamedTuple):
    """One row of a paper table: its printed label, per-column means, and stds where given."""

    table: str
    label: str
    mean: dict[str, float]
    std: dict[str, float | None]


def _row(table: str, label: str, values: tuple, stds: dict[str, float] | None = None) -> PaperRow:
    if len(values) != len(TABLE_COLUMNS):
        raise ValueError(
            f"{table} row {label!r}: {len(values)} values for {len(TABLE_COLUMNS)} columns"
        )
    stds = stds or {}
    return PaperRow(
        table,
        label,
        dict(zip(TABLE_COLUMNS, (float(v) for v in values))),
        {c: stds.get(c) for c in TABLE_COLUMNS},
    )


# Columns: mass acc, mass F1, stiffness MAE, RMSE, MAPE, Pearson r, W10, W20, friction acc, F1.
TABLE_II = {
    "in_distribution": _row(
        "Table II",
        "In distribution",
        (0.972, 0.970, 0.248, 0.386, 5.51, 0.980, 84.22, 96.56, 0.988, 0.984),
        {"mass_acc": 0.008, "stiffness_mae": 0.032, "stiffness_mape": 0.45, "friction_acc": 0.005},
    ),
    "held_out_object": _row(
        "Table II",
        "Held-out-object",
        (0.875, 0.866, 0.435, 0.577, 9.08, 0.947, 61.56, 89.64, 0.975, 0.971),
        {"mass_acc": 0.019, "stiffness_mae": 0.127, "stiffness_mape": 2.31, "friction_acc": 0.003},
    ),
    "one_shot": _row(
        "Table II",
        "One-shot",
        (0.492, 0.480, 0.837, 1.457, 16.84, 0.680, 49.47, 75.19, 0.569, 0.527),
        {"mass_acc": 0.072, "stiffness_mae": 0.045, "stiffness_mape": 0.95, "friction_acc": 0.089},
    ),
}

# Keys are vitacphys_jax.config.ABLATIONS ("none" is the paper's "Ours").
TABLE_III = {
    "no_tactile_content": _row(
        "Table III",
        "w/o tactile content, w text",
        (0.660, 0.648, 0.756, 1.152, 16.70, 0.769, 46.39, 80.69, 0.915, 0.905),
    ),
    "no_visual_content": _row(
        "Table III",
        "w/o visual content, w text",
        (0.660, 0.640, 0.668, 0.853, 13.12, 0.887, 45.97, 79.79, 0.844, 0.862),
    ),
    "no_visual_flow": _row(
        "Table III",
        "w/o visual flow, w text",
        (0.757, 0.751, 0.457, 0.579, 9.44, 0.942, 59.70, 88.39, 0.905, 0.886),
    ),
    "no_tactile_flow": _row(
        "Table III",
        "w/o tactile flow, w text",
        (0.736, 0.727, 0.412, 0.563, 8.54, 0.950, 70.87, 89.52, 0.888, 0.870),
    ),
    "no_flow": _row(
        "Table III",
        "w/o both flow, w text",
        (0.661, 0.662, 0.858, 1.366, 18.91, 0.633, 56.94, 73.47, 0.898, 0.857),
    ),
    "text_only": _row(
        "Table III",
        "Text only",
        (0.542, 0.525, 0.769, 1.943, 25.37, 0.580, 42.37, 70.00, 0.742, 0.740),
    ),
    "no_text": _row(
        "Table III",
        "w/o text",
        (0.810, 0.827, 0.630, 0.796, 12.43, 0.900, 56.46, 77.36, 0.981, 0.978),
    ),
    "none": _row(
        "Table III",
        "Ours",
        (0.875, 0.866, 0.435, 0.577, 9.08, 0.947, 61.56, 89.64, 0.975, 0.971),
    ),
}

# Keys name the loss variant: task weighting ("manual", "dwa", "gradnorm") or the CE head.
TABLE_IV = {
    "manual": _row(
        "Table IV",
        "Manual loss weights",
        (0.778, 0.799, 0.540, 0.714, 11.01, 0.922, 59.51, 83.06, 0.935, 0.938),
    ),
    "dwa": _row(
        "Table IV",
        "DWA loss weights",
        (0.762, 0.772, 0.576, 0.764, 12.38, 0.880, 54.72, 84.44, 0.947, 0.950),
    ),
    "cross_entropy": _row(
        "Table IV",
        "Cross entropy",
        (0.635, 0.657, 0.534, 0.730, 10.07, 0.945, 59.38, 85.14, 0.979, 0.978),
    ),
    "ours": _row(
        "Table IV",
        "Ours",
        (0.875, 0.866, 0.435, 0.577, 9.08, 0.947, 61.56, 89.64, 0.975, 0.971),
    ),
}


def reference_row(
    protocol: str, ablation: str = "none", head: str = "ordinal", weighting: str = "gradnorm"
) -> PaperRow | None:
    """The paper's row for this configuration, or None where the paper reports none.

    The paper changes one thing at a time from "Ours" (ordinal heads, GradNorm, all modalities):
    the protocol (Table II), the modalities on held-out objects (Table III), or the loss on
    held-out objects (Table IV). Any other combination has no published counterpart. Our
    object-level cross-validation ("object_cv") has none either: its nearest are the rows of the
    paper's held-out-object protocol, which are returned (and printed as being for that protocol).
    """
    if protocol == OBJECT_CV:
        protocol = "held_out_object"
    changed = (ablation != "none") + (head != "ordinal") + (weighting != "gradnorm")
    if changed == 0:
        return TABLE_II.get(protocol)
    if protocol != "held_out_object" or changed > 1:
        return None
    if ablation != "none":
        return TABLE_III.get(ablation)
    if head == "ce":
        return TABLE_IV["cross_entropy"]
    return TABLE_IV.get(weighting)


TABLE_V_COLUMNS = (
    "mass_acc", "mass_f1", "stiffness_mae", "stiffness_mape", "friction_acc", "friction_f1",
)
# Training-data sources of a Table V row, in the table's column order (Tele., Aug., H).
TRANSFER_SOURCES = ("tele", "aug", "h")
# (split, init, sources) -> the six printed values. Init "scratch" trains from a random start,
# "pretrained" fine-tunes the in-distribution model pretrained on 80 % of the human episodes.
_TABLE_V_VALUES = {
    ("id", "scratch", ("tele",)): (0.998, 0.996, 0.217, 5.10, 1.000, 1.000),
    ("id", "scratch", ("tele", "aug", "h")): (0.960, 0.966, 0.315, 6.78, 0.965, 0.973),
    ("id", "pretrained", ("tele",)): (0.907, 0.912, 0.201, 4.66, 0.949, 0.960),
    ("id", "pretrained", ("tele", "h")): (0.926, 0.927, 0.164, 3.66, 0.986, 0.989),
    ("id", "pretrained", ("tele", "aug")): (0.922, 0.908, 0.171, 3.97, 0.950, 0.962),
    ("id", "pretrained", ("tele", "aug", "h")): (0.910, 0.917, 0.203, 4.34, 0.962, 0.971),
    ("ood", "scratch", ("tele",)): (0.445, 0.340, 1.268, 35.90, 0.587, 0.443),
    ("ood", "scratch", ("tele", "aug", "h")): (0.412, 0.454, 1.596, 42.45, 0.687, 0.639),
    ("ood", "pretrained", ("tele",)): (0.544, 0.511, 0.781, 20.29, 0.756, 0.722),
    ("ood", "pretrained", ("tele", "h")): (0.609, 0.656, 0.850, 21.07, 0.654, 0.647),
    ("ood", "pretrained", ("tele", "aug")): (0.639, 0.660, 0.837, 21.54, 0.693, 0.650),
    ("ood", "pretrained", ("tele", "aug", "h")): (0.780, 0.752, 0.766, 19.01, 0.827, 0.822),
}


def _transfer_label(split: str, init: str, sources: tuple[str, ...]) -> str:
    init_text = "scratch" if init == "scratch" else "fine-tuned"
    data = "+".join({"tele": "Tele", "aug": "Aug", "h": "H"}[s] for s in sources)
    return f"{split.upper()}, {init_text}, {data}"


TABLE_V = {
    key: PaperRow(
        "Table V",
        _transfer_label(*key),
        {c: float(dict(zip(TABLE_V_COLUMNS, values)).get(c, math.nan)) for c in TABLE_COLUMNS},
        {c: None for c in TABLE_COLUMNS},
    )
    for key, values in _TABLE_V_VALUES.items()
}
