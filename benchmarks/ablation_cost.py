"""What each Table III row costs to train: FLOPs and memory of its compiled training step.

For every ablation (`ModelConfig.ablation`; `none` is the full model): the jitted S-seed training
step of the preset on a random batch of B windows per seed is lowered and compiled, not run, and
XLA's analyses are read off the compiled program: FLOPs per window (HLO cost analysis of the
lowered step, backend-independent), and the temporary, argument and output bytes of
`memory_analysis()` (arguments: the states and the batch arrays the row reads; jit drops the
inputs a program does not use). A removed stream is not built, so its share of both disappears.
Memory analysis is that of the backend that compiles: on the CPU it is not the GPU's figure, so
compare rows, not backends.

    python benchmarks/ablation_cost.py --preset paper --set text_dim=384 --set rnn_unroll=14
    python benchmarks/ablation_cost.py --preset tiny --ablations none,no_flow
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_step import _flops, parse_overrides, setup

from experiments.run_record import write_json
from vitacphys_jax.config import ABLATIONS


def cost(
    preset: str,
    num_seeds: int,
    dtype: str,
    batch: int,
    ablation: str,
    overrides: dict,
    seed_loop: str = "auto",
) -> dict:
    """FLOPs and compiled memory of one ablation's training step (nothing is executed)."""
    t0 = time.perf_counter()
    step, states, batch_s = setup(
        preset, num_seeds, dtype, batch, {**overrides, "ablation": ablation}, seed_loop
    )
    lowered = step.lower(states, batch_s)  # only shapes and dtypes are read
    compiled = lowered.compile()
    memory = compiled.memory_analysis()
    windows = num_seeds * batch
    return {
        "ablation": ablation,
        "preset": preset,
        "seeds": num_seeds,
        "dtype": dtype,
        "batch": batch,
        "gflop_per_window": _flops(lowered) / windows / 1e9,
        "temp_gib": memory.temp_size_in_bytes / 2**30,
        "argument_gib": memory.argument_size_in_bytes / 2**30,
        "output_gib": memory.output_size_in_bytes / 2**30,
        "argument_bytes": int(memory.argument_size_in_bytes),
        "compile_s": time.perf_counter() - t0,
        "overrides": overrides,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper", choices=("paper", "cpu", "tiny"))
    parser.add_argument("--ablations", default=",".join(ABLATIONS), help="comma-separated")
    # --batch-size: the experiment scripts' spelling
    parser.add_argument(
        "--batch", "--batch-size", type=int, default=32, help="windows per step and seed"
    )
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--dtype", default="bfloat16", choices=("float32", "bfloat16"))
    parser.add_argument(
        "--seed-loop",
        default="unroll",
        choices=("vmap", "unroll"),
        help="unroll: the training runs' `auto` on one device",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a ModelConfig field, e.g. --set text_dim=384",
    )
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    ablations = args.ablations.split(",")
    unknown = sorted(set(ablations) - set(ABLATIONS))
    if unknown:
        parser.error(f"--ablations: unknown {unknown}; expected some of {list(ABLATIONS)}")
    # JAX loads once the options are checked: `--help` needs none of it
    import jax

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (jax {jax.__version__})", flush=True)
    overrides = parse_overrides(args.set)
    rows = []
    for ablation in ablations:
        row = cost(
            args.preset, args.seeds, args.dtype, args.batch, ablation, overrides, args.seed_loop
        )
        rows.append(row)
        print(f"  done {ablation} ({row['compile_s']:.0f} s)", flush=True)

    print(f"{'ablation':<20} {'GFLOP/win':>10} {'temp GiB':>9} {'args GiB':>9} {'out GiB':>8}")
    for r in rows:
        print(
            f"{r['ablation']:<20} {r['gflop_per_window']:>10.3g} {r['temp_gib']:>9.2f} "
            f"{r['argument_gib']:>9.2f} {r['output_gib']:>8.2f}"
        )
    if args.json:
        write_json(args.json, {"device": f"{device.platform} {device.device_kind}", "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
