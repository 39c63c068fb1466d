"""A dataset's content digest: sha256 over what the format's reader returns, not over file bytes.

    python -m data_pipeline.content_digest DIR [--processes N] [--write FILE] [--against OTHER]

manifest.json checksums each file as written, and an HDF5 file's bytes depend on more than its
data: the library version, the chunk layout and the gzip build all change them. Two datasets with
the same content digest hold the same objects.csv, the same episode ids, attributes and arrays
(dtype, shape and every byte of the values), so it is the number to compare when asking whether two
machines generated the same dataset. Arrays are hashed in the fixed order of `ARRAY_FIELDS`,
attributes by sorted name, episodes by sorted id.

When two digests differ, `--write FILE` keeps every episode's digest (JSON) and `--against OTHER`
(another dataset folder, or a file written by `--write` on another machine) says which episodes
differ and whether objects.csv (the catalogue and its measured labels) does, which says where two
generators parted.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_pipeline.dataset_format import (
    ARRAY_FIELDS,
    OBJECTS_FILE,
    DatasetError,
    Problem,
    atomic_write_bytes,
    episode_path,
    list_episode_ids,
    read_episode,
)
from data_pipeline.workers import add_processes_argument, default_processes, spawn_pool


def episode_digest(dataset_dir: str | os.PathLike, episode_id: str) -> bytes:
    """sha256 of one episode's id, attributes and arrays as `read_episode` returns them."""
    episode = read_episode(episode_path(dataset_dir, episode_id))
    h = hashlib.sha256(episode_id.encode())
    # Attribute values are Python scalars or strings after read_episode; JSON spells each type
    # distinctly (1 vs 1.0 vs "1" vs true).
    h.update(json.dumps(episode["attrs"], sort_keys=True).encode())
    for name in ARRAY_FIELDS:
        if name not in episode:
            h.update(f"{name}:absent;".encode())
            continue
        a = np.ascontiguousarray(episode[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.digest()


def content_digest(
    dataset_dir: str | os.PathLike, processes: int | None = None, progress: bool = False
) -> dict:
    """A dataset folder's content digest, with the parts it is made of.

    Returns {"sha256": hex digest of the whole, "episodes": count, "objects_sha256": hex digest of
    objects.csv's bytes, "per_episode": {episode id: hex `episode_digest`}}; the whole is sha256
    over the objects.csv digest and then each episode's digest, in sorted id order.

    processes: worker processes reading the episodes (0: this process; default:
      `workers.default_processes()`).
    Raises:
      DatasetError when objects.csv is missing or an episode cannot be read.
    """
    dataset_dir = Path(dataset_dir)
    objects = dataset_dir / OBJECTS_FILE
    if not objects.is_file():
        raise DatasetError([Problem(OBJECTS_FILE, "file", "missing")])
    ids = list_episode_ids(dataset_dir)
    objects_digest = hashlib.sha256(objects.read_bytes()).digest()
    total = hashlib.sha256(objects_digest)
    per_episode = {}
    pool = spawn_pool(default_processes() if processes is None else processes)
    one = functools.partial(episode_digest, dataset_dir)
    try:
        digests = map(one, ids) if pool is None else pool.map(one, ids, chunksize=8)
        bar = tqdm(digests, total=len(ids), desc="digest", unit="episode", disable=not progress)
        for episode_id, digest in zip(ids, bar):
            total.update(digest)
            per_episode[episode_id] = digest.hex()
    finally:
        if pool is not None:
            pool.shutdown()
    return {
        "sha256": total.hexdigest(),
        "episodes": len(ids),
        "objects_sha256": objects_digest.hex(),
        "per_episode": per_episode,
    }


def compare_digests(ours: dict, theirs: dict) -> dict:
    """Where two `content_digest` results differ.

    Returns {"same": bool, "objects_differ": bool, "in_both": count of episode ids in both,
    "differ": [ids in both whose digests differ], "only_ours": [...], "only_theirs": [...]}, the
    lists sorted.
    """
    a, b = ours["per_episode"], theirs["per_episode"]
    both = a.keys() & b.keys()
    return {
        "same": ours["sha256"] == theirs["sha256"],
        "objects_differ": ours["objects_sha256"] != theirs["objects_sha256"],
        "in_both": len(both),
        "differ": sorted(k for k in both if a[k] != b[k]),
        "only_ours": sorted(a.keys() - b.keys()),
        "only_theirs": sorted(b.keys() - a.keys()),
    }


def load_digests(path: str | os.PathLike, processes: int | None = None) -> dict:
    """A `content_digest` result from a dataset folder or from a JSON file written by `--write`."""
    path = Path(path)
    if path.is_dir():
        return content_digest(path, processes)
    try:
        loaded = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise DatasetError([Problem(str(path), "file", f"not a digest file: {error}")]) from None
    fields = ("sha256", "episodes", "objects_sha256", "per_episode")
    missing = [k for k in fields if not isinstance(loaded, dict) or k not in loaded]
    if missing:
        raise DatasetError(
            [Problem(str(path), k, "missing (expected a file written by --write)") for k in missing]
        )
    return loaded


def describe_comparison(comparison: dict, show: int = 10) -> str:
    """A few lines for a person: what differs between two datasets."""
    if comparison["same"]:
        return "same content"
    lines = [f"objects.csv: {'differs' if comparison['objects_differ'] else 'same'}"]
    differ = comparison["differ"]
    lines.append(f"episodes that differ: {len(differ)} of the {comparison['in_both']} in both")
    lines += [f"  {episode_id}" for episode_id in differ[:show]]
    if len(differ) > show:
        lines.append(f"  ... and {len(differ) - show} more")
    for key, label in (("only_ours", "only in this dataset"), ("only_theirs", "only in the other")):
        if comparison[key]:
            lines.append(f"{label}: {len(comparison[key])} (first: {comparison[key][0]})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset_dir", type=Path)
    parser.add_argument(
        "--write", type=Path, help="also write every episode's digest to this JSON file"
    )
    parser.add_argument(
        "--against",
        type=Path,
        help="another dataset folder, or a file written by --write: say which episodes differ "
        "(exit code 1 when the contents differ)",
    )
    add_processes_argument(parser)
    args = parser.parse_args(argv)
    try:
        result = content_digest(args.dataset_dir, args.processes, progress=sys.stderr.isatty())
        other = None if args.against is None else load_digests(args.against, args.processes)
    except DatasetError as error:
        print(error, file=sys.stderr)
        return 1
    print(f"{result['sha256']}  {result['episodes']} episodes + {OBJECTS_FILE}  {args.dataset_dir}")
    if args.write is not None:
        atomic_write_bytes(args.write, json.dumps(result, indent=1, sort_keys=True).encode())
    if other is None:
        return 0
    comparison = compare_digests(result, other)
    print(f"against {args.against}:")
    print(describe_comparison(comparison))
    return 0 if comparison["same"] else 1


if __name__ == "__main__":
    sys.exit(main())
