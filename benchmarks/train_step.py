"""Training-step speed and memory of the ViTacPhys predictor, on a synthetic batch.

For every combination of seeds S and compute dtype: the jitted, donated, seed-vmapped train step
(GradNorm included) of the chosen preset on a device-resident random batch of B windows per seed.
Reports windows/s (S * B / median step time), the median step time over --steps steps after
--warmup (each waited for), windows/s of --steps steps dispatched back to back with one wait at
the end (as the training loop runs them: "pipelined"), peak device memory (GPU:
device.memory_stats(); the CPU backend reports none, so the process's peak resident memory is
shown instead), FLOPs per window from XLA's cost analysis of the lowered step (lowered for the
CPU where the backend, as GPU plugins do, has no cost analysis of lowered programs), and the
achieved fraction of a bf16 peak (--peak-tflops, 990 for an H100 SXM, dense), and the GB that the
compiled program's top-level copies write per call (a donated state that is not updated in place
shows up there).

--scan-steps K times calls of K scanned steps, the form the training loop runs (times per step).

    python benchmarks/train_step.py --preset paper --batch 32 --seeds 1,3 --dtypes float32,bfloat16
    python benchmarks/train_step.py --preset cpu --batch 32 --steps 10
"""

from __future__ import annotations

import argparse
import ast
import math
import re
import resource
import statistics
import sys
import time

import numpy as np

from experiments.run_record import write_json
from vitacphys_jax.config import SEED_LOOPS, model_preset, train_preset

# JAX and the training step are imported by the functions that run (ablation_cost.py and
# profile_step.py import these too): `--help` needs neither.


def _flops(stage) -> float:
    """FLOPs of a lowered (or compiled) program by XLA's HLO cost analysis."""
    try:
        cost = stage.cost_analysis()
    except NotImplementedError:  # some backends (GPU plugins) for lowered programs
        return float("nan")
    if isinstance(cost, (list, tuple)):  # older JAX: one dict per computation
        cost = cost[0]
    return float(cost.get("flops", float("nan"))) if cost else float("nan")


# Bytes per element of the HLO element types a state or batch can have.
_DTYPE_BYTES = {
    "pred": 1, "s8": 1, "u8": 1, "bf16": 2, "f16": 2, "s16": 2, "f32": 4, "s32": 4, "u32": 4,
    "f64": 8, "s64": 8,
}  # fmt: skip
_COPY = re.compile(r"^\s*(?:ROOT )?%?\S+ = (\w+)\[([\d,]*)\]\S* copy\(", re.MULTILINE)


def _serial_copied_gb(step, states, batch_s, num_seeds: int, scan_steps: int) -> float:
    """`_copied_gb` of one training step of the serial loop (batch_s: the call's (S, B, ...)
    batch, or (S, K, B, ...) for K scanned steps): S calls of its gradient program (which takes
    the step index too when K > 1) and one of its update program."""
    import jax

    indices = (np.int32(0),) * (1 if scan_steps == 1 else 2)  # seed, and step when K > 1
    gradient = step.one_seed.lower(states, *indices, batch_s)
    phase = jax.eval_shape(step.one_seed, states, *indices, batch_s)
    update = step.update.lower(states, *[phase] * num_seeds)
    return num_seeds * _copied_gb(gradient.compile()) + _copied_gb(update.compile())


def _copied_gb(compiled) -> float:
    """GB written per call by the `copy` instructions of the compiled program's entry computation.

    A donated state leaf that XLA cannot update in place is copied there first, once per call
    (the unrolled seed loop once copied the whole state so, see `train._unrolled_train_step`);
    copies inside fusions and loop bodies are not counted.
    """
    text = compiled.as_text()
    entry = text[text.index("ENTRY") :] if "ENTRY" in text else text
    total = 0
    for dtype, dims in _COPY.findall(entry):
        total += math.prod(int(d) for d in dims.split(",") if d) * _DTYPE_BYTES.get(dtype, 4)
    return total / 1e9


def _peak_memory(device) -> tuple[float, str]:
    stats = device.memory_stats() if hasattr(device, "memory_stats") else None
    if stats and "peak_bytes_in_use" in stats:
        return stats["peak_bytes_in_use"] / 2**30, "device peak"
    # ru_maxrss is in KiB on Linux: the process's peak, over every configuration run so far.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, "host RSS peak"


def configs(preset, num_seeds, overrides, batch=None):
    """(model config, train config) of a preset for S seeds."""
    model_cfg = model_preset(preset, **overrides)
    train_cfg = train_preset(
        preset, num_seeds=num_seeds, **({} if batch is None else {"batch_size": batch})
    )
    return model_cfg, train_cfg


