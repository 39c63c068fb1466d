"""Gather the rows of one table, trained as separate runs, into one run folder.

    python -m experiments.combine_runs --out runs/ablation_modalities-paper \\
        runs/abl-ours runs/abl-no_flow runs/abl-no_text [--reuse runs/heldout-paper]

The rows of a multi-row script (Tables II-V) may train as separate processes at once
(`--rows KEY --out DIR` each, for example several on one GPU). A Table V row brings its OOD test
(its `ood/` files and its `<key>-ood` row); `--pretrained DIR` says where Table V's pretrained run
is when the runs were copied from the machine that trained them. This writes the folder that the
script would have written had it run those rows itself: one results.json, config.json and
table.md in the paper's layout, and each row's per-seed files (not its checkpoints), for
`experiments.results_md`. Nothing is trained and the dataset is not read: the table's rows are
planned again from the first run's recorded options and dataset (`runner.plan_rows`), and a row
is taken only where its fingerprint is the planned one, so runs made with other settings, seeds
or another dataset are refused with the fields that differ. `--reuse` folders may hold runs of
other scripts whose rows are the same training (the full model's row of Table III is Table IV's
"ours"), as with the scripts' own `--reuse`, and may be combined folders or their archived
records (`experiments.results_md --archive`), whose rows keep the run that trained them: a later
session trains only the rows still missing. Rows found nowhere are listed as not run.

Exit codes: 0 written; 2 refused (the message names the run folder and what is wrong).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import shutil
import sys
from pathlib import Path

from experiments import (
    ablation_losses,
    ablation_modalities,
    cross_validation,
    table2,
    table5,
    tables,
)
from experiments.cli import Options, parse_options
from experiments.outputs import remove_run, run_config, table_head
from experiments.reuse import adopt_row, find_finished_row
from experiments.run_record import (
    payload_differences,
    read_json,
    utc_now,
    write_json,
    write_text,
)

MULTI_ROW_SCRIPTS = {
    m.SPEC.name: m for m in (table2, ablation_modalities, ablation_losses, table5)
}
# Options that say where and how long a run went, not what it trained.
_RUN_ONLY = {
    "--rows": 1,
    "--out": 1,
    "--reuse": 1,
    "--time-budget-s": 1,
    "--resume": 0,
    "--overwrite": 0,
}


class CombineError(ValueError):
    """A run folder that cannot be combined; the message names it and says why."""


def _read_finished(run: Path) -> tuple[dict, dict]:
    for name in ("config.json", "results.json"):
        if not (run / name).is_file():
            raise CombineError(f"{run}: no {name} (not a run folder, or stopped before any row)")
    config, results = read_json(run / "config.json"), read_json(run / "results.json")
    if not results.get("complete"):
        raise CombineError(f"{run}: run incomplete ({results.get('note')}); finish it first")
    return config, results


def training_argv(argv: list[str]) -> list[str]:
    """A run's recorded arguments without those that only say where and how long it ran."""
    out, skip = [], 0
    for word in argv:
        if skip:
            skip -= 1
            continue
        name = word.split("=", 1)[0]
        if name in _RUN_ONLY:
            skip = 0 if "=" in word else _RUN_ONLY[name]
            continue
        out.append(word)
    return out


def _recorded_options(config: dict, spec, out: Path) -> Options:
    options = parse_options(training_argv(config["argv"]) + ["--out", str(out)], spec)
    return dataclasses.replace(options, rows=None)


def _source_entry(run: Path, keys: list[str], config: dict, results: dict) -> dict:
    phases = run / "phases.json"
    invocations = read_json(phases) if phases.exists() else [{"total_s": results["wall_time_s"]}]
    return {
        "run": run.name,
        "rows": keys,
        "script": results["script"],
        "command": results["command"],
        "device": results["device"]["label"],
        "wall_time_s": sum(i["total_s"] for i in invocations),
        "invocations": len(invocations),
        "finished": results["finished"],
        "source": config.get("source", {}).get("commit"),
        "source_dirty": config.get("source", {}).get("dirty"),
        # The combined config.json's own "versions" and "source" are those of the process that
        # combined; the packages each row trained with are its source run's.
        "versions": config.get("versions"),
    }


def _inherited_entries(run: Path, taken: list[tuple[str, str]], entries: list[dict]) -> list[dict]:
    """Source entries for rows taken from `run`, itself a combined folder (or its archived
    record): each row keeps the run that trained it, its command and wall time, not the folder
    that gathered it. taken: (this table's key, the row's folder name in `run`)."""
    out: dict[str, dict] = {}
    for key, name in taken:
        entry = next((e for e in entries if name in e["rows"]), None)
        if entry is None:
            raise CombineError(f"{run}: row {name!r} is in no entry of its combined_from")
        out.setdefault(entry["run"], {**entry, "rows": []})["rows"].append(key)
    return list(out.values())


