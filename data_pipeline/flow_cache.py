"""Farneback optical-flow cache for every frame pair a rolling window needs.

For each episode the pairs are `vitacphys_jax.windows.flow_pairs(T, c)`: (i, i+2) for
c <= i <= T-3, then (c, c+1). Both modalities are computed with `cv2.calcOpticalFlowFarneback`
(RGB converted to gray) and stored as float16 pixels per pair (dx, dy).

Tactile flow is computed per 60x40 fingertip pad and the three results are stacked. The
parameters and the per-pair computation live in `vitacphys_jax.flow` (one copy, shared with the
streaming predictor of deployment, so that its flow equals this cache's); they are re-exported
here under their old names.

Layout: `DIR/cache/flow-<key>/<episode_id>.hdf5` with `rgb_flow (P, 90, 160, 2)`,
`tactile_flow (P, 180, 40, 2)` float16 and `pairs (P, 2)`; the key hashes the flow parameters and
FLOW_CACHE_VERSION, so changing either starts a new cache. Each file also records the sha256 of the
episode it came from: a rewritten episode is recomputed. Files are written to a hidden temporary
name and renamed, so an interrupted run leaves only complete files; the next run skips them.

    python -m data_pipeline.flow_cache DIR [--processes N]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from data_pipeline.dataset_format import (
    EPISODE_SUFFIX,
    PAD_HW,
    DatasetError,
    Problem,
    atomic_write_bytes,
    episode_path,
    list_episode_ids,
    read_episode,
    read_manifest,
    sha256_file,
    temporary_path,
)
from data_pipeline.workers import spawn_pool
from vitacphys_jax.flow import (  # noqa: F401  (re-exported: the cache's names since version 1)
    DEFAULT_FLOW,
    FLOW_CACHE_VERSION,
    PAD_H,
    FarnebackParams,
    FlowConfig,
    farneback,
    rgb_pair_flow,
    tactile_pair_flow,
    to_gray,
)

# OpenCV and the window layout (`vitacphys_jax.windows`, which imports JAX) are imported where
# flows are computed or checked: `--help` and the cache's names above need neither.


def compute_episode_flow(
    rgb: np.ndarray, tactile: np.ndarray, contact: int, config: FlowConfig = DEFAULT_FLOW
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flows of one episode's needed pairs.

    Args:
      rgb: `(T, 90, 160, 3)` uint8. tactile: `(T, 180, 40)` uint8. contact: contact index c.
    Returns:
      pairs `(P, 2)` int64, rgb_flow `(P, 90, 160, 2)` float16,
      tactile_flow `(P, 180, 40, 2)` float16.
    """
    from vitacphys_jax.windows import flow_pairs

    pairs_P2 = flow_pairs(rgb.shape[0], contact)
    if PAD_HW[0] != PAD_H:
        raise AssertionError(f"pad height {PAD_HW[0]} of the format, {PAD_H} of the flow")
    gray_THW = np.stack([to_gray(frame) for frame in rgb])
    rgb_flow = np.zeros((len(pairs_P2), *gray_THW.shape[1:], 2), np.float16)
    tactile_flow = np.zeros((len(pairs_P2), *tactile.shape[1:], 2), np.float16)
    # The per-pair functions are also the streaming predictor's (vitacphys_jax.flow).
    for p, (i, j) in enumerate(pairs_P2):
        rgb_flow[p] = rgb_pair_flow(gray_THW[i], gray_THW[j], config)
        tactile_flow[p] = tactile_pair_flow(tactile[i], tactile[j], config)
    return pairs_P2, rgb_flow, tactile_flow


def cache_dir(dataset_dir: str | os.PathLike, config: FlowConfig = DEFAULT_FLOW) -> Path:
    return Path(dataset_dir) / "cache" / f"flow-{config.key()}"


def cache_file(
    dataset_dir: str | os.PathLike, episode_id: str, config: FlowConfig = DEFAULT_FLOW
) -> Path:
    return cache_dir(dataset_dir, config) / f"{episode_id}{EPISODE_SUFFIX}"


def _cached_source(path: Path, key: str) -> str | None:
    """The source checksum recorded in a complete cache file of this key, else None."""
    if not path.is_file():
        return None
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("cache_key") != key:
                return None
            return str(f.attrs.get("source_sha256"))
    except (OSError, ValueError):
        return None


def _flow_task(task: tuple) -> tuple[str, int, float]:
    episode_file, out_file, config_dict, source_sha = task
    start = time.process_time()  # CPU time: unaffected by other jobs sharing the cores
    config = FlowConfig(
        rgb=FarnebackParams(**config_dict["rgb"]),
        tactile=FarnebackParams(**config_dict["tactile"]),
        tactile_per_pad=config_dict["tactile_per_pad"],
    )
    episode = read_episode(episode_file, fields=("rgb", "tactile"))
    contact = int(episode["attrs"]["contact_index"])
    pairs, rgb_flow, tactile_flow = compute_episode_flow(
        episode["rgb"], episode["tactile"], contact, config
    )
    write_flow_file(
        Path(out_file),
        pairs,
        rgb_flow,
        tactile_flow,
        config.key(),
        source_sha,
        length=episode["rgb"].shape[0],
        contact=contact,
    )
    return Path(episode_file).stem, len(pairs), time.process_time() - start