def init_states(preset, num_seeds, overrides, batch=None):
    """(model config, train config, freshly initialised states) of a preset for S seeds."""
    import jax
    import jax.numpy as jnp

    from vitacphys_jax import train
    from vitacphys_jax.normalization import StiffnessNormalizer

    model_cfg, train_cfg = configs(preset, num_seeds, overrides, batch)
    keys = jax.random.split(jax.random.key(0), num_seeds)
    norms = StiffnessNormalizer(jnp.zeros(num_seeds), jnp.ones(num_seeds))
    states = train.init_train_states(model_cfg, train_cfg, keys, norms, steps_per_epoch=1000)
    return model_cfg, train_cfg, states


def setup(preset, num_seeds, dtype, batch, overrides, seed_loop="auto", scan_steps=1):
    """(jitted step, states, batch) of a preset: S seeds, random device-resident windows.

    scan_steps K > 1: the step runs K training steps in one call (`lax.scan`, as the training
    loop's chunks do), on batch leaves (S, K, B, ...): the same batch K times.
    """
    import jax
    import jax.numpy as jnp

    from vitacphys_jax import train
    from vitacphys_jax.batch_spec import random_batch

    model_cfg, train_cfg, states = init_states(
        preset, num_seeds, {**overrides, "compute_dtype": dtype}, batch
    )
    batches = [random_batch(s, model_cfg, batch) for s in range(num_seeds)]
    batch_s = jax.tree.map(lambda *xs: jnp.stack(xs), *batches)
    if scan_steps > 1:
        batch_s = jax.tree.map(lambda x: jnp.repeat(x[:, None], scan_steps, axis=1), batch_s)
    step = train.make_train_step(
        model_cfg,
        train_cfg,
        num_seeds=num_seeds,
        steps_per_epoch=1000,
        num_steps=scan_steps,
        seed_loop=seed_loop,
    )
    return step, states, batch_s


def flops_on_cpu(preset, num_seeds, dtype, batch, overrides, states, batch_s) -> float:
    """FLOPs of the same step lowered for the CPU, where the lowered cost analysis exists.

    The lowered program is backend-independent, but GPU plugins do not implement its cost
    analysis; only lowering happens here (no compilation, no arrays: shapes and dtypes only).
    """
    import jax

    from vitacphys_jax import train

    model_cfg, train_cfg = configs(preset, num_seeds, {**overrides, "compute_dtype": dtype}, batch)
    step = train.make_train_step(
        model_cfg,
        train_cfg,
        num_seeds=num_seeds,
        steps_per_epoch=1000,
        devices=jax.devices("cpu")[:1],
    )
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), (states, batch_s))
    return _flops(step.lower(*abstract))


def parse_overrides(items: list[str]) -> dict:
    """`FIELD=VALUE` strings -> {field: literal value (or the string itself)}."""
    overrides = {}
    for item in items:
        field, _, value = item.partition("=")
        try:
            overrides[field] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            overrides[field] = value
    return overrides


