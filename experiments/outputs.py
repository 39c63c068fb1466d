"""What a run writes and prints: per-seed files, row and run results, the table, phase times.

See experiments/runner.py for the folder layout. Every file is written atomically.
"""

from __future__ import annotations

import shlex
import shutil
from pathlib import Path

import numpy as np

from experiments import tables
from experiments.cross_validation import describe_split
from experiments.paired import object_scores
from experiments.run_record import (
    PhaseTimer,
    read_json,
    source_revision,
    utc_now,
    versions,
    write_json,
)
from vitacphys_jax.metrics import aggregate_seeds

RUN_FILES = ("config.json", "results.json", "table.md", "phases.json", "label_distributions.png")
ROW_FILES = ("row_result.json", "training_curves.png")
ROW_PATTERNS = ("metrics_seed*.json", "predictions_seed*.npz")
SETTING_SCRIPTS = ("table2", "heldout", "in_distribution", "one_shot")


def row_result(p, seeds, rows_per_seed, train_s, test_s) -> dict:
    valid = [r for r in rows_per_seed if r is not None]
    agg = aggregate_seeds(valid)
    return {
        "key": p.variant.key,
        "label": p.variant.label,
        "protocol": p.variant.protocol,
        "ablation": p.model.ablation,
        "head": p.model.head,
        "weighting": p.train.task_weighting,
        "n_seeds": len(valid),
        "seeds": list(seeds),
        "per_seed": rows_per_seed,
        "mean": {k: m for k, (m, _) in agg.items()},
        "std": {k: s for k, (_, s) in agg.items()},
        "paper": p.paper,
        "fingerprint": p.fingerprint,
        "complete": True,
        "train_seconds": train_s,
        "test_seconds": test_s,
    }


def write_seed_outputs(
    folder: Path,
    variant,
    seeds,
    splits,
    rows,
    preds: dict,
    stacked: dict,
    history: list,
    data,
    steps_per_epoch: int,
    selected_epochs: list[int] | None = None,
) -> None:
    """metrics_seed<S>.json (test metrics, split, per-epoch history, the reported epoch when the
    model was selected on validation) and predictions_seed<S>.npz (every test window: episode id,
    t, predictions and labels) of each seed. Also each test object's scores ("per_object",
    experiments.paired), and under the object-level CV the model's split seed and fold."""
    episode_ids = np.asarray(data.loaded.episodes.episode_id)
    for i, (seed, split) in enumerate(zip(seeds, splits)):
        keep = stacked["weight"][i] > 0
        ep = stacked["episode"][i][keep]
        write_json(
            folder / f"metrics_seed{seed}.json",
            {
                "seed": seed,
                "protocol": variant.protocol,
                "row": variant.key,
                "test": rows[i],
                "split": {
                    **split.summary(),
                    "train_objects": split.train_objects,
                    "val_objects": split.val_objects,
                    "test_objects": split.test_objects,
                    **describe_split(split),
                },
                # small (a few numbers per object), so archived records keep what the paired
                # per-object analysis needs without the predictions
                "per_object": object_scores(
                    {k: preds[k][i][keep] for k in ("mass_class", "friction_class", "stiffness")},
                    {
                        "mass_class": data.host.mass_class[ep],
                        "friction_class": data.host.friction_class[ep],
                        "stiffness": data.host.stiffness[ep],
                        "episode": ep,
                    },
                    data.host.object_id[ep],
                ),
                "steps_per_epoch": steps_per_epoch,
                "selected_epoch": None if selected_epochs is None else selected_epochs[i],
                "history": [
                    {
                        **h,
                        "train": {k: v[i] for k, v in h["train"].items()},
                        "val": h["val"][i] if h.get("val") else None,
                        **({"selected": h["selected"][i]} if "selected" in h else {}),
                    }
                    for h in history
                ],
            },
        )
        tmp = folder / f".predictions_seed{seed}.tmp.npz"
        np.savez_compressed(
            tmp,
            episode_id=episode_ids[ep],
            t=stacked["t"][i][keep],
            **{f"pred_{k}": v[i][keep] for k, v in preds.items()},
            mass_class=data.host.mass_class[ep],
            friction_class=data.host.friction_class[ep],
            stiffness=data.host.stiffness[ep],
        )
        tmp.replace(folder / f"predictions_seed{seed}.npz")


