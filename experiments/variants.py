"""The rows of each experiment: what each row changes from the base configuration.

A `Variant` is one row of a table: a protocol, and changes to the ModelConfig / TrainConfig. The
row lists here are the paper's (Table II: three protocols; Table III: eight input-modality rows on
held-out objects; Table IV: four loss rows on held-out objects), in the paper's order, and the
diagnosis ladder's (experiments/ladder.py): the tactile modality alone, then one input more per
rung.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from experiments.paper_reference import (
    TABLE_II,
    TABLE_III,
    TABLE_IV,
    TABLE_V,
    PaperRow,
    reference_row,
)
from vitacphys_jax.config import ABLATIONS

PROTOCOL_LABELS = {
    "in_distribution": "In distribution",
    "held_out_object": "Held-out-object",
    "one_shot": "One-shot",
}


@dataclasses.dataclass(frozen=True)
class Variant:
    """One row: `key` names its folder and `--rows` entry; `label` is printed."""

    key: str
    label: str
    protocol: str
    model: tuple[tuple[str, Any], ...] = ()
    train: tuple[tuple[str, Any], ...] = ()
    paper: PaperRow | None = None
    # The transfer protocol (Table V): training sources ("tele", "aug", "h") and initialisation
    # ("scratch" or "pretrained"); the OOD evaluation's paper row.
    sources: tuple[str, ...] = ()
    init: str = "scratch"
    paper_ood: PaperRow | None = None

    def model_changes(self) -> dict[str, Any]:
        return dict(self.model)

    def train_changes(self) -> dict[str, Any]:
        return dict(self.train)


def single_protocol(protocol: str, ablation: str, head: str, weighting: str) -> Variant:
    """The one row of heldout.py / in_distribution.py / one_shot.py (with command-line changes)."""
    label = PROTOCOL_LABELS[protocol]
    changes = [
        n
        for n, v, d in (
            ("ablation " + ablation, ablation, "none"),
            ("cross entropy", head, "ordinal"),
            (weighting + " weighting", weighting, "gradnorm"),
        )
        if v != d
    ]
    if changes:
        label += " (" + ", ".join(changes) + ")"
    return Variant(
        protocol, label, protocol, paper=reference_row(protocol, ablation, head, weighting)
    )


def protocol_rows(protocol: str):
    """The `rows(options)` function of a one-protocol script: its single row, with the options'
    --ablation / --loss / --weighting applied."""

    def rows(options) -> tuple[Variant, ...]:
        return (
            single_protocol(
                protocol,
                options.ablation or "none",
                options.loss or "ordinal",
                options.weighting or "gradnorm",
            ),
        )

    return rows


TABLE2_ROWS = tuple(
    Variant(p, PROTOCOL_LABELS[p], p, paper=TABLE_II[p])
    for p in ("in_distribution", "held_out_object", "one_shot")
)

# Table III order; "ours" is the full model.
TABLE3_ROWS = tuple(
    Variant(
        "ours" if ablation == "none" else ablation,
        TABLE_III[ablation].label,
        "held_out_object",
        model=(("ablation", ablation),),
        paper=TABLE_III[ablation],
    )
    # The paper lists the ablations in the config's order and the full model last.
    for ablation in (*ABLATIONS[1:], "none")
)

# Table IV: manual (equal) weights, DWA, cross entropy (with GradNorm), ours (ordinal + GradNorm).
TABLE4_ROWS = (
    Variant(
        "manual",
        TABLE_IV["manual"].label,
        "held_out_object",
        train=(("task_weighting", "manual"), ("manual_weights", (1.0, 1.0, 1.0))),
        paper=TABLE_IV["manual"],
    ),
    Variant(
        "dwa",
        TABLE_IV["dwa"].label,
        "held_out_object",
        train=(("task_weighting", "dwa"),),
        paper=TABLE_IV["dwa"],
    ),
    Variant(
        "cross_entropy",
        TABLE_IV["cross_entropy"].label,
        "held_out_object",
        model=(("head", "ce"),),
        paper=TABLE_IV["cross_entropy"],
    ),
    Variant(
        "ours",
        TABLE_IV["ours"].label,
        "held_out_object",
        model=(("head", "ordinal"),),
        train=(("task_weighting", "gradnorm"),),
        paper=TABLE_IV["ours"],
    ),
)


def select_rows(rows: tuple[Variant, ...], keys: tuple[str, ...] | None) -> tuple[Variant, ...]:
    """The rows named by `keys` (all when None), in table order; unknown keys raise ValueError."""
    if keys is None:
        return rows
    known = [r.key for r in rows]
    unknown = [k for k in keys if k not in known]
    if unknown:
        raise ValueError(f"unknown row(s) {unknown}; this table's rows are {known}")
    return tuple(r for r in rows if r.key in keys)


# The diagnosis ladder on held-out objects, simplest network first: each rung adds one input to
# the one before (the tactile flow, then text or the visual streams), up to the full model. Beside
# the tactile probe of the same splits (data_pipeline.learnability), the first rung that falls
# below the probe names the input that the network learns the wrong lesson from.
LADDER_ROWS = (
    Variant(
        "tactile_content_only",
        "Tactile content",
        "held_out_object",
        model=(("ablation", "tactile_content_only"),),
    ),
    Variant(
        "tactile_only",
        "Tactile content + flow",
        "held_out_object",
        model=(("ablation", "tactile_only"),),
    ),
    Variant(
        "tactile_text",
        "Tactile + text",
        "held_out_object",
        model=(("ablation", "tactile_text"),),
    ),
    Variant(
        "no_text",
        "Tactile + visual (no text)",
        "held_out_object",
        model=(("ablation", "no_text"),),
        paper=TABLE_III["no_text"],
    ),
    Variant(
        "ours",
        "Full model",
        "held_out_object",
        model=(("ablation", "none"),),
        paper=TABLE_II["held_out_object"],
    ),
)


def _transfer_row(init: str, sources: tuple[str, ...]) -> Variant:
    names = {"tele": "Tele", "aug": "Aug", "h": "H"}
    key = ("ft" if init == "pretrained" else "scratch") + "-" + "-".join(sources)
    label = ("Fine-tuned" if init == "pretrained" else "From scratch") + ", " + "+".join(
        names[s] for s in sources
    )
    return Variant(
        key,
        label,
        "transfer",
        sources=sources,
        init=init,
        paper=TABLE_V[("id", init, sources)],
        paper_ood=TABLE_V[("ood", init, sources)],
    )


# Table V's six trainings in the paper's order; each is tested on the ID and the OOD episodes.
TABLE5_ROWS = tuple(
    _transfer_row(init, sources)
    for init, sources in (
        ("scratch", ("tele",)),
        ("scratch", ("tele", "aug", "h")),
        ("pretrained", ("tele",)),
        ("pretrained", ("tele", "h")),
        ("pretrained", ("tele", "aug")),
        ("pretrained", ("tele", "aug", "h")),
    )
)
