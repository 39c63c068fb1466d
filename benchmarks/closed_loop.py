"""Closed-loop grasping throughput: trials per second of the jitted closed loop.

    python benchmarks/closed_loop.py [--preset cpu] [--batch 64] [--hold-s 5.0] [--calls 2]

An untrained policy of the preset (the cost does not depend on the weights) grasps the first
robot objects, `--batch` trials per call (one 30 Hz frame = policy inference, 10 physics
substeps, tactile maps and the wrist-camera render), timed over `--calls` calls after the
first (which compiles). Prints one JSON line: compile s, s per call, trials/s, frames/s.
"""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="cpu")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--hold-s", type=float, default=5.0)
    p.add_argument("--calls", type=int, default=2)
    args = p.parse_args()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from vitacphys_jax.policy import closed_loop, controller, objective
    from vitacphys_jax.policy.config import policy_preset, policy_train_preset
    from vitacphys_jax.sim import robot_objects

    cfg = policy_preset(args.preset)
    tc = policy_train_preset(args.preset)
    example = {
        "rgb": jnp.zeros((1, 90, 160, 3), jnp.uint8),
        "proprio": jnp.zeros((1, 6)),
        "props": jnp.zeros((1, 4), jnp.int32),
    }
    state = objective.create_state(jax.random.key(0), cfg, tc, example)
    ones = jnp.ones(6)
    norm = objective.Normaliser(jnp.zeros(6), ones, jnp.zeros(6), 0.3 * ones)
    variables = {"params": state.params, "batch_stats": state.batch_stats, "normaliser": norm}
    ccfg = controller.ControllerConfig(cfg)
    act = controller.PolicyAct(ccfg)
    loop = closed_loop.LoopConfig(hold_s=args.hold_s)
    objs = robot_objects.robot_objects(0)
    specs = [objs[i % len(objs)] for i in range(args.batch)]
    beliefs = np.zeros((args.batch, 3), np.int32)
    times = []
    for c in range(args.calls + 1):
        keys = jax.random.split(jax.random.key(c), args.batch)
        t0 = time.perf_counter()
        out = closed_loop.simulate(
            loop, act, controller.init(ccfg), variables, specs, beliefs, keys
        )
        times.append(time.perf_counter() - t0)
    per_call = float(np.median(times[1:])) if len(times) > 1 else float("nan")
    print(
        json.dumps(
            {
                "backend": jax.default_backend(),
                "device": str(jax.devices()[0]),
                "preset": args.preset,
                "batch": args.batch,
                "frames_per_trial": loop.n_frames,
                "first_call_s": round(times[0], 2),
                "s_per_call": round(per_call, 3),
                "trials_per_s": round(args.batch / per_call, 2),
                "frames_per_s": round(args.batch * loop.n_frames / per_call, 1),
                "clean": int(np.sum(out["summary"]["outcome"] == 0)),
            }
        )
    )


if __name__ == "__main__":
    main()
