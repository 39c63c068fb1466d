"""Flow-cache throughput on this machine and the projected time for the paper's 1,800 episodes.

    python benchmarks/flow_precompute.py [--episodes 24] [--processes 2]

Writes a synthetic dataset of paper-shaped episodes (T=35 frames, contact at 3..6) into a
temporary folder, builds its flow cache with `data_pipeline.flow_cache.build_flow_cache`
(worker processes, as in real use) and reports frame pairs per second (one pair = one RGB and
three tactile-pad Farneback calls), the CPU time per pair spent in the workers, the per-call cost
of each modality measured in this process on one core, and two projections for 1,800 episodes:
from the measured wall-clock rate (which includes process start-up and any other jobs on the
machine) and from the workers' CPU time spread over the worker processes (free cores).
Farneback's cost does not depend on the
image content, so synthetic frames give representative timings.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time

import numpy as np

from data_pipeline.dataset_format import episode_path, list_episode_ids, read_episode
from data_pipeline.flow_cache import DEFAULT_FLOW, build_flow_cache, farneback
from data_pipeline.synthetic import PRESETS, write_synthetic_dataset

# OpenCV and the window layout (which imports JAX) are imported by the functions that run:
# `--help` needs neither.

PAPER_EPISODES = 1800


def single_core_costs(dataset_dir, repeats: int = 3) -> tuple[float, float]:
    """Seconds per Farneback call in this process: (RGB 160x90 gray, one 60x40 tactile pad)."""
    import cv2

    cv2.setNumThreads(1)
    episode = read_episode(episode_path(dataset_dir, list_episode_ids(dataset_dir)[0]))
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in episode["rgb"]])
    pads = episode["tactile"][:, :60]
    best_rgb = best_pad = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(gray.shape[0] - 2):
            farneback(gray[i], gray[i + 2], DEFAULT_FLOW.rgb)
        best_rgb = min(best_rgb, (time.perf_counter() - start) / (gray.shape[0] - 2))
        start = time.perf_counter()
        for i in range(pads.shape[0] - 2):
            farneback(
                np.ascontiguousarray(pads[i]),
                np.ascontiguousarray(pads[i + 2]),
                DEFAULT_FLOW.tactile,
            )
        best_pad = min(best_pad, (time.perf_counter() - start) / (pads.shape[0] - 2))
    return best_rgb, best_pad


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--episodes", type=int, default=24, help="episodes to time (rounded to whole objects)"
    )
    parser.add_argument("--processes", type=int, default=os.cpu_count())
    args = parser.parse_args()
    import cv2

    from vitacphys_jax.windows import flow_pairs

    # one vertical and one shaking trial per object; the ontology needs three objects
    objects = max(3, round(args.episodes / 2))
    config = dataclasses.replace(
        PRESETS["small"],
        n_categories=1,
        objects_per_category=objects,
        n_ood_pairs=0,
        trials_per_protocol=1,
    )
    print(
        f"machine: {os.cpu_count()} CPU cores; OpenCV {cv2.__version__}; "
        f"{args.processes} worker processes"
    )
    with tempfile.TemporaryDirectory() as folder:
        write_synthetic_dataset(folder, config)
        ids = list_episode_ids(folder)
        attrs = [read_episode(episode_path(folder, e), fields=())["attrs"] for e in ids]
        pairs = sum(len(flow_pairs(config.n_frames, a["contact_index"])) for a in attrs)
        start = time.perf_counter()
        summary = build_flow_cache(folder, processes=args.processes, progress=False)
        wall = time.perf_counter() - start
        assert summary["computed"] == len(ids) and summary["pairs"] == pairs
        resume_start = time.perf_counter()
        again = build_flow_cache(folder, processes=args.processes, progress=False)
        resume = time.perf_counter() - resume_start
        rgb_s, pad_s = single_core_costs(folder)

    pairs_per_episode = pairs / len(ids)
    rate = pairs / wall
    projected = PAPER_EPISODES * pairs_per_episode / rate
    cpu_per_pair = summary["worker_cpu_s"] / pairs
    projected_idle = PAPER_EPISODES * pairs_per_episode * cpu_per_pair / args.processes
    single_core_pair = rgb_s + 3 * pad_s
    print(f"\n{'quantity':<52}{'value':>14}")
    rows = [
        ("episodes timed (T=35, contact 3..6)", f"{len(ids)}"),
        ("frame pairs per episode (mean)", f"{pairs_per_episode:.1f}"),
        ("wall time incl. process start-up (s)", f"{wall:.2f}"),
        ("throughput (frame pairs/s, all workers)", f"{rate:,.0f}"),
        ("worker CPU time per frame pair (ms)", f"{cpu_per_pair * 1e3:.2f}"),
        ("single core: RGB Farneback per pair (ms)", f"{rgb_s * 1e3:.2f}"),
        ("single core: tactile, 3 pads per pair (ms)", f"{3 * pad_s * 1e3:.2f}"),
        ("single core: frame pairs/s", f"{1 / single_core_pair:,.0f}"),
        (f"projected {PAPER_EPISODES} episodes at measured rate (min)", f"{projected / 60:.2f}"),
        (
            f"projected from CPU time, {args.processes} free cores (min)",
            f"{projected_idle / 60:.2f}",
        ),
        ("rerun with every episode cached (s)", f"{resume:.2f} ({again['skipped']} skipped)"),
    ]
    for name, value in rows:
        print(f"{name:<52}{value:>14}")


if __name__ == "__main__":
    main()