def run_config(script, argv, options, dataset, seeds, device, plans) -> dict:
    """config.json of a run folder: what ran, on what, and each row's configs and fingerprint."""
    return {
        "script": script,
        "argv": list(argv),
        "options": options,
        "dataset": dataset,
        "seeds": seeds,
        "device": device,
        "versions": versions(),
        "source": source_revision(),
        "created": utc_now(),
        "rows": {
            p.variant.key: {
                "label": p.variant.label,
                "payload": p.payload,
                "fingerprint": p.fingerprint,
            }
            for p in plans
        },
    }


def table_head(title: str, script: str, rows: list[dict]) -> list[str]:
    """A run's table in the paper's layout under its title, then the legend."""
    first = "Setting" if script in SETTING_SCRIPTS else "Experiment"
    table = tables.markdown_table(tables.lines_for(rows), first)
    return [f"## {title}", "", table, "", tables.LEGEND, ""]


def results_summary(spec, options, data, rows_done, timer, complete, device, note=None) -> dict:
    return {
        "script": spec.name,
        "title": spec.description,
        "complete": complete,
        "note": note,
        "command": shlex.join(["python", f"experiments/{spec.name}.py", *options.argv]),
        "preset": options.preset,
        "device": device,
        "dataset": data.describe(),
        "rows": rows_done,
        "phases_s": dict(timer.seconds),
        "wall_time_s": timer.total(),
        "finished": utc_now(),
    }


def table_markdown(spec, results: dict) -> str:
    """The run's table in the paper's layout, legend, command, device, wall time and dataset."""
    ds = results["dataset"]
    wall = f"{results['wall_time_s']:.0f} s"
    if results.get("invocations", 1) > 1:  # resumed: the time of every invocation counts
        wall = (
            f"{results['wall_time_all_invocations_s']:.0f} s over {results['invocations']} "
            f"invocations (this one {wall})"
        )
    return "\n".join(
        [
            *table_head(spec.description, spec.name, results["rows"]),
            f"Command: `{results['command']}`  ",
            (
                f"Preset: {results['preset']}; device: "
                f"{results['device']['label']}; wall time {wall}  "
            ),
            (
                f"Dataset: {ds['kind']} ({ds['episodes']} episodes, {ds['objects']} objects, "
                f"manifest sha256 {ds['manifest_sha256'][:12]}), {ds['dir']}"
            ),
            "",
        ]
    )


def phases_log(out: Path, timer: PhaseTimer) -> list[dict]:
    path = out / "phases.json"
    old = read_json(path) if path.exists() else []
    return old + [{"at": utc_now(), "phases_s": dict(timer.seconds), "total_s": timer.total()}]


def summary_text(results: dict) -> str:
    """Wall time per phase, as a markdown table."""
    lines = ["| phase | seconds |", "|---|---:|"]
    lines += [f"| {name} | {s:.1f} |" for name, s in results["phases_s"].items()]
    lines.append(f"| total (wall) | {results['wall_time_s']:.1f} |")
    return "\n".join(lines)


def remove_run(out: Path) -> None:
    """Delete the files a run wrote into `out` (and its row folders), nothing else."""
    config = read_json(out / "config.json")
    for key in config.get("rows", {}):
        folder = out / key if (out / key).is_dir() else out
        shutil.rmtree(folder / "checkpoints", ignore_errors=True)
        for name in ROW_FILES:
            (folder / name).unlink(missing_ok=True)
        for pattern in ROW_PATTERNS:
            for path in folder.glob(pattern):
                path.unlink()
        if folder != out and not any(folder.iterdir()):
            folder.rmdir()
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
