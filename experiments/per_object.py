"""Per test object: where the network reads a property that the linear probes of the same
windows read, and where not.

    python -m experiments.per_object RUN_DIR [RUN_DIR ...] [--data DIR] [--row KEY] [--json FILE]
        [--plot FILE.png]

RUN_DIR is a finished object-level run (e.g. `experiments/heldout.py`'s, or an archived record
under results/): its config.json names the dataset, the protocol, the split seeds and the OOD
setting, and its metrics_seed*.json hold the network's per-object scores. The probes of
`python -m data_pipeline.learnability DIR --windows --split PROTOCOL` (logistic / ridge
regression on each window's tactile summaries, and on the objects' appearance columns) are
fitted again on each seed's training objects and scored on the same test objects
(`learnability.split_probe_per_object`). Printed: one row per seed and test object with its
labels and the three readers' window accuracy (mass, friction: the share of the object's windows
read right; the network's weighs the object's episodes equally, as its table does, which is the
same where they have as many windows) and stiffness MAPE, then a summary
per task: the object-balanced mean, how many objects the network reads right (at least half
their windows; stiffness: a lower MAPE) where the tactile probe does not and the reverse, and the
paired per-object difference network - tactile probe with its 95% t interval
(`experiments.paired`: each object's scores averaged over the seeds that tested it). Several runs
of one dataset and protocol with disjoint seeds (e.g. `--first-seed 0` and `--first-seed 3`) are
pooled. `--plot` draws the network against the tactile probe, one point per object. `--data`
points at the dataset when the recorded folder is not on this machine.

Exit codes: 0 printed; 2 refused (the message names the file and what is wrong).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from data_pipeline import learnability
from data_pipeline.dataset_format import read_objects_table
from data_pipeline.ontology import read_ontology
from experiments import default_data, paired
from experiments.run_record import read_json, sha256_file

TASKS = (("mass", "mass_acc"), ("friction", "friction_acc"), ("stiffness", "stiffness_mape"))
READERS = ("network", "tactile", "appearance")


class PerObjectError(ValueError):
    """A run this cannot read; the message names the file and what is wrong."""


def _config(run: Path) -> tuple[Path, dict]:
    for folder in (run, run.parent):
        if (folder / "config.json").is_file():
            return folder / "config.json", read_json(folder / "config.json")
    raise PerObjectError(f"{run}: no config.json here or in the folder above (not a run folder)")


def run_splits(run: Path, row: str | None) -> dict:
    """{"dataset", "protocol", "seeds", "ood"} of the run's row (`row`: its key in config.json's
    "rows"; needed only when the run has several)."""
    path, config = _config(run)
    rows = config.get("rows") or {}
    if row is None:
        if len(rows) != 1:
            raise PerObjectError(f"{path}: rows {sorted(rows)}; name one with --row")
        row = next(iter(rows))
    if row not in rows:
        raise PerObjectError(f"{path}: no row {row!r} in 'rows' (has {sorted(rows)})")
    payload = rows[row]["payload"]
    dataset = config.get("dataset", {})
    folder = dataset.get("dir")
    if dataset.get("kind") == "sim-default" and not (folder and Path(folder).is_dir()):
        # An archived record keeps no machine path; the default dataset has a fixed place.
        folder = str(default_data.default_dataset_dir())
    return {
        "dataset": folder,
        "manifest_sha256": dataset.get("manifest_sha256"),
        "protocol": payload["protocol"],
        "seeds": [int(s) for s in payload["seeds"]],
        "ood": payload.get("ood", "exclude"),
    }


def pooled_splits(runs: list[Path], splits: list[dict]) -> dict:
    """One dataset, protocol and OOD setting for every run, their seeds disjoint: the pooled
    {"dataset", "manifest_sha256", "protocol", "seeds", "ood"}."""
    first = splits[0]
    seeds: list[int] = []
    for run, s in zip(runs, splits):
        for key in ("manifest_sha256", "protocol", "ood"):
            if s[key] != first[key]:
                raise PerObjectError(
                    f"{run}: {key} {s[key]!r}, {runs[0]} has {first[key]!r}: pool runs of one "
                    "dataset and protocol"
                )
        if set(s["seeds"]) & set(seeds):
            raise PerObjectError(f"{run}: seeds {s['seeds']} overlap the runs before it")
        seeds += s["seeds"]
    return {**first, "seeds": seeds}


def network_per_object(run: Path, seeds: list[int]) -> dict[int, dict[str, dict]]:
    """{seed: {object_id: per-object metrics}} from the run's metrics_seed{S}.json."""
    out = {}
    for seed in seeds:
        path = run / f"metrics_seed{seed}.json"
        if not path.is_file():
            raise PerObjectError(f"{path}: missing (the run's seed {seed} is not finished)")
        per = read_json(path).get("per_object")
        if not isinstance(per, dict) or not per:
            raise PerObjectError(f"{path}: no 'per_object' metrics")
        out[seed] = per
    return out


