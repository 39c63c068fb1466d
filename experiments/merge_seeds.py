"""Gather the seeds of one run, trained as separate runs, into one run folder.

    python -m experiments.merge_seeds --out runs/heldout-paper runs/hp-s0 runs/hp-s1 runs/hp-s2

Seeds are independent trainings (own split, initialisation and data order), so a run of seeds
0-2 can be trained as three runs of one seed each (`--seeds 1 --first-seed S`), e.g. one after
another in calls of limited length. This writes the folder that one run of all those seeds would
have written, for `experiments.results_md`: results.json with each row's per-seed metrics in seed
order and their mean and sample std recomputed, config.json, table.md, and each row's per-seed
files (not its checkpoints). The runs must be finished runs of one script with the same recorded
options but for the seeds and where and how long they ran (`combine_runs.training_argv`), on one
dataset (manifest sha256), with disjoint seeds; otherwise the merge is refused with what differs.
Each merged row's fingerprint is derived from its sources' (a merged row is not a `--reuse`
source for a new training: its seeds were not trained together).

Exit codes: 0 written; 2 refused (the message names the run folder and what is wrong).
"""

from __future__ import annotations

import argparse
import hashlib
import shlex
import shutil
import sys
from pathlib import Path

from experiments import combine_runs, outputs
from experiments.run_record import row_folders, utc_now, write_json, write_text
from vitacphys_jax.metrics import aggregate_seeds

# Recorded options that differ between the seed runs of one training.
_SEED_OPTIONS = {"seeds", "first_seed", "out", "time_budget_s", "resume", "overwrite", "argv"}
_SEED_FILES = ("metrics_seed", "predictions_seed")


class MergeError(ValueError):
    """Runs that cannot be merged; the message names the run folder and says why."""


def _seed_argv(argv: list[str]) -> list[str]:
    """Recorded arguments without the seeds and where and how long the run went."""
    out, skip = [], 0
    for word in combine_runs.training_argv(argv):
        if skip:
            skip -= 1
            continue
        name = word.split("=", 1)[0]
        if name in ("--seeds", "--first-seed"):
            skip = 0 if "=" in word else 1
            continue
        out.append(word)
    return out


def _check_same_training(runs, records) -> None:
    (run0, config0, results0) = runs[0], *records[0]
    options0 = {k: v for k, v in config0["options"].items() if k not in _SEED_OPTIONS}
    seen: dict[int, Path] = {}
    for run, (config, results) in zip(runs, records):
        if config["script"] != config0["script"]:
            raise MergeError(f"{run}: a run of {config['script']}.py, not {config0['script']}.py")
        options = {k: v for k, v in config["options"].items() if k not in _SEED_OPTIONS}
        differ = sorted(
            k for k in options0.keys() | options.keys() if options0.get(k) != options.get(k)
        )
        if differ:
            raise MergeError(f"{run}: options differ from {run0}'s: {', '.join(differ)}")
        if _seed_argv(config["argv"]) != _seed_argv(config0["argv"]):
            raise MergeError(f"{run}: arguments differ from {run0}'s")
        if results["dataset"]["manifest_sha256"] != results0["dataset"]["manifest_sha256"]:
            raise MergeError(f"{run}: another dataset than {run0}'s (manifest sha256 differs)")
        if [r["key"] for r in results["rows"]] != [r["key"] for r in results0["rows"]]:
            raise MergeError(f"{run}: other rows than {run0}'s")
        for seed in config["seeds"]:
            if seed in seen:
                raise MergeError(f"{run}: seed {seed} is also in {seen[seed]}")
            seen[seed] = run


def _merged_row(rows: list[dict]) -> dict:
    pairs = sorted(
        ((s, m) for r in rows for s, m in zip(r["seeds"], r["per_seed"])), key=lambda p: p[0]
    )
    valid = [m for _, m in pairs if m is not None]
    agg = aggregate_seeds(valid)
    digest = hashlib.sha256("".join(r["fingerprint"] for r in rows).encode()).hexdigest()
    return {
        **rows[0],
        "n_seeds": len(valid),
        "seeds": [s for s, _ in pairs],
        "per_seed": [m for _, m in pairs],
        "mean": {k: m for k, (m, _) in agg.items()},
        "std": {k: s for k, (_, s) in agg.items()},
        "fingerprint": f"merged-{digest}",
        "merged_fingerprints": [r["fingerprint"] for r in rows],
        "train_seconds": sum(r["train_seconds"] for r in rows),
        "test_seconds": sum(r["test_seconds"] for r in rows),
    }


