"""One training setting of an experiment's row swept on its validation episodes (the paper gives
no fine-tuning recipe for Table V, and no rule for several held-out settings).

    python experiments/sweep.py SCRIPT --field train.FIELD|model.FIELD --values V1,V2,...
        [--row KEY] [--sweep-out DIR] -- [SCRIPT's options: --data, --pretrained, --seeds, ...]

    python experiments/sweep.py table5 --row ft-tele-aug-h --field train.learning_rate \\
        --values 1e-5,5e-5,2e-4 -- --data TRANSFER_DIR --pretrained RUN_DIR

SCRIPT is an experiment script of the runner (`heldout`, `table5`, `in_distribution`, ...). For
each value its row runs with `--set FIELD=VALUE` in a folder of its own (DIR/FIELD=VALUE), with
the options after `--` passed on unchanged (`--resume` resumes every value, `--reuse RUN` copies
a finished row of the same settings instead of training it). Every seed is then scored on its
split's validation episodes at the epoch it reports (the last one, or the one that
`model_selection=val_loss` picked): the criterion is model selection's validation loss
(`vitacphys_jax.model_selection.validation_loss`), the lowest mean over seeds wins, and the
Table II metrics on the same validation episodes stand beside it. Nothing of the test episodes
or objects enters the choice (they are in the row folders, for after it is made). Outputs in DIR
(default runs/sweep-SCRIPT-ROW-FIELD): sweep.json, table.md and sweep.png.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np

from experiments.cli import INCOMPLETE_EXIT_CODE, parse_override
from experiments.run_record import read_json, row_folders, utc_now, write_json, write_text

# The validation metrics beside the criterion: (key in a history entry's "val", label, format).
VAL_COLUMNS = (
    ("loss", "val loss", ".4f"),
    ("mass_acc", "mass acc", ".3f"),
    ("friction_acc", "friction acc", ".3f"),
    ("stiffness_pearson_r", "stiffness r", ".3f"),
    ("stiffness_mape", "MAPE %", ".1f"),
)


class SweepError(ValueError):
    """A sweep that cannot be scored (no validation episodes, a row that did not finish)."""


def value_folder(field: str, value: str) -> str:
    """The folder name of one value, e.g. `train.learning_rate=5e-05`."""
    return f"{field}={value}"


def parse_value(field: str, text: str):
    """A value as `--set FIELD=TEXT` parses it (JSON where it is JSON, else the string); raises
    SweepError naming a field the configs do not have."""
    try:
        return parse_override(f"{field}={text}")[2]
    except argparse.ArgumentTypeError as error:
        raise SweepError(str(error)) from None


def row_folder(run: Path, key: str | None) -> tuple[Path, dict]:
    """The folder of the finished row `key` in `run` (the only row when None) and its
    row_result.json."""
    found = []
    for folder in row_folders(run):
        path = folder / "row_result.json"
        if path.exists():
            done = read_json(path)
            if key is None or done.get("key") == key:
                found.append((folder, done))
    if len(found) != 1:
        which = f"row {key!r}" if key else "one row"
        raise SweepError(f"{run}: expected {which} with a row_result.json, found {len(found)}")
    if not found[0][1].get("complete"):
        raise SweepError(f"{found[0][0]}: the row did not finish (rerun with --resume)")
    return found[0]


def seed_scores(folder: Path) -> list[dict]:
    """Per seed of a finished row folder: its validation metrics at the epoch it reports.

    Each is `{"seed", "epoch", **VAL_COLUMNS keys}`, read from metrics_seed*.json's history (the
    selected epoch under model selection, else the last)."""
    out = []
    files = sorted(
        folder.glob("metrics_seed*.json"), key=lambda p: int(p.stem[len("metrics_seed") :])
    )
    for path in files:
        m = read_json(path)
        history = m.get("history") or []
        epoch = m.get("selected_epoch") or (history[-1]["epoch"] if history else None)
        entry = next((h for h in history if h["epoch"] == epoch), None)
        if entry is None or not entry.get("val"):
            raise SweepError(
                f"{path}: field history[epoch={epoch}].val is empty: this row's split has no "
                "validation episodes (an object needs 3 or more clean episodes for one), so "
                "nothing can be chosen on validation"
            )
        val = entry["val"]
        missing = [k for k, _, _ in VAL_COLUMNS if k not in val]
        if missing:
            raise SweepError(f"{path}: history[epoch={epoch}].val lacks {missing}")
        out.append({"seed": m["seed"], "epoch": epoch, **{k: val[k] for k, _, _ in VAL_COLUMNS}})
    if not out:
        raise SweepError(f"{folder}: no metrics_seed*.json")
    return out


def summarise(field: str, values: list[str], per_value: dict[str, list[dict]]) -> dict:
    """{"rows": [{"value", "seeds", "mean", "std"}], "choice": {"value", "val_loss"}}: the choice
    is the value of the lowest mean validation loss (the first of equal ones)."""
    rows = []
    for value in values:
        seeds = per_value[value]
        columns = {k: [s[k] for s in seeds] for k, _, _ in VAL_COLUMNS}
        rows.append(
            {
                "value": parse_value(field, value),
                "seeds": seeds,
                "mean": {k: float(np.mean(v)) for k, v in columns.items()},
                "std": {
                    k: float(np.std(v, ddof=1)) if len(v) > 1 else None for k, v in columns.items()
                },
            }
        )
    best = min(range(len(rows)), key=lambda i: rows[i]["mean"]["loss"])
    return {
        "field": field,
        "rows": rows,
        "choice": {"value": rows[best]["value"], "val_loss": rows[best]["mean"]["loss"]},
    }


def table_markdown(result: dict) -> str:
    field = result["field"]
    lines = [
        f"| {field} | " + " | ".join(label for _, label, _ in VAL_COLUMNS) + " |",
        "|---:|" + "---:|" * len(VAL_COLUMNS),
    ]
    for r in result["rows"]:
        cells = []
        for key, _, fmt in VAL_COLUMNS:
            spread = r["std"][key]
            cells.append(
                f"{r['mean'][key]:{fmt}}" + (f" ± {spread:{fmt}}" if spread is not None else "")
            )
        lines.append(f"| {r['value']} | " + " | ".join(cells) + " |")
    c = result["choice"]
    n = len(result["rows"][0]["seeds"])
    choice = (
        f"Validation episodes only, mean ± std over {n} seed(s). Choice (lowest validation "
        f"loss): {field} = {c['value']} ({c['val_loss']:.4f})."
    )
    lines += ["", choice]
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> None:
    from experiments.plots import plt, save_figure

    values = [r["value"] for r in result["rows"]]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    x = values if numeric else list(range(len(values)))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), layout="constrained")
    panels = (("loss", "validation loss"), ("mass_acc", "validation mass accuracy"))
    for ax, (key, label) in zip(axes, panels):
        ax.plot(x, [r["mean"][key] for r in result["rows"]], marker="o", color="k")
        for xv, r in zip(x, result["rows"]):
            ax.scatter([xv] * len(r["seeds"]), [s[key] for s in r["seeds"]], s=10, alpha=0.6)
        if numeric and min(values) > 0 and max(values) / min(values) >= 10:
            ax.set_xscale("log")
        if not numeric:
            ax.set_xticks(x, [str(v) for v in values])
        ax.set_xlabel(result["field"])
        ax.set_ylabel(label)
    fig.suptitle(f"{result['script']} {result['row']}: {result['field']} on validation episodes")
    save_figure(fig, path)


def _log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def sweep(script: str, row: str | None, field: str, values: list[str], argv: list[str], out: Path,
          log=_log) -> dict:  # fmt: skip
    """Runs the row once per value (SCRIPT's `main`), scores it; returns sweep.json's content.
    Raises SweepError when a run fails or cannot be scored."""
    for value in values:
        parse_value(field, value)
    try:
        module = importlib.import_module(f"experiments.{script}")
    except ModuleNotFoundError:
        module = None
    if not hasattr(module, "SPEC") or not hasattr(module, "main"):
        raise SweepError(f"{script!r}: not an experiment script of the runner (no SPEC / main)")
    if module.SPEC.multi_row and row is None:
        raise SweepError(f"{script} has several rows: name the one to sweep with --row")
    for flag in ("--out", "--rows"):
        if flag in argv:
            raise SweepError(f"{flag} after --: the sweep sets it (use --sweep-out, --row)")
    for i, arg in enumerate(argv[:-1]):
        if arg == "--set" and argv[i + 1].startswith(f"{field}="):
            raise SweepError(f"--set {argv[i + 1]} after --: the sweep sets {field} (--values)")
    per_value = {}
    for value in values:
        folder = out / value_folder(field, value)
        extra = ["--rows", row] if module.SPEC.multi_row else []
        run_argv = [*argv, *extra, "--set", f"{field}={value}", "--out", str(folder)]
        log(f"{field} = {value}: python experiments/{script}.py {' '.join(run_argv)}")
        code = module.main(run_argv)
        if code == INCOMPLETE_EXIT_CODE:
            raise SweepError(f"{folder}: the run stopped before the end; rerun with --resume")
        if code != 0:
            raise SweepError(f"{folder}: experiments/{script}.py exited with {code}")
        per_value[value] = seed_scores(row_folder(folder, row)[0])
        log(f"  validation loss per seed: {[round(s['loss'], 4) for s in per_value[value]]}")
    result = summarise(field, values, per_value)
    result.update(
        {"script": script, "row": row, "argv": list(argv), "values": values, "finished": utc_now()}
    )
    write_json(out / "sweep.json", result)
    write_text(out / "table.md", table_markdown(result))
    plot(result, out / "sweep.png")
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    passed = []
    if "--" in argv:
        cut = argv.index("--")
        argv, passed = argv[:cut], argv[cut + 1 :]
    p = argparse.ArgumentParser(
        prog="python experiments/sweep.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("script", help="experiment script: heldout, table5, in_distribution, ...")
    p.add_argument("--field", required=True, help="train.FIELD or model.FIELD (as --set)")
    p.add_argument("--values", required=True, help="comma-separated values (JSON, as --set)")
    p.add_argument("--row", help="the row to sweep (required for scripts with several rows)")
    p.add_argument("--sweep-out", type=Path, help="output folder")
    args = p.parse_args(argv)
    values = [v for v in args.values.split(",") if v]
    name = args.field.split(".", 1)[-1]
    out = args.sweep_out or Path(f"runs/sweep-{args.script}-{args.row or 'row'}-{name}")
    try:
        if len(values) < 2:
            raise SweepError(f"--values {args.values!r}: at least two values to compare")
        if not args.field.startswith(("train.", "model.")):
            raise SweepError(f"--field {args.field!r}: expected train.FIELD or model.FIELD")
        result = sweep(args.script, args.row, args.field, values, passed, out)
    except SweepError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(table_markdown(result), end="")
    print(f"wrote {out / 'sweep.json'}, table.md and sweep.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
