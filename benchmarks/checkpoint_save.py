"""How long an epoch checkpoint holds up training: synchronous vs background (async) orbax saves.

Saves the real train state of a preset (S seeds, initialised as the runner does; the optimiser
moments are filled with random values so that compression sees realistic bytes, not zeros) a few
times each way, and reports per save the time `save_checkpoint` blocks the caller and the time
until the checkpoint is on disk, plus the checkpoint's size.

    python benchmarks/checkpoint_save.py --preset paper --seeds 3 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_step import init_states

# JAX and orbax are imported by the functions that run: `--help` needs neither.


def _state(preset: str, num_seeds: int, text_dim: int):
    import jax
    import jax.numpy as jnp

    _, _, state = init_states(preset, num_seeds, {"text_dim": text_dim})
    # Fresh Adam moments are zeros, which compress to nothing; trained ones do not.
    leaves, tree = jax.tree.flatten(state.opt_state)
    noisy = [
        jax.random.normal(jax.random.key(i), x.shape, x.dtype)
        if jnp.issubdtype(x.dtype, jnp.floating) and x.size > 1
        else x
        for i, x in enumerate(leaves)
    ]
    return state.replace(opt_state=jax.tree.unflatten(tree, noisy))


def _bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--text-dim", type=int, default=384)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    import jax

    from vitacphys_jax import checkpoint

    state = _state(args.preset, args.seeds, args.text_dim)
    jax.block_until_ready(state)
    root = Path(tempfile.mkdtemp(prefix="ckpt_bench_"))
    rows = []
    try:
        for mode in ("sync", "async"):
            manager = checkpoint.checkpoint_manager(
                root / mode, max_to_keep=2, async_save=mode == "async"
            )
            blocked, done = [], []
            for number in range(args.repeats):
                t0 = time.perf_counter()
                checkpoint.save_checkpoint(
                    manager, number, state, {"epoch": number}, block=mode == "sync"
                )
                blocked.append(time.perf_counter() - t0)
                manager.wait_until_finished()
                done.append(time.perf_counter() - t0)
            manager.close()
            size = _bytes(root / mode / str(args.repeats - 1))
            rows.append((mode, statistics.median(blocked), statistics.median(done), size))
    finally:
        shutil.rmtree(root, ignore_errors=True)

    device = jax.devices()[0]
    print(
        f"{args.preset} train state, S={args.seeds}, median of {args.repeats} saves "
        f"({device.device_kind}, {jax.device_count()} device(s))"
    )
    print(f"{'mode':6s} {'blocks (s)':>11s} {'on disk (s)':>12s} {'size (GB)':>10s}")
    for mode, b, d, size in rows:
        print(f"{mode:6s} {b:11.3f} {d:12.2f} {size / 1e9:10.2f}")


if __name__ == "__main__":
    main()
