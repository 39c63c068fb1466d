"""Check a dataset folder against docs/dataset.md and list every problem with its file and field.

    python -m data_pipeline.validate DIR [--no-checksums] [--no-held-out] [--processes N]

Exit status 0 when the dataset is valid, 1 otherwise (every problem is printed, none hidden).
Checked: manifest (format, counts, missing and extra files, sha256), objects.csv (columns, ids,
missing labels, NaN or out-of-range values, OOD pairs), every episode file (opens and reads in full,
so truncation is caught; shapes, dtypes, finite and increasing timestamps, attributes, contact index
in range, known object), objects without episodes, duplicate trials, categories too small for the
held-out-object split, and an ontology.json fitted on another objects.csv. Episode files are read
and checksummed by worker processes where the machine has the cores (`data_pipeline.workers`);
the problems and their order are the same either way.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from tqdm import tqdm

from data_pipeline.dataset_format import (
    EPISODES_DIR,
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST_FILE,
    ONTOLOGY_FILE,
    OPTIONAL_FLOAT_COLUMNS,
    DatasetError,
    Problem,
    check_episode_arrays,
    check_episode_attrs,
    episode_path,
    list_episode_ids,
    manifest_files,
    parse_objects_table,
    read_episode,
    read_manifest,
    sha256_file,
)
from data_pipeline.ontology import read_ontology
from data_pipeline.workers import add_processes_argument, default_processes, spawn_pool

Mapper = Callable[[Callable, Iterable], Iterator]  # map() or a pool's ordered map

MIN_HELD_OUT_OBJECTS = 3
# objects.csv value ranges: column -> (lowest allowed, whether the lowest is allowed itself)
VALUE_RANGES = {
    "mass_g_mean": (0.0, False),
    "mass_g_std": (0.0, True),
    "stiffness_n_per_mm_mean": (0.0, False),
    "stiffness_n_per_mm_std": (0.0, True),
    "friction_mean": (0.0, False),
    "friction_std": (0.0, True),
}


def check_objects(rows: list[dict]) -> list[Problem]:
    """The value problems of parsed objects.csv rows (NaN, out of range, unpaired OOD tags)."""
    problems = []
    for i, row in enumerate(rows):
        for column, value in row.items():
            if not isinstance(value, float):
                continue
            field = f"row {i + 1}.{column}"
            if not math.isfinite(value):
                problems.append(Problem("objects.csv", field, f"{value} is not finite"))
            elif column in VALUE_RANGES:
                low, inclusive = VALUE_RANGES[column]
                if value < low or (value == low and not inclusive):
                    problems.append(
                        Problem(
                            "objects.csv",
                            field,
                            f"{value} out of range, expected {'>=' if inclusive else '>'} {low}",
                        )
                    )
            elif (
                column in OPTIONAL_FLOAT_COLUMNS
                and value <= 0
                and not column.startswith("friction_")
            ):
                problems.append(
                    Problem("objects.csv", field, f"{value} out of range, expected > 0")
                )
            elif column in OPTIONAL_FLOAT_COLUMNS and value < 0:
                problems.append(
                    Problem("objects.csv", field, f"{value} out of range, expected >= 0")
                )
    tags = Counter(r.get("ood_pair") for r in rows if r.get("ood_pair"))
    for tag, count in sorted(tags.items()):
        if count != 2:
            problems.append(
                Problem(
                    "objects.csv",
                    "ood_pair",
                    f"tag {tag!r} is used by {count} object(s), expected 2",
                )
            )
    return problems


def _check_manifest(
    dataset_dir: Path, checksums: bool, n_objects: int, n_episodes: int, mapper: Mapper = map
) -> list[Problem]:
    try:
        manifest = read_manifest(dataset_dir)
    except DatasetError as error:
        return error.problems
    problems = []
    if manifest.get("format") != FORMAT_NAME or manifest.get("format_version") != FORMAT_VERSION:
        problems.append(
            Problem(
                MANIFEST_FILE,
                "format_version",
                f"{manifest.get('format')!r} v{manifest.get('format_version')!r}, "
                f"expected {FORMAT_NAME!r} v{FORMAT_VERSION}",
            )
        )
    counts = manifest.get("counts", {})
    for name, actual in (("objects", n_objects), ("episodes", n_episodes)):
        if counts.get(name) != actual:
            problems.append(
                Problem(MANIFEST_FILE, f"counts.{name}", f"{counts.get(name)!r}, found {actual}")
            )
    listed = manifest.get("files", {})
    present = set(manifest_files(dataset_dir))
    for name in sorted(set(listed) - present):
        problems.append(Problem(name, "file", "listed in manifest.json but missing"))
    for name in sorted(present - set(listed)):
        problems.append(Problem(name, "file", "extra file, not listed in manifest.json"))
    if checksums:
        names = sorted(present & set(listed))
        digests = mapper(sha256_file, [dataset_dir / name for name in names])
        for name, digest in zip(names, digests):
            if digest != listed[name]:
                problems.append(Problem(name, "sha256", "checksum mismatch with manifest.json"))
    return problems


def _check_episode(
    dataset_dir: Path, object_ids: frozenset, keep: bool, episode_id: str
) -> tuple[list[Problem], Any, tuple | None, dict | None]:
    """(problems, object id, trial key, the episode if `keep` and valid) of one episode file.

    A module-level function of picklable arguments, so that worker processes can run it.
    """
    path = episode_path(dataset_dir, episode_id)
    file = f"{EPISODES_DIR}/{path.name}"
    try:
        episode = read_episode(path)
    except DatasetError as error:
        return error.problems, None, None, None
    arrays = {k: v for k, v in episode.items() if k != "attrs"}
    attrs = episode["attrs"]
    n_frames = episode["rgb"].shape[0] if episode["rgb"].ndim >= 1 else None
    found = check_episode_arrays(arrays, file) + check_episode_attrs(attrs, file, n_frames)
    if attrs.get("episode_id") != episode_id:
        found.append(
            Problem(file, "@episode_id", f"{attrs.get('episode_id')!r} differs from file stem")
        )
    object_id, trial = attrs.get("object_id"), None
    if isinstance(object_id, str):
        if object_id not in object_ids:
            found.append(
                Problem(file, "@object_id", f"extra object {object_id!r}: not in objects.csv")
            )
        trial = (object_id, attrs.get("protocol"), attrs.get("embodiment"), attrs.get("trial"))
    else:
        object_id = None
    return found, object_id, trial, episode if keep and not found else None


def validate_dataset(
    dataset_dir,
    *,
    checksums: bool = True,
    held_out: bool = True,
    progress: bool = False,
    on_episode: Callable[[int, dict], None] | None = None,
    processes: int | None = None,
) -> list[Problem]:
    """Every problem of the dataset in `dataset_dir` (empty list when valid).

    Args:
      checksums: verify sha256 of every file against manifest.json.
      held_out: require at least three non-OOD objects per category (the held-out-object split).
      progress: show a progress bar over the episodes.
      on_episode: called as `on_episode(index, episode)` with the `read_episode` dict of each
        episode that has no problem (in sorted episode-id order), so that a loader can use the
        validation pass to read the data once.
      processes: worker processes that read and checksum the files (0: this process; default:
        `workers.default_processes()`). With `on_episode`, each episode's arrays travel back to
        this process.
    """
    dataset_dir = Path(dataset_dir)
    if not dataset_dir.is_dir():
        return [Problem(str(dataset_dir), "folder", "does not exist")]
    rows, problems = parse_objects_table(dataset_dir)
    problems += check_objects(rows)
    objects = {r["object_id"]: r for r in rows if r.get("object_id")}
    episode_ids = list_episode_ids(dataset_dir)
    pool = spawn_pool(default_processes() if processes is None else processes)
    # An ordered map either way, so the problems come in the same order with or without workers.
    mapper: Mapper = map if pool is None else functools.partial(pool.map, chunksize=4)
    episodes_per_object: Counter = Counter()
    trials: Counter = Counter()
    try:
        problems += _check_manifest(dataset_dir, checksums, len(rows), len(episode_ids), mapper)
        if not episode_ids:
            problems.append(Problem(EPISODES_DIR, "folder", "no episode files"))
        check = functools.partial(
            _check_episode, dataset_dir, frozenset(objects), on_episode is not None
        )
        results = tqdm(
            mapper(check, episode_ids),
            total=len(episode_ids),
            desc="validate",
            unit="episode",
            disable=not progress,
        )
        for index, (found, object_id, trial, episode) in enumerate(results):
            if object_id is not None:
                episodes_per_object[object_id] += 1
                trials[trial] += 1
            problems += found
            if episode is not None:
                on_episode(index, episode)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)

    for object_id in sorted(set(objects) - set(episodes_per_object)):
        problems.append(
            Problem("objects.csv", f"object {object_id}", "missing object: no episode records it")
        )
    for (object_id, protocol, embodiment, trial), count in sorted(trials.items(), key=str):
        if count > 1:
            problems.append(
                Problem(
                    EPISODES_DIR,
                    f"object {object_id}",
                    f"{count} episodes share protocol={protocol}, "
                    f"embodiment={embodiment}, trial={trial}",
                )
            )
    if held_out and rows:
        per_category = Counter(
            r.get("category") for r in rows if r.get("category") and not r.get("ood_pair")
        )
        for category, count in sorted(per_category.items()):
            if count < MIN_HELD_OUT_OBJECTS:
                problems.append(
                    Problem(
                        "objects.csv",
                        f"category {category}",
                        f"{count} object(s) without an ood_pair tag; "
                        "the held-out-object split needs "
                        f"at least {MIN_HELD_OUT_OBJECTS}",
                    )
                )
    if (dataset_dir / ONTOLOGY_FILE).exists():
        try:
            read_ontology(dataset_dir)
        except DatasetError as error:
            problems += error.problems
    return problems


def check_dataset(dataset_dir, **kwargs) -> None:
    """Raise DatasetError listing every problem of an invalid dataset (kwargs: validate_dataset)."""
    problems = validate_dataset(dataset_dir, **kwargs)
    if problems:
        raise DatasetError(problems)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset_dir", type=Path)
    parser.add_argument("--no-checksums", action="store_true", help="skip sha256 verification")
    parser.add_argument(
        "--no-held-out", action="store_true", help="allow categories with fewer than 3 objects"
    )
    add_processes_argument(parser)
    args = parser.parse_args(argv)
    problems = validate_dataset(
        args.dataset_dir,
        checksums=not args.no_checksums,
        held_out=not args.no_held_out,
        progress=True,
        processes=args.processes,
    )
    for problem in problems:
        print(problem)
    n_episodes = len(list_episode_ids(args.dataset_dir))
    status = "INVALID" if problems else "valid"
    print(f"{args.dataset_dir}: {status}: {n_episodes} episodes, {len(problems)} problem(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
