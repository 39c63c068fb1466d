"""Validating and loading a dataset folder in this process against worker processes.

    python benchmarks/dataset_read.py DIR [--processes 0,2,8] [--repeats 2]

For each worker count: the wall time of `validate_dataset(DIR, processes=N)` (every episode file
read in full, checks and sha256) and of `load_dataset(DIR, read_processes=N, build_flow=False)`
(the loader's own validation pass, which also keeps the frames, then the flow cache read and the
arrays put on the device). DIR needs a complete flow cache (any experiment run on it builds one).
The first repeat of the first row reads the files from disk, later ones mostly from the page
cache: compare the best of the repeats, the case of a run that validates right after generating
or resuming.
"""

from __future__ import annotations

import argparse
import os
import time

from data_pipeline.dataset_format import list_episode_ids
from data_pipeline.validate import validate_dataset

# JAX (and the loader, which imports it) is imported once the options parse: `--help` needs none.


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset_dir")
    parser.add_argument("--processes", default="0,2", help="comma-separated worker counts")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    import jax

    from data_pipeline.loader import load_dataset

    n = len(list_episode_ids(args.dataset_dir))
    print(f"{args.dataset_dir}: {n} episodes, {os.cpu_count()} cores, {jax.devices()[0]}")
    print(f"{'workers':>7} {'validate s':>11} {'load s':>8}")
    for processes in [int(p) for p in args.processes.split(",")]:
        best = [float("inf"), float("inf")]
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            problems = validate_dataset(args.dataset_dir, processes=processes)
            t1 = time.perf_counter()
            if problems:
                raise SystemExit(f"{args.dataset_dir}: {len(problems)} problems: {problems[0]}")
            loaded = load_dataset(
                args.dataset_dir, read_processes=processes, build_flow=False, progress=False
            )
            jax.block_until_ready(loaded.windows)
            t2 = time.perf_counter()
            del loaded
            best = [min(best[0], t1 - t0), min(best[1], t2 - t1)]
        print(f"{processes:>7} {best[0]:>11.2f} {best[1]:>8.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
