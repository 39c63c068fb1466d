"""Finished rows shared between run folders: found by fingerprint, copied without checkpoints.

A row's fingerprint (experiments.runner.plan_rows) covers everything its training depends on, so
a finished row of another run folder with the same fingerprint is the same training: `--reuse`
takes it instead of training again, and `experiments.combine_runs` gathers rows that were trained
as separate processes into one table.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from experiments.run_record import read_json, row_folders, write_json

# What a reused row brings along besides its row_result.json (not its checkpoints).
REUSED_ROW_FILES = ("metrics_seed*.json", "predictions_seed*.npz", "training_curves.png")


def find_finished_row(
    fingerprint: str, runs: tuple[Path, ...] | list[Path], exclude: Path | None = None
) -> tuple[Path, Path, dict] | None:
    """The first finished row with this fingerprint among the row folders of `runs`, as
    (run folder, row folder, its row_result.json); None when there is none. `exclude` (a row
    folder) is skipped: a row never reuses itself."""
    skip = exclude.resolve() if exclude is not None else None
    for run in runs:
        for folder in row_folders(run):
            path = folder / "row_result.json"
            if folder.resolve() == skip or not path.exists():
                continue
            done = read_json(path)
            if done.get("complete") and done.get("fingerprint") == fingerprint:
                return run, folder, done
    return None


def adopt_row(run: Path, folder: Path, done: dict, target: Path) -> dict:
    """Copy a finished row's files from `folder` (a row folder of `run`) into `target` and write
    its row_result.json there with `reused_from`; returns that row result."""
    target.mkdir(parents=True, exist_ok=True)
    # A Table V row also holds its OOD test's files, in the folder its additional row names.
    subfolders = [extra["folder"] for extra in done.get("additional_rows", []) if "folder" in extra]
    for sub in ("", *subfolders):
        (target / sub).mkdir(parents=True, exist_ok=True)
        for pattern in REUSED_ROW_FILES:
            for f in (folder / sub).glob(pattern):
                shutil.copy2(f, target / sub / f.name)
    # Named by run (and row) folder, not by path: results files travel between machines.
    done = {**done, "reused_from": "/".join(folder.parts[len(run.parts) - 1 :])}
    write_json(target / "row_result.json", done)
    return done