def compare(network: dict, probes: dict) -> dict:
    """Rows and summary of the readers per test object.

    network: {seed: {object: metrics}}; probes: {seed: {feature set: {object: metrics}}}.
    Returns {"rows": [{"seed", "object", READER: {metric: value}}], "summary": {task: {"mean":
    {reader: object-balanced mean}, "paired": `paired.paired_difference` of network - tactile
    probe, "network_only", "tactile_only": object counts}}}.
    """
    rows = []
    for seed in sorted(network):
        if set(network[seed]) != set(probes[seed]["tactile"]):
            raise PerObjectError(
                f"seed {seed}: the run's test objects {sorted(network[seed])} are not the "
                f"split's {sorted(probes[seed]['tactile'])} (another dataset or split?)"
            )
        for obj in sorted(network[seed]):
            readers = {"network": network[seed][obj]}
            readers.update({name: per[obj] for name, per in probes[seed].items()})
            rows.append({"seed": seed, "object": obj, **readers})
    by_object = {r: {} for r in ("network", "tactile")}
    for row in rows:
        for reader, scores in by_object.items():
            scores.setdefault(row["object"], {})[row["seed"]] = row[reader]
    paired_diff = paired.paired_comparison(by_object["network"], by_object["tactile"])
    summary = {}
    for task, key in TASKS:
        means = {
            r: sum(row[r][key] for row in rows) / len(rows) for r in READERS if r in rows[0]
        }
        if task == "stiffness":
            net_better = [row["network"][key] < row["tactile"][key] for row in rows]
            summary[task] = {
                "mean": means,
                "paired": paired_diff[key],
                "network_lower_mape": sum(net_better),
                "tactile_lower_mape": sum(not b for b in net_better),
            }
        else:
            right = [(row["network"][key] >= 0.5, row["tactile"][key] >= 0.5) for row in rows]
            summary[task] = {
                "mean": means,
                "paired": paired_diff[key],
                "network_only": sum(n and not t for n, t in right),
                "tactile_only": sum(t and not n for n, t in right),
            }
    return {"rows": rows, "summary": summary}


def labels(dataset: Path) -> dict[str, dict]:
    """{object_id: {"mass", "friction" class (0 low .. 2 high), "stiffness" N/mm}}."""
    ontology = read_ontology(dataset)
    return {
        r["object_id"]: {
            "mass": int(ontology.mass_class(r["mass_g_mean"])),
            "friction": int(ontology.friction_class(r["friction_mean"])),
            "stiffness": float(r["stiffness_n_per_mm_mean"]),
        }
        for r in read_objects_table(dataset)
    }


def table_markdown(result: dict, labels_by_object: dict) -> str:
    readers = [r for r in READERS if r in result["rows"][0]]
    head = ["seed", "object", "mass", "friction", "stiffness N/mm"]
    for task, _ in TASKS:
        unit = "MAPE %" if task == "stiffness" else "acc"
        head += [f"{task} {unit}: {r}" for r in readers]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * (len(head) - 2)]
    for row in result["rows"]:
        lab = labels_by_object[row["object"]]
        cells = [str(row["seed"]), row["object"], str(lab["mass"]), str(lab["friction"]),
                 f"{lab['stiffness']:.3g}"]
        for task, key in TASKS:
            fmt = "{:.1f}" if task == "stiffness" else "{:.2f}"
            cells += [fmt.format(row[r][key]) for r in readers]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| task | " + " | ".join(f"mean: {r}" for r in readers)
              + " | network only | tactile probe only |",
              "|---|" + "---:|" * (len(readers) + 2)]
    for task, _ in TASKS:
        s = result["summary"][task]
        fmt = "{:.1f}" if task == "stiffness" else "{:.3f}"
        only = (("network_lower_mape", "tactile_lower_mape") if task == "stiffness"
                else ("network_only", "tactile_only"))
        lines.append(f"| {task} | " + " | ".join(fmt.format(s["mean"][r]) for r in readers)
                     + f" | {s[only[0]]} | {s[only[1]]} |")
    lines.append("")
    for task, _ in TASKS:
        lines.append(f"- {task}, network - tactile probe: "
                     + paired.describe(result["summary"][task]["paired"], "the network",
                                       "the tactile probe"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.per_object", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "runs", type=Path, nargs="+", help="finished run folders (or row folders), pooled"
    )
    parser.add_argument("--data", type=Path, help="the run's dataset (default: as recorded)")
    parser.add_argument("--row", help="the row's key in config.json, for runs of several rows")
    parser.add_argument("--json", type=Path, help="also write the rows and summary here")
    parser.add_argument(
        "--plot", type=Path, help="also draw the network against the tactile probe here (PNG)"
    )
    args = parser.parse_args(argv)
    try:
        all_splits = [run_splits(run, args.row) for run in args.runs]
        splits = pooled_splits(args.runs, all_splits)
        dataset = args.data or (Path(splits["dataset"]) if splits["dataset"] else None)
        if dataset is None or not (dataset / "objects.csv").is_file():
            raise PerObjectError(
                f"{args.runs[0]}: the recorded dataset {dataset} has no objects.csv here; pass "
                "--data"
            )
        recorded, manifest = splits["manifest_sha256"], dataset / "manifest.json"
        found = sha256_file(manifest) if manifest.is_file() else None
        if recorded and found != recorded:
            raise PerObjectError(
                f"{manifest}: sha256 {str(found)[:12]}, the run recorded {recorded[:12]}: not "
                "the run's dataset (pass --data)"
            )
        network = {}
        for run, run_split in zip(args.runs, all_splits):
            network.update(network_per_object(run, run_split["seeds"]))
        probes = learnability.split_probe_per_object(
            dataset, splits["protocol"], tuple(splits["seeds"]), splits["ood"]
        )
        result = compare(network, probes)
    except (PerObjectError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{splits['protocol']} splits, seeds {splits['seeds']}, dataset {dataset}; classes "
          "0 low .. 2 high; accuracy: the share of the object's windows read right\n")
    print(table_markdown(result, labels(dataset)))
    if args.json:
        args.json.write_text(json.dumps({**splits, "dataset": str(dataset), **result}, indent=1))
    if args.plot:
        from experiments import plots

        seeds = ", ".join(map(str, splits["seeds"]))
        plots.per_object_scatter(
            result["rows"], args.plot, f"{splits['protocol']}, split seeds {seeds}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
