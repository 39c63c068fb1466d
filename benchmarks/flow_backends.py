"""One frame pair's Farneback flow (wrist RGB + the three tactile pads), OpenCV on the host
against `vitacphys_jax.farneback` in JAX, at batch 1 and vmapped over a batch of trials.

    python benchmarks/flow_backends.py [--batch 64] [--repeats 20]

Prints median milliseconds per pair for: OpenCV (one thread, the streaming predictor's host path
per trial), the JAX flow at batch 1 (jitted, as a stream tick computes it on the device) and the
JAX flow vmapped over `--batch` trials (a closed-loop frame), with its compile time, and the mean
and largest endpoint error against OpenCV on the same textured pairs. Farneback's cost does not
depend on the image content.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def _pairs(n: int, seed: int = 0):
    """n textured RGB pairs (90, 160, 3) and tactile pairs (180, 40) moved by a sub-pixel shift."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (n, 100, 200, 3)).astype(np.float32)
    base = (base + np.roll(base, 1, 1) + np.roll(base, 1, 2)) / 3
    rgb = np.stack([base[:, :90, :160], base[:, 1:91, 2:162]], 1).astype(np.uint8)
    tac = np.zeros((n, 2, 180, 40), np.uint8)
    yy, xx = np.mgrid[:60, :40]
    for p in range(3):
        for i, dy in enumerate((0.0, 1.3)):
            blob = 150 * np.exp(-((yy - 25 - dy) ** 2 + (xx - 18) ** 2) / 50.0)
            tac[:, i, p * 60 : (p + 1) * 60] = blob.astype(np.uint8)
    return rgb, tac


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args(argv)
    import cv2
    import jax

    from vitacphys_jax import farneback as fb
    from vitacphys_jax import flow

    cv2.setNumThreads(1)
    rgb, tac = _pairs(args.batch)
    config = flow.DEFAULT_FLOW

    def host(i=0):
        r = flow.rgb_pair_flow(flow.to_gray(rgb[i, 0]), flow.to_gray(rgb[i, 1]), config)
        return r, flow.tactile_pair_flow(tac[i, 0], tac[i, 1], config)

    def pair(a, b, x, y):
        return fb.rgb_pair_flow(a, b, config), fb.tactile_pair_flow(x, y, config)

    one = jax.jit(pair)
    many = jax.jit(jax.vmap(pair))
    t0 = time.perf_counter()
    jax.block_until_ready(one(rgb[0, 0], rgb[0, 1], tac[0, 0], tac[0, 1]))
    compile_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(many(rgb[:, 0], rgb[:, 1], tac[:, 0], tac[:, 1]))
    compile_many = time.perf_counter() - t0
    host_ms = _median_ms(host, args.repeats)
    one_ms = _median_ms(
        lambda: jax.block_until_ready(one(rgb[0, 0], rgb[0, 1], tac[0, 0], tac[0, 1])),
        args.repeats,
    )
    many_ms = _median_ms(
        lambda: jax.block_until_ready(many(rgb[:, 0], rgb[:, 1], tac[:, 0], tac[:, 1])),
        max(3, args.repeats // 4),
    )
    got = [np.asarray(v, np.float32) for v in many(rgb[:, 0], rgb[:, 1], tac[:, 0], tac[:, 1])]
    want = [np.stack([host(i)[k] for i in range(args.batch)]).astype(np.float32) for k in (0, 1)]
    epe = [np.sqrt(((g - w) ** 2).sum(-1)) for g, w in zip(got, want)]
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()})")
    print("| path | ms per pair | compile s |")
    print("|---|---:|---:|")
    print(f"| OpenCV, host, 1 thread | {host_ms:.2f} | - |")
    print(f"| JAX, batch 1 | {one_ms:.2f} | {compile_one:.1f} |")
    print(f"| JAX, vmapped batch {args.batch} | {many_ms / args.batch:.3f} | {compile_many:.1f} |")
    print(
        f"float16 fields against OpenCV's: RGB endpoint error mean {epe[0].mean():.1e}, max "
        f"{epe[0].max():.1e} px; tactile mean {epe[1].mean():.1e}, max {epe[1].max():.1e} px"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
