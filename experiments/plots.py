"""Figures of a run: training curves, and the dataset's label distributions (paper Fig. 3).

Both are written atomically as PNG (a temporary file in the same folder, then os.replace), with
matplotlib's non-interactive Agg backend.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from experiments.run_record import FILE_MODE
from vitacphys_jax.losses import TASKS
from vitacphys_jax.ontology import Ontology

COLOURS = ("#4c78a8", "#f58518", "#54a24b")


def save_figure(fig, path: str | os.PathLike) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, FILE_MODE)
    try:
        fig.savefig(tmp, format="png", dpi=90)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    finally:
        plt.close(fig)


def _band(ax, epochs, values_ES, label, colour):
    v = np.asarray(values_ES, np.float64)
    ax.plot(epochs, v.mean(axis=1), label=label, color=colour)
    if v.shape[1] > 1:
        ax.fill_between(epochs, v.min(axis=1), v.max(axis=1), color=colour, alpha=0.2)


def training_curves(history: Sequence[dict], path: str | os.PathLike, title: str) -> None:
    """Per epoch: training losses and task weights, validation accuracies and stiffness MAPE.

    Lines are means over seeds, shaded bands the range over seeds. `history` is the training
    loop's (experiments.training): {"epoch", "train": {name: [per seed]}, "val": [row or None]}.
    """
    epochs = [h["epoch"] for h in history]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), layout="constrained")
    colours = dict(zip(TASKS, COLOURS))
    for task in TASKS:
        loss = [h["train"].get(f"loss/{task}") for h in history]
        if all(x is not None for x in loss) and epochs:
            _band(axes[0, 0], epochs, loss, task, colours[task])
        weight = [h["train"].get(f"weight/{task}") for h in history]
        if all(x is not None for x in weight) and epochs:
            _band(axes[0, 1], epochs, weight, task, colours[task])
    axes[0, 0].set(title="training loss (per task, unweighted)", xlabel="epoch")
    axes[0, 1].set(title="task weights", xlabel="epoch")
    with_val = [h for h in history if h.get("val") and all(r is not None for r in h["val"])]
    if with_val:
        ve = [h["epoch"] for h in with_val]
        for key, colour in (("mass_acc", colours["mass"]), ("friction_acc", colours["friction"])):
            _band(axes[1, 0], ve, [[r[key] for r in h["val"]] for h in with_val], key, colour)
        _band(
            axes[1, 1],
            ve,
            [[r["stiffness_mape"] for r in h["val"]] for h in with_val],
            "stiffness MAPE",
            colours["stiffness"],
        )
        axes[1, 0].set(title="validation accuracy (episode-balanced)", xlabel="epoch", ylim=(0, 1))
        axes[1, 1].set(title="validation stiffness MAPE (%)", xlabel="epoch")
    else:
        for ax in axes[1]:
            ax.text(
                0.5, 0.5, "no validation split", ha="center", va="center", transform=ax.transAxes
            )
            ax.set_axis_off()
    for ax in axes.flat:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        if ax.lines:
            ax.legend(fontsize=8)
    fig.suptitle(title)
    save_figure(fig, path)


def label_distributions(
    objects: Sequence[dict], ontology: Ontology, path: str | os.PathLike, title: str = ""
) -> None:
    """Object-level mass, stiffness and friction with the fixed class boundaries (Fig. 3): the
    dataset figure of `data_pipeline.figures`, the same one the generator writes."""
    from data_pipeline.figures import plot_label_distributions

    plot_label_distributions(list(objects), ontology, path, title)


def per_object_scatter(rows: Sequence[dict], path: str | os.PathLike, title: str) -> None:
    """The network against the tactile probe, one point per test object (its scores averaged
    over the splits that tested it): mass and friction accuracy, stiffness MAPE (log axes).
    Points above the diagonal favour the network (below, for MAPE). rows: `per_object.compare`'s."""
    panels = (("mass_acc", "mass accuracy", False), ("friction_acc", "friction accuracy", False),
              ("stiffness_mape", "stiffness MAPE %", True))
    objects = sorted({r["object"] for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    for ax, (key, label, log) in zip(axes, panels):
        x = [np.mean([r["tactile"][key] for r in rows if r["object"] == o]) for o in objects]
        y = [np.mean([r["network"][key] for r in rows if r["object"] == o]) for o in objects]
        ax.scatter(x, y, s=18, alpha=0.75)
        lo, hi = (min(x + y) * 0.8, max(x + y) * 1.25) if log else (-0.05, 1.05)
        ax.plot([lo, hi], [lo, hi], color="grey", lw=0.8, ls="--")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_xlabel(f"tactile probe: {label}")
        ax.set_ylabel(f"network: {label}")
    fig.suptitle(f"{title} ({len(objects)} test objects)")
    fig.tight_layout()
    save_figure(fig, path)