def combine(
    runs: list[Path],
    out: Path,
    reuse: list[Path] = (),
    argv: list[str] = (),
    overwrite=False,
    pretrained: Path | None = None,
) -> dict:
    """Write the combined run folder `out`; returns its results.json. Raises CombineError.

    argv: the command-line arguments, recorded in config.json and results.json. pretrained:
    where Table V's pretrained run is now, when the runs were copied from the machine that
    trained them (default: the folder they recorded); its rows' fingerprint still has to match.
    """
    if not runs:
        raise CombineError("no run folder given")
    if out.resolve() in {r.resolve() for r in (*runs, *reuse)}:
        raise CombineError(f"{out}: --out must be a new folder, not one of the runs combined")
    command = shlex.join(["python", "-m", "experiments.combine_runs", *argv])
    records = [(run, *_read_finished(run)) for run in runs]
    script = records[0][1]["script"]
    module = MULTI_ROW_SCRIPTS.get(script)
    if module is None:
        raise CombineError(
            f"{runs[0]}: a run of {script}.py, which has one row; combine runs of "
            f"{', '.join(sorted(MULTI_ROW_SCRIPTS))}"
        )
    for run, config, _ in records[1:]:
        if config["script"] != script:
            raise CombineError(
                f"{run}: a run of {config['script']}.py, not of {script}.py (pass runs of other "
                "scripts with --reuse)"
            )
    # the training stack (JAX) is needed from here on, not by `--help`
    from experiments.data_prep import DataIdentity
    from experiments.runner import plan_rows

    first = records[0][1]
    options = _recorded_options(first, module.SPEC, out)
    if pretrained is not None:
        options = dataclasses.replace(options, pretrained=pretrained)
    seeds = first["seeds"]
    try:
        plans = plan_rows(
            options,
            module.rows(options),
            DataIdentity.from_record(first["dataset"]),
            seeds,
            out,
            single=False,
        )
    except ValueError as error:  # e.g. Table V's --pretrained folder holds no pretrained run
        raise CombineError(f"{runs[0]}: {error}") from error
    by_key = {p.variant.key: p for p in plans}
    for run, config, _ in records:
        for key, recorded in config["rows"].items():
            plan = by_key.get(key)
            if plan is None:
                raise CombineError(f"{run}: row {key!r} is not a row of {script}.py")
            if recorded["fingerprint"] != plan.fingerprint:
                raise CombineError(
                    f"{run}: row {key!r} was trained with other settings than {runs[0]}'s rows ("
                    f"{payload_differences(plan.payload, recorded['payload'])})"
                )
    if (out / "config.json").exists():
        if not overwrite:
            raise CombineError(f"{out}: already holds a run; pass --overwrite to replace it")
        remove_run(out)
    rows, not_run, origins = [], [], {}
    for p in plans:
        found = find_finished_row(p.fingerprint, runs) or find_finished_row(p.fingerprint, reuse)
        if found is None:
            not_run.append(p.variant.key)
            continue
        run, folder, done = found
        done = adopt_row(run, folder, done, p.folder)
        # a Table V training is tested twice (ID, OOD): one table row each, as the runner writes
        extra = done.pop("additional_rows", [])
        # As the runner does for a reused row: this table's names and paper reference.
        rows.append({**done, "key": p.variant.key, "label": p.variant.label, "paper": p.paper})
        rows.extend(extra)
        origins.setdefault(run, []).append((p.variant.key, folder.name))
    # The combined runs' records are read already; a --reuse run's only when a row comes from it.
    known = {run: (config, results) for run, config, results in records}
    sources = []
    for run, taken in origins.items():
        config, results = known.get(run) or (
            read_json(run / "config.json"),
            read_json(run / "results.json"),
        )
        if "combined_from" in results:
            sources.extend(_inherited_entries(run, taken, results["combined_from"]))
        else:
            sources.append(_source_entry(run, [key for key, _ in taken], config, results))
    devices = sorted({s["device"] for s in sources})
    device = records[0][2]["device"] if len(devices) == 1 else {"label": "; ".join(devices)}
    found_keys = {r["key"] for r in rows}
    done_plans = [p for p in plans if p.variant.key in found_keys]
    config = run_config(script, argv, options, first["dataset"], seeds, device, done_plans)
    write_json(out / "config.json", {**config, "combined": True, "combined_from": sources})
    results = {
        "script": script,
        "title": cross_validation.title(module.SPEC.description, options.cv_folds),
        "complete": True,
        "note": None,
        "command": command,
        "preset": records[0][2]["preset"],
        "device": device,
        "dataset": records[0][2]["dataset"],
        "rows": rows,
        "rows_not_run": not_run,
        "combined_from": sources,  # each source's own wall time: they may have run at once
        "finished": utc_now(),
    }
    write_json(out / "results.json", results)
    figure = runs[0] / "label_distributions.png"
    if figure.exists():
        shutil.copy2(figure, out / "label_distributions.png")
    write_text(out / "table.md", table_markdown(results))
    return results


def table_markdown(results: dict) -> str:
    ds = results["dataset"]
    return "\n".join(
        [
            *table_head(results["title"], results["script"], results["rows"]),
            (
                f"Combined by `{results['command']}` from runs of {results['preset']} preset rows "
                f"on the dataset {ds['dir']} (manifest sha256 {ds['manifest_sha256'][:12]}):"
            ),
            "",
            *tables.source_lines(results),
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.combine_runs", description=__doc__.split("\n")[0]
    )
    parser.add_argument("runs", nargs="+", type=Path, help="finished runs of one table's script")
    parser.add_argument("--out", type=Path, required=True, help="the combined run folder")
    parser.add_argument(
        "--reuse",
        type=Path,
        action="append",
        default=[],
        help="run folders (of any script) whose rows of the same settings may fill missing rows",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it holds a run")
    parser.add_argument(
        "--pretrained",
        type=Path,
        help="Table V: the pretrained run's folder, if it moved since the runs recorded it",
    )
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    try:
        results = combine(
            args.runs, args.out, args.reuse, argv, args.overwrite, pretrained=args.pretrained
        )
    except CombineError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(table_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
