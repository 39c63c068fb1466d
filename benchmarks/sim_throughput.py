"""Simulated-lab throughput: physics env-steps/s and wrist-camera frames/s against batch size.

    python benchmarks/sim_throughput.py [--batches 64 128 256] [--frames 54] [--json FILE]

Physics: `rollout.simulate` (the generator's compiled program: reset, demonstrator, MJX steps with
10 substeps per 30 Hz frame, tactile maps every frame) over B trials of catalogue objects, both
protocols alternating. env-steps/s counts MJX physics steps (B x frames x substeps per second);
frames/s counts 30 Hz frames with their tactile maps. Rendering: `rollout.render` of the recorded
joint positions (kinematics + ray-cast camera, 160 x 90), frames/s. Each row: the first call
(compilation plus one run) and the best of `--repeats` timed calls after it.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from experiments.run_record import write_json
from vitacphys_jax.sim import catalogue

# JAX and the MJX lab are imported by the functions that run: `--help` needs neither.


def _peak_gib() -> float | None:
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    peak = stats.get("peak_bytes_in_use")
    return None if peak is None else peak / 2**30


def _timed(fn, repeats: int) -> tuple[float, float, object]:
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return first, best, out


def bench(
    batch: int, n_frames: int, render_frames: int, chunk: int, repeats: int, seed: int
) -> dict:
    import jax

    from vitacphys_jax.sim import env, rollout, world

    specs_all = catalogue.make_catalogue(seed)
    specs = [specs_all[i % len(specs_all)] for i in range(batch)]
    protocols = [env.PROTOCOLS[i % 2] for i in range(batch)]
    keys = jax.random.split(jax.random.key(seed), batch)
    first_p, best_p, rec = _timed(
        lambda: rollout.simulate("human", specs, protocols, keys, n_frames), repeats
    )
    qpos = rec["qpos"][:, :render_frames]
    first_r, best_r, _ = _timed(lambda: rollout.render("human", specs, qpos, chunk), repeats)
    return {
        "batch": batch,
        "frames": n_frames,
        "physics_first_s": first_p,
        "physics_s": best_p,
        "env_steps_per_s": batch * n_frames * world.SUBSTEPS / best_p,
        "sim_frames_per_s": batch * n_frames / best_p,
        "render_frames": render_frames,
        "render_chunk": chunk,
        "render_first_s": first_r,
        "render_s": best_r,
        "rendered_frames_per_s": batch * render_frames / best_r,
        "nan": bool(not np.isfinite(rec["pad_force"]).all()),
        "peak_device_gib": _peak_gib(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 128, 256])
    parser.add_argument(
        "--frames", type=int, default=54, help="30 Hz frames per trial (the generator's)"
    )
    parser.add_argument("--render-frames", type=int, default=35, help="frames rendered per trial")
    parser.add_argument(
        "--chunk",
        type=int,
        default=None,
        help="frames per render step (default: 1 on CPU, 1024 on GPU)",
    )
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    import jax

    device = jax.devices()[0]
    chunk = args.chunk or (1 if device.platform == "cpu" else 1024)
    print(
        f"device: {device.platform} {device.device_kind} (jax {jax.__version__}); "
        f"render chunk {chunk}",
        flush=True,
    )
    rows = []
    for b in args.batches:
        try:
            row = bench(b, args.frames, args.render_frames, chunk, args.repeats, args.seed)
        except ValueError as exc:  # a batch the CPU backend cannot run (CPU_BATCH_LIMIT)
            print(f"B={b}: skipped: {exc}", flush=True)
            continue
        except jax.errors.JaxRuntimeError as exc:  # out of memory: the previous row was the largest
            print(f"B={b}: {type(exc).__name__}: {str(exc)[:200]}", flush=True)
            break
        rows.append(row)
        print(
            f"B={b:5d}  physics {row['physics_s']:7.2f} s "
            f"({row['env_steps_per_s']:10,.0f} env-steps/s, "
            f"first {row['physics_first_s']:6.1f} s)  render {row['render_s']:7.2f} s "
            f"({row['rendered_frames_per_s']:9,.0f} frames/s, first {row['render_first_s']:6.1f} s)"
            f"  nan={row['nan']}",
            flush=True,
        )
    if args.json:
        write_json(args.json, {"device": f"{device.platform} {device.device_kind}", "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