def bench(
    preset: str,
    num_seeds: int,
    dtype: str,
    batch: int,
    steps: int,
    warmup: int,
    overrides: dict,
    peak_tflops: float,
    seed_loop: str = "auto",
    scan_steps: int = 1,
) -> dict:
    import jax

    from vitacphys_jax import train
    from vitacphys_jax.sharding import seed_mesh

    k = scan_steps
    step, states, batch_s = setup(preset, num_seeds, dtype, batch, overrides, seed_loop, k)
    loop = train.resolve_seed_loop(seed_loop, seed_mesh(num_seeds))
    batch_1 = batch_s if k == 1 else jax.tree.map(lambda x: x[:, 0], batch_s)  # one step's
    t0 = time.perf_counter()
    if loop == "serial":
        # The serial seed loop is S calls of a jitted gradient program and one of an update
        # program: its first call compiles both (the compile column then includes one step).
        states, metrics = step(states, batch_s)
        jax.block_until_ready((states, metrics))
        compiled, flops, copied = step, float("nan"), float("nan")
    else:
        lowered = step.lower(states, batch_s)
        compiled = lowered.compile()
        # Counted on the lowered one-step program: after GPU compilation, convolutions become
        # cuDNN custom calls that the cost analysis does not count (it then reports ~2 instead of
        # ~119 GFLOP per paper-preset window), and a scan's body would be counted once, not K
        # times.
        flops = _flops(lowered) if k == 1 else float("nan")
        copied = _copied_gb(compiled)
    compile_s = time.perf_counter() - t0
    if not math.isfinite(flops):  # K > 1, or a backend without a lowered cost analysis
        flops = flops_on_cpu(preset, num_seeds, dtype, batch, overrides, states, batch_1)
    # The compiled program itself: calling a jitted `step` would compile a second time.
    for _ in range(warmup):
        states, metrics = compiled(states, batch_s)
    jax.block_until_ready((states, metrics))
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        states, metrics = compiled(states, batch_s)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t0)
    train.check_finite(metrics)
    median = statistics.median(times) / k  # per training step
    # As a training loop runs: steps dispatched back to back and one wait at the end, so the
    # host's kernel launches for the next step overlap the device's work on this one (the
    # synchronised steps above expose them).
    t0 = time.perf_counter()
    for _ in range(steps):
        states, metrics = compiled(states, batch_s)
    jax.block_until_ready((states, metrics))
    pipelined = (time.perf_counter() - t0) / (steps * k)
    train.check_finite(metrics)
    if loop == "serial":  # its K rounds of two programs, compiled again here, after the timing
        copied = k * _serial_copied_gb(step, states, batch_s, num_seeds, k)
    windows = num_seeds * batch
    memory, memory_kind = _peak_memory(jax.devices()[0])
    return {
        "preset": preset,
        "seeds": num_seeds,
        "dtype": dtype,
        "batch": batch,
        "step_ms": 1e3 * median,
        "windows_per_s": windows / median,
        "pipelined_ms": 1e3 * pipelined,
        "windows_per_s_pipelined": windows / pipelined,
        "gflop_per_window": flops / windows / 1e9,
        "tflops": flops / median / 1e12,
        "peak_fraction": flops / median / (peak_tflops * 1e12),
        "memory_gib": memory,
        "memory_kind": memory_kind,
        "compile_s": compile_s,
        "copied_gb": copied,
        "steps": steps,
        "overrides": overrides,
        "seed_loop": loop,
        "scan_steps": k,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper", choices=("paper", "cpu", "tiny"))
    # --batch-size: the experiment scripts' spelling
    parser.add_argument(
        "--batch", "--batch-size", type=int, default=32, help="windows per step and seed"
    )
    parser.add_argument("--seeds", default="1,3", help="comma-separated seed counts")
    parser.add_argument("--dtypes", default="float32,bfloat16")
    parser.add_argument("--steps", type=int, default=30, help="timed steps (median reported)")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a ModelConfig field, e.g. --set text_dim=384 "
        "--set resnet_widths=(8,16,32,64)",
    )
    parser.add_argument(
        "--seed-loop",
        default="auto",
        choices=SEED_LOOPS,
        help="vmap the step over seeds, unroll it into S copies, call a single-seed program "
        "S times (serial), or auto (unroll on one device, else vmap)",
    )
    parser.add_argument(
        "--peak-tflops",
        type=float,
        default=990.0,
        help="bf16 dense peak of the card (H100 SXM: 990)",
    )
    parser.add_argument(
        "--scan-steps",
        type=int,
        default=1,
        help="training steps per call (lax.scan, the training loop's --scan-steps); "
        "times are per training step",
    )
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    import jax

    device = jax.devices()[0]
    print(
        f"device: {device.platform} {device.device_kind} x{jax.device_count()}  "
        f"(jax {jax.__version__})",
        flush=True,
    )
    overrides = parse_overrides(args.set)
    rows = []
    for num_seeds in [int(s) for s in args.seeds.split(",")]:
        for dtype in args.dtypes.split(","):
            row = bench(
                args.preset,
                num_seeds,
                dtype,
                args.batch,
                args.steps,
                args.warmup,
                overrides,
                args.peak_tflops,
                args.seed_loop,
                args.scan_steps,
            )
            rows.append(row)
            print(f"  done S={num_seeds} {dtype}: {row['step_ms']:.1f} ms/step", flush=True)

    header = (
        f"{'preset':<6} {'loop':<6} {'S':>2} {'dtype':<9} {'B':>3} {'step ms':>9} "
        f"{'windows/s':>10} {'pipelined':>9} {'GFLOP/win':>10} {'TFLOP/s':>8} {'of peak':>8} "
        f"{'memory GiB':>17} {'compile s':>9} {'copied GB':>9}"
    )
    print(header)
    for r in rows:
        print(
            f"{r['preset']:<6} {r['seed_loop']:<6} {r['seeds']:>2} {r['dtype']:<9} {r['batch']:>3} "
            f"{r['step_ms']:>9.1f} {r['windows_per_s']:>10.1f} "
            f"{r['windows_per_s_pipelined']:>9.1f} {r['gflop_per_window']:>10.3g} "
            f"{r['tflops']:>8.3g} {100 * r['peak_fraction']:>7.3g}% "
            f"{r['memory_gib']:>6.2f} {r['memory_kind']:>10} {r['compile_s']:>9.1f} "
            f"{r['copied_gb']:>9.3f}"
        )
    if args.json:
        write_json(args.json, {"device": f"{device.platform} {device.device_kind}", "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
