"""A dataset's content digest: sha256 over what the format's reader returns, not over file bytes.

    python -m data_pipeline.content_digest DIR [--processes N]

manifest.json checksums each file as written, and an HDF5 file's bytes depend on more than its
data: the library version, the chunk layout and the gzip build all change them. Two datasets with
the same content digest hold the same objects.csv, the same episode ids, attributes and arrays
(dtype, shape and every byte of the values), so it is the number to compare when asking whether two
machines generated the same dataset. Arrays are hashed in the fixed order of `ARRAY_FIELDS`,
attributes by sorted name, episodes by sorted id.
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
    """{"sha256": hex digest, "episodes": count} of a dataset folder's contents.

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
    total = hashlib.sha256(hashlib.sha256(objects.read_bytes()).digest())
    pool = spawn_pool(default_processes() if processes is None else processes)
    one = functools.partial(episode_digest, dataset_dir)
    try:
        digests = map(one, ids) if pool is None else pool.map(one, ids, chunksize=8)
        bar = tqdm(digests, total=len(ids), desc="digest", unit="episode", disable=not progress)
        for digest in bar:
            total.update(digest)
    finally:
        if pool is not None:
            pool.shutdown()
    return {"sha256": total.hexdigest(), "episodes": len(ids)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset_dir", type=Path)
    add_processes_argument(parser)
    args = parser.parse_args(argv)
    try:
        result = content_digest(args.dataset_dir, args.processes, progress=sys.stderr.isatty())
    except DatasetError as error:
        print(error, file=sys.stderr)
        return 1
    print(f"{result['sha256']}  {result['episodes']} episodes + {OBJECTS_FILE}  {args.dataset_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
