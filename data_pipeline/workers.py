"""Worker-process pools of the data pipeline (episode writing, dataset validation and reading,
optical flow).

HDF5 compresses and decompresses under a global lock, so threads do not help; the pools are of
spawned processes, not forked ones, because the parent may hold a JAX runtime. Below 6 cores the
work stays in the calling process: there the cores are busy with the simulation or the training
and a pool's start-up costs more than it saves.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor


def default_processes() -> int:
    """Worker processes for a machine: none below 6 cores, else half the cores, at most 8."""
    cores = os.cpu_count() or 1
    return 0 if cores < 6 else min(8, cores // 2)


def add_processes_argument(parser) -> None:
    """`--processes N` of a command whose workers read dataset files (default_processes())."""
    parser.add_argument(
        "--processes",
        type=int,
        default=None,
        help="worker processes reading the files (default: half the cores, at most 8; none "
        "below 6 cores)",
    )


def spawn_pool(processes: int, initializer=None) -> ProcessPoolExecutor | None:
    """A pool of `processes` spawned workers, or None for `processes=0` (work inline)."""
    if processes < 0:
        raise ValueError(f"processes must be >= 0, got {processes}")
    if processes == 0:
        return None
    return ProcessPoolExecutor(
        processes, mp_context=multiprocessing.get_context("spawn"), initializer=initializer
    )
