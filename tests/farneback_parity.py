"""Helpers of the JAX Farneback's parity tests (tests/test_farneback.py, tests/test_generate.py):
test images, endpoint errors against OpenCV, and a fresh process compiled as users compile."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import jax
import numpy as np

from vitacphys_jax import farneback as fb
from vitacphys_jax import flow

P = flow.DEFAULT_FLOW
SHIFTS = ((0.6, -0.3), (2.5, 1.2), (-4.0, 3.0), (1.0, 0.0))


def textured_pair(h, w, shift, seed=0):
    """A smooth random texture and the same texture moved by `shift` = (dx, dy) pixels (sub-pixel
    by bicubic warping), uint8."""
    rng = np.random.default_rng(seed)
    base = cv2.resize(
        rng.random((h // 4 + 10, w // 4 + 10)).astype(np.float32),
        (w + 40, h + 40),
        interpolation=cv2.INTER_CUBIC,
    )
    moved = cv2.warpAffine(base, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), base.shape[::-1])
    crop = (slice(20, 20 + h), slice(20, 20 + w))
    return [(np.clip(x[crop], 0, 1) * 255).astype(np.uint8) for x in (base, moved)]


def blob_pair(shift, seed=0):
    """Stacked (180, 40) tactile maps: on each pad a contact blob on a dark pad, moved by
    `shift` in the next map (mostly zero counts, as the lab's pads)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:60, :40].astype(np.float64)
    maps = np.zeros((2, 180, 40), np.uint8)
    for pad in range(3):
        cy, cx, peak = 25 + rng.uniform(-5, 5), 18 + rng.uniform(-4, 4), rng.uniform(40, 200)
        for i, (dx, dy) in enumerate(((0, 0), shift)):
            blob = peak * np.exp(-((yy - cy - dy) ** 2 + (xx - cx - dx) ** 2) / 50.0)
            maps[i, pad * 60 : (pad + 1) * 60] = blob.astype(np.uint8)
    return maps


def endpoint_errors(a, b):
    return np.sqrt(((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2).sum(-1))


def parity() -> list[dict]:
    """Per shift and modality shape: endpoint error of the JAX flow against OpenCV's (pixels)."""
    out = []
    for shift in SHIFTS:
        for (h, w), params in (((90, 160), P.rgb), ((60, 40), P.tactile)):
            a, b = textured_pair(h, w, shift)
            want = flow.farneback(a, b, params)
            got = np.asarray(fb.farneback(a, b, params))
            assert got.shape == want.shape == (h, w, 2)
            epe = endpoint_errors(got, want)
            row = {"shape": [h, w], "shift": list(shift), "mean": epe.mean(), "max": epe.max()}
            out.append({**row, "largest_flow": float(np.abs(want).max())})
    return out


def lab_parity(dataset_dir: str, episodes: int) -> dict:
    """Endpoint errors (px) of the JAX flow against the flow cache's OpenCV flow over every pair
    the windows read in the first `episodes` episodes of a dataset: float16 fields, as stored."""
    from data_pipeline.dataset_format import episode_path, list_episode_ids, read_episode
    from data_pipeline.flow_cache import compute_episode_flow

    pair = jax.jit(
        jax.vmap(lambda a, b, x, y: (fb.rgb_pair_flow(a, b, P), fb.tactile_pair_flow(x, y, P)))
    )
    errors = {"rgb": [], "tactile": []}
    flows = {"rgb": [], "tactile": []}
    for eid in list_episode_ids(dataset_dir)[:episodes]:
        ep = read_episode(episode_path(dataset_dir, eid), ("rgb", "tactile"))
        c = int(ep["attrs"]["contact_index"])
        pairs, want_r, want_t = compute_episode_flow(ep["rgb"], ep["tactile"], c)
        i, j = pairs[:, 0], pairs[:, 1]
        got = pair(ep["rgb"][i], ep["rgb"][j], ep["tactile"][i], ep["tactile"][j])
        for kind, g, w in zip(("rgb", "tactile"), got, (want_r, want_t)):
            errors[kind].append(endpoint_errors(np.asarray(g, np.float32), w))
            flows[kind].append(np.sqrt((w.astype(np.float32) ** 2).sum(-1)))
    out = {"pairs": int(sum(e.shape[0] for e in errors["rgb"]))}
    for kind, per_episode in errors.items():
        e, f = np.concatenate(per_episode).ravel(), np.concatenate(flows[kind]).ravel()
        out[kind] = {
            "mean": float(e.mean()),
            "p99": float(np.quantile(e, 0.99)),
            "max": float(e.max()),
            "share_over_0.01": float(np.mean(e > 0.01)),
            "opencv_flow_at_max": float(f[e.argmax()]),
            "largest_flow": float(f.max()),
            "median_flow": float(np.median(f)),
        }
    return out


def in_a_production_process(call: str):
    """JSON of `call` (an expression over this module as `t`) evaluated in a fresh process compiled
    as users compile: the suite's settings minus its backend optimisation level 0 (as the
    generator tests run). With the suite's level 0 and loop emitters together, XLA moves flows
    of a whole number of pixels by up to 0.08 px in a few percent of the pixels (measured; every
    other combination, and XLA's defaults, agree with OpenCV)."""
    flags = os.environ.get("XLA_FLAGS", "").split()
    env = dict(os.environ, XLA_FLAGS=" ".join(f for f in flags if "optimization_level" not in f))
    code = (
        f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
        f"import farneback_parity as t; print(json.dumps({call}))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])
