"""Figures of a dataset: label distributions with the fixed class boundaries (the paper's
Figure 3) and a contact sheet of episodes (wrist RGB frames beside their tactile maps).

    python -m data_pipeline.figures DIR   # writes DIR/label_distributions.png and contact_sheet.png

The experiments reuse `plot_label_distributions` for their own datasets.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from data_pipeline.dataset_format import (
    episode_path,
    list_episode_ids,
    read_episode,
    read_objects_table,
)
from data_pipeline.ontology import read_ontology

LABEL_FIGURE = "label_distributions.png"
CONTACT_SHEET = "contact_sheet.png"
CLASS_COLOURS = ("#4C72B0", "#DD8452", "#55A868")


def _atomic_savefig(fig, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=150, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)


def plot_label_distributions(
    rows: list[dict], ontology, path: str | os.PathLike, title: str = ""
) -> None:
    """Per-object mass and friction (three classes at the fixed boundaries) and log10 stiffness.

    Args:
      rows: objects.csv rows (measured means). ontology: a `vitacphys_jax.ontology.Ontology`.
    """
    mass = np.array([r["mass_g_mean"] for r in rows], float)
    fric = np.array([r["friction_mean"] for r in rows], float)
    stiff = np.array([r["stiffness_n_per_mm_mean"] for r in rows], float)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    panels = (
        (axes[0], mass, ontology.mass_boundaries, "mass (g)", True),
        (axes[1], fric, ontology.friction_boundaries, "friction coefficient $\\mu_s$", False),
    )
    for ax, values, bounds, label, log in panels:
        edges = np.concatenate([[-np.inf], bounds, [np.inf]])
        bins = (
            np.geomspace(values.min() * 0.9, values.max() * 1.1, 25)
            if log
            else np.linspace(values.min() * 0.9, values.max() * 1.05, 25)
        )
        for k in range(3):
            sel = (values > edges[k]) & (values <= edges[k + 1])
            ax.hist(
                values[sel],
                bins=bins,
                color=CLASS_COLOURS[k],
                label=f"{('low', 'medium', 'high')[k]} ({sel.sum()})",
            )
        for b in bounds:
            ax.axvline(b, color="k", linestyle="--", linewidth=1)
        if log:
            ax.set_xscale("log")
        ax.set_xlabel(label)
        ax.set_ylabel("objects")
        ax.legend(fontsize=7, frameon=False)
    ax = axes[2]
    ax.hist(np.log10(stiff), bins=25, color="#8172B3")
    for e in ontology.stiffness_edges:
        ax.axvline(np.log10(e), color="k", linestyle=":", linewidth=0.8)
    ax.set_xlabel("log$_{10}$ stiffness (N/mm)")
    ax.set_ylabel("objects")
    ax.set_title("dotted: policy stiffness bins", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _atomic_savefig(fig, Path(path))


def _tactile_image(tactile_HW: np.ndarray) -> np.ndarray:
    """(180, 40) uint8 -> an RGB heat map, pads separated by white lines."""
    cmap = plt.get_cmap("inferno")
    vmax = max(int(tactile_HW.max()), 8)
    rgb = (cmap(tactile_HW / vmax)[..., :3] * 255).astype(np.uint8)
    rgb[59:61] = 255
    rgb[119:121] = 255
    return rgb


def plot_contact_sheet(episodes: list[dict], path: str | os.PathLike, n_frames: int = 6) -> None:
    """Rows of episodes: `n_frames` wrist frames from contact on, each with its tactile maps.

    Args:
      episodes: dicts with rgb `(T, 90, 160, 3)`, tactile `(T, 180, 40)`, contact_index, and a
        `label` string.
    """
    fig, axes = plt.subplots(
        len(episodes),
        2 * n_frames,
        figsize=(2.0 * n_frames * 1.25, 1.5 * len(episodes)),
        gridspec_kw={"width_ratios": [4, 1] * n_frames},
        squeeze=False,
    )
    for row, ep in enumerate(episodes):
        c, T = int(ep["contact_index"]), ep["rgb"].shape[0]
        frames = np.linspace(max(c - 2, 0), T - 1, n_frames).round().astype(int)
        for k, t in enumerate(frames):
            a_rgb, a_tac = axes[row, 2 * k], axes[row, 2 * k + 1]
            a_rgb.imshow(ep["rgb"][t])
            a_tac.imshow(_tactile_image(ep["tactile"][t]), aspect="auto")
            a_rgb.set_title(f"t={t - c:+d}", fontsize=7)
            for a in (a_rgb, a_tac):
                a.set_xticks([])
                a.set_yticks([])
        axes[row, 0].set_ylabel(ep["label"], fontsize=6, rotation=0, ha="right", va="center")
    fig.subplots_adjust(wspace=0.05, hspace=0.25)
    _atomic_savefig(fig, Path(path))


def write_figures(dataset_dir: str | os.PathLike, n_sheet: int = 6) -> list[Path]:
    """Both figures of a dataset folder (objects.csv, ontology.json and episodes must exist)."""
    dataset_dir = Path(dataset_dir)
    rows = read_objects_table(dataset_dir)
    ontology = read_ontology(dataset_dir)
    out = [dataset_dir / LABEL_FIGURE, dataset_dir / CONTACT_SHEET]
    plot_label_distributions(
        rows, ontology, out[0], title=f"{dataset_dir.name}: {len(rows)} objects"
    )
    ids = list_episode_ids(dataset_dir)
    if ids:
        pick = [
            ids[i] for i in np.linspace(0, len(ids) - 1, min(n_sheet, len(ids))).round().astype(int)
        ]
        episodes = []
        for eid in pick:
            ep = read_episode(episode_path(dataset_dir, eid))
            attrs = ep["attrs"]
            flags = " DROP" if attrs.get("dropped") else ""
            flags += " OVER" if attrs.get("over_force") else ""
            episodes.append(
                {
                    "rgb": ep["rgb"],
                    "tactile": ep["tactile"],
                    "contact_index": attrs["contact_index"],
                    "label": f"{attrs['object_id']}\n{attrs['protocol']}{flags}",
                }
            )
        plot_contact_sheet(episodes, out[1])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset", help="dataset folder")
    args = parser.parse_args(argv)
    for p in write_figures(args.dataset):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