def write_flow_file(
    path: Path,
    pairs,
    rgb_flow,
    tactile_flow,
    key: str,
    source_sha: str,
    *,
    length: int,
    contact: int,
):
    """Atomically write one cache file (temporary name in the same folder, then os.replace)."""
    import cv2

    tmp = temporary_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("pairs", data=np.asarray(pairs, np.int32))
            f.create_dataset("rgb_flow", data=rgb_flow)
            f.create_dataset("tactile_flow", data=tactile_flow)
            f.attrs["length"] = int(length)
            f.attrs["contact_index"] = int(contact)
            f.attrs["opencv_version"] = cv2.__version__
            f.attrs["source_sha256"] = source_sha
            f.attrs["cache_key"] = key
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def _init_worker():
    import cv2

    cv2.setNumThreads(
        1
    )  # one episode per process; OpenCV's own threads would oversubscribe the cores


def build_flow_cache(
    dataset_dir: str | os.PathLike,
    config: FlowConfig = DEFAULT_FLOW,
    *,
    processes: int | None = None,
    progress: bool = True,
    episode_ids: list[str] | None = None,
) -> dict:
    """Compute the flow of every episode not yet cached with this config (resumable, atomic).

    Args:
      processes: worker processes (default: all CPU cores); 0 computes in this process.
      episode_ids: restrict to these episodes (default: all in DIR/episodes).
    Returns:
      summary dict: episodes, computed, skipped, pairs (computed), seconds (wall), pairs_per_s,
      worker_cpu_s (CPU time spent in the episode tasks), cache_dir.
    """
    dataset_dir = Path(dataset_dir)
    out_dir = cache_dir(dataset_dir, config)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(
        out_dir / "params.json", (json.dumps(config.to_dict(), indent=1) + "\n").encode()
    )
    try:
        checksums = read_manifest(dataset_dir)["files"]
    except (DatasetError, KeyError):
        checksums = {}
    ids = list_episode_ids(dataset_dir) if episode_ids is None else list(episode_ids)
    key = config.key()
    tasks = []
    for episode_id in ids:
        source = episode_path(dataset_dir, episode_id)
        sha = checksums.get(f"episodes/{episode_id}{EPISODE_SUFFIX}") or sha256_file(source)
        out = cache_file(dataset_dir, episode_id, config)
        if _cached_source(out, key) != sha:
            tasks.append((str(source), str(out), dataclasses.asdict(config), sha))
    start = time.perf_counter()
    n_pairs, cpu_seconds = 0, 0.0
    bar = tqdm(total=len(tasks), unit="episode", desc="flow", disable=not progress)
    n_workers = os.cpu_count() if processes is None else processes
    if n_workers == 0 or len(tasks) <= 1:
        _init_worker()
        for task in tasks:
            _, pairs, cpu = _flow_task(task)
            n_pairs, cpu_seconds = n_pairs + pairs, cpu_seconds + cpu
            bar.update()
    else:
        with spawn_pool(n_workers, initializer=_init_worker) as pool:
            for _, pairs, cpu in pool.map(_flow_task, tasks, chunksize=1):
                n_pairs, cpu_seconds = n_pairs + pairs, cpu_seconds + cpu
                bar.update()
    bar.close()
    seconds = time.perf_counter() - start
    return {
        "episodes": len(ids),
        "computed": len(tasks),
        "skipped": len(ids) - len(tasks),
        "pairs": n_pairs,
        "seconds": seconds,
        "pairs_per_s": n_pairs / seconds if n_pairs and seconds > 0 else float("nan"),
        "worker_cpu_s": cpu_seconds,
        "cache_dir": str(out_dir),
    }


def read_episode_flow(
    dataset_dir: str | os.PathLike,
    episode_id: str,
    config: FlowConfig = DEFAULT_FLOW,
    *,
    length: int,
    contact: int,
) -> tuple[np.ndarray, np.ndarray]:
    """(rgb_flow `(P, 90, 160, 2)`, tactile_flow `(P, 180, 40, 2)`) float16 of a cached episode.

    Raises DatasetError when the file is missing, of another key, or its pairs differ from
    `flow_pairs(length, contact)` (the episode changed since the cache was built).
    """
    path = cache_file(dataset_dir, episode_id, config)
    name = str(path.relative_to(Path(dataset_dir)))
    if not path.is_file():
        raise DatasetError(
            [Problem(name, "file", "missing flow cache file (run data_pipeline.flow_cache)")]
        )
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("cache_key") != config.key():
                raise DatasetError(
                    [Problem(name, "@cache_key", "written with other flow parameters")]
                )
            pairs = f["pairs"][()]
            rgb_flow = f["rgb_flow"][()]
            tactile_flow = f["tactile_flow"][()]
    except (OSError, KeyError, ValueError) as error:
        raise DatasetError(
            [Problem(name, "file", f"unreadable flow cache file ({error})")]
        ) from error
    from vitacphys_jax.windows import flow_pairs

    if not np.array_equal(pairs, flow_pairs(length, contact)):
        raise DatasetError(
            [Problem(name, "/pairs", "do not match the episode's frame pairs (stale cache)")]
        )
    return rgb_flow, tactile_flow


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset_dir", type=Path)
    parser.add_argument(
        "--processes",
        "--flow-processes",  # the experiment scripts' spelling
        type=int,
        default=None,
        help="worker processes (default: all cores)",
    )
    args = parser.parse_args(argv)
    summary = build_flow_cache(args.dataset_dir, processes=args.processes)
    width = max(len(k) for k in summary)
    for name, value in summary.items():
        shown = f"{value:.1f}" if isinstance(value, float) else value
        print(f"{name:<{width}}  {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
