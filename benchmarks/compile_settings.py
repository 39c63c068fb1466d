"""What XLA's CPU compile settings cost the test suite: two of its typical programs compiled under
each setting, each in a fresh process (no compilation cache).

Programs: `rollout` (an MJX rollout of the simulated person, 4 catalogue objects, 20 frames, as the
simulation tests run it) and `train_step` (the tiny predictor's training step, 3 seeds vmapped, one
step on a random batch, as benchmarks/train_step.py builds it). Settings: `level0` (XLA's backend
optimisation off, the suite's setting until 2026-12-24), `suite` (tests/fast_compile.py, what the
suite uses now) and `default` (XLA's own). Per run: XLA compile seconds, tracing seconds, the
process's CPU seconds and its wall time, and a checksum of the result (the settings change it by
float rounding only).

    python benchmarks/compile_settings.py [--programs rollout,train_step]
        [--settings level0,suite,default] [--repeats 2]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def suite_flags() -> dict[str, str]:
    """The suite's settings, read from the test helper that sets them."""
    spec = importlib.util.spec_from_file_location("fast_compile", ROOT / "tests/fast_compile.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return dict(module.FLAGS)


def settings() -> dict[str, dict[str, str]]:
    suite = suite_flags()
    level0 = "xla_backend_optimization_level"
    return {"level0": {level0: suite[level0]}, "suite": suite, "default": {}}


def _measure(program: str) -> dict:
    """Runs in the child process: compiles and runs `program` once, returns its timings."""
    import collections
    import time

    import jax
    import numpy as np

    totals = collections.defaultdict(float)
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **_: totals.__setitem__(event, totals[event] + duration)
    )
    start = time.perf_counter()
    if program == "rollout":
        from vitacphys_jax.sim import catalogue, rollout

        specs = [s for s in catalogue.make_catalogue(0) if not s.ood_pair][:4]
        keys = jax.random.split(jax.random.key(0), len(specs))
        rec = rollout.simulate("human", specs, ["vertical"] * len(specs), keys, 20)
        checksum = float(np.asarray(rec["pad_force"], np.float64).sum())
    elif program == "train_step":
        from train_step import setup  # the train-step benchmark's own random-batch step

        step, states, batch = setup("tiny", 3, "float32", 4, {}, seed_loop="vmap")
        _, metrics = step(states, batch)
        checksum = float(np.asarray(metrics["loss"], np.float64).sum())
    else:
        raise SystemExit(f"unknown program {program!r}: expected rollout or train_step")
    return {
        "wall_s": time.perf_counter() - start,
        "cpu_s": time.process_time(),
        "compile_s": totals["/jax/core/compile/backend_compile_duration"],
        "trace_s": totals["/jax/core/compile/jaxpr_trace_duration"],
        "checksum": checksum,
    }


def run_one(program: str, flags: dict[str, str]) -> dict:
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS=" ".join(f"--{k}={v}" for k, v in flags.items()),
        PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    )
    code = (
        "import json, sys; sys.path.insert(0, 'benchmarks'); import compile_settings as c; "
        f"print(json.dumps(c._measure({program!r})))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise SystemExit(f"{program} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--programs", default="rollout,train_step")
    p.add_argument("--settings", default="level0,suite,default")
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args(argv)
    known = settings()
    names = args.settings.split(",")
    for name in names:
        if name not in known:
            raise SystemExit(f"--settings: unknown {name!r}, expected one of {sorted(known)}")
    print("| program | setting | compile s | trace s | CPU s | wall s | checksum |")
    print("|---|---|---:|---:|---:|---:|---:|")
    # Interleaved (setting after setting, then the next repeat) so a drift in the machine's speed
    # falls on every setting alike.
    for program in args.programs.split(","):
        for _ in range(args.repeats):
            for name in names:
                r = run_one(program, known[name])
                print(
                    f"| {program} | {name} | {r['compile_s']:.1f} | {r['trace_s']:.1f} | "
                    f"{r['cpu_s']:.1f} | {r['wall_s']:.1f} | {r['checksum']:.6g} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