def _copy_seed_files(run: Path, seeds: list[int], out: Path) -> None:
    """Each row's per-seed files, and its curves as training_curves_seeds<S-...>.png."""
    for src in row_folders(run):
        if src.name == "checkpoints":
            continue
        dst = out if src == run else out / src.name
        dst.mkdir(parents=True, exist_ok=True)
        for f in src.iterdir():
            if f.is_file() and f.name.startswith(_SEED_FILES):
                shutil.copy2(f, dst / f.name)
        curves = src / "training_curves.png"
        if curves.is_file():
            shutil.copy2(curves, dst / f"training_curves_seeds{'-'.join(map(str, seeds))}.png")


def merge(runs: list[Path], out: Path, argv: list[str] = (), overwrite: bool = False) -> dict:
    """Write the merged run folder `out`; returns its results.json. Raises MergeError."""
    if len(runs) < 2:
        raise MergeError("give at least two run folders")
    if out.resolve() in {r.resolve() for r in runs}:
        raise MergeError(f"{out}: --out must be a new folder, not one of the runs merged")
    records = [combine_runs._read_finished(run) for run in runs]
    _check_same_training(runs, records)
    if (out / "config.json").exists():
        if not overwrite:
            raise MergeError(f"{out}: already holds a run; pass --overwrite to replace it")
        outputs.remove_run(out)
    out.mkdir(parents=True, exist_ok=True)
    order = sorted(range(len(runs)), key=lambda i: min(records[i][0]["seeds"]))
    runs, records = [runs[i] for i in order], [records[i] for i in order]
    config0, results0 = records[0]
    rows = [
        _merged_row([results["rows"][i] for _, results in records])
        for i in range(len(results0["rows"]))
    ]
    seeds = sorted(s for config, _ in records for s in config["seeds"])
    sources = [
        {
            "run": run.name,
            "seeds": config["seeds"],
            "command": results["command"],
            "device": results["device"]["label"],
            "wall_time_s": results["wall_time_s"],
            "finished": results["finished"],
        }
        for run, (config, results) in zip(runs, records)
    ]
    for run, (config, _) in zip(runs, records):
        _copy_seed_files(run, config["seeds"], out)
    command = shlex.join(["python", "-m", "experiments.merge_seeds", *argv])
    options = {**config0["options"], "seeds": len(seeds), "first_seed": seeds[0], "out": str(out)}
    config = {
        **config0,
        "argv": list(argv),
        "options": options,
        "seeds": seeds,
        "rows": {
            r["key"]: {**config0["rows"][r["key"]], "fingerprint": r["fingerprint"]} for r in rows
        },
        "merged_from": sources,
    }
    write_json(out / "config.json", config)
    devices = sorted({s["device"] for s in sources})
    results = {
        **results0,
        "command": command,
        "device": results0["device"] if len(devices) == 1 else {"label": "; ".join(devices)},
        "rows": rows,
        "merged_from": sources,
        "wall_time_s": sum(s["wall_time_s"] for s in sources),
        "finished": utc_now(),
    }
    for key in ("invocations", "wall_time_all_invocations_s", "phases_s"):
        results.pop(key, None)
    write_json(out / "results.json", results)
    figure = runs[0] / "label_distributions.png"
    if figure.exists():
        shutil.copy2(figure, out / "label_distributions.png")
    write_text(out / "table.md", table_markdown(results))
    return results


def table_markdown(results: dict) -> str:
    ds = results["dataset"]
    lines = [
        *outputs.table_head(results["title"], results["script"], results["rows"]),
        (f"Merged by `{results['command']}` from one run per seed of the {results['preset']} "
        f"preset on the dataset {ds['dir']} (manifest sha256 {ds['manifest_sha256'][:12]}):"),
        "",
    ]
    lines += [
        f"- seeds {s['seeds']}: `{s['command']}` ({s['device']}, {s['wall_time_s']:.0f} s)"
        for s in results["merged_from"]
    ]
    return "\n".join([*lines, ""])


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="python -m experiments.merge_seeds",
        description="Gather the seeds of one run, trained as separate runs, into one run folder.",
    )
    parser.add_argument(
        "runs", nargs="+", type=Path, help="finished runs of one script, one per seed group"
    )
    parser.add_argument("--out", required=True, type=Path, help="the merged run folder")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it holds a run")
    args = parser.parse_args(argv)
    try:
        results = merge(args.runs, args.out, argv, args.overwrite)
    except (MergeError, combine_runs.CombineError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(table_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
