"""Farneback optical flow of one frame pair, on the host with OpenCV: the one copy of the
parameters and the computation that the training data's flow cache (`data_pipeline.flow_cache`)
and the streaming predictor (`vitacphys_jax.deploy.predictor_stream`) both use.

Both modalities are computed with `cv2.calcOpticalFlowFarneback` (RGB converted to gray) and
returned as float16 pixels per pair (dx, dy), the dtype the model reads.

Tactile flow is computed per 60x40 fingertip pad and the three results are stacked. The pads are
separate sensors; computed on the stacked 180x40 image, Farneback's polynomial expansion, its
averaging window and the image pyramid would mix rows of neighbouring pads, so motion of one
fingertip would appear at the border of the next.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np

# OpenCV is imported by the two functions that call it: the flow cache's command line and the
# configs here (DEFAULT_FLOW, read by the dataset tools) need no OpenCV.

# Part of the flow cache's key: bump it when the computation below changes.
FLOW_CACHE_VERSION = 1
PAD_H = 60  # rows of one fingertip pad in the stacked (180, 40) tactile map


@dataclasses.dataclass(frozen=True)
class FarnebackParams:
    """Arguments of cv2.calcOpticalFlowFarneback (OpenCV's names)."""

    pyr_scale: float = 0.5
    levels: int = 3
    winsize: int = 15
    iterations: int = 3
    poly_n: int = 5
    poly_sigma: float = 1.2
    flags: int = 0

    def __post_init__(self):
        if not 0 < self.pyr_scale < 1:
            raise ValueError(f"pyr_scale={self.pyr_scale} must lie in (0, 1)")
        for name in ("levels", "winsize", "iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)} must be >= 1")
        if self.poly_n not in (5, 7):
            raise ValueError(f"poly_n={self.poly_n} must be 5 or 7 (OpenCV supports only these)")
        if self.poly_sigma <= 0:
            raise ValueError(f"poly_sigma={self.poly_sigma} must be positive")


@dataclasses.dataclass(frozen=True)
class FlowConfig:
    """Flow parameters per modality. The tactile pads are 60x40, so they get a shallower pyramid and
    a smaller window than the 160x90 wrist image (OpenCV's reference values)."""

    rgb: FarnebackParams = FarnebackParams()
    tactile: FarnebackParams = FarnebackParams(levels=2, winsize=9, poly_sigma=1.1)
    tactile_per_pad: bool = True

    def key(self) -> str:
        record = {"version": FLOW_CACHE_VERSION, **dataclasses.asdict(self)}
        return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]

    def to_dict(self) -> dict:
        return {"version": FLOW_CACHE_VERSION, "key": self.key(), **dataclasses.asdict(self)}


DEFAULT_FLOW = FlowConfig()


def farneback(prev_HW: np.ndarray, next_HW: np.ndarray, params: FarnebackParams) -> np.ndarray:
    """`(H, W, 2)` float32 flow from one uint8 gray image to the next."""
    import cv2

    return cv2.calcOpticalFlowFarneback(
        prev_HW,
        next_HW,
        None,
        params.pyr_scale,
        params.levels,
        params.winsize,
        params.iterations,
        params.poly_n,
        params.poly_sigma,
        params.flags,
    )


def to_gray(rgb_HW3: np.ndarray) -> np.ndarray:
    """`(H, W)` uint8 gray image of an `(H, W, 3)` uint8 RGB frame (OpenCV's weights)."""
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(rgb_HW3), cv2.COLOR_RGB2GRAY)


def rgb_pair_flow(
    prev_gray_HW: np.ndarray, next_gray_HW: np.ndarray, config: FlowConfig = DEFAULT_FLOW
) -> np.ndarray:
    """`(H, W, 2)` float16 wrist-camera flow between two gray frames (see `to_gray`)."""
    return farneback(prev_gray_HW, next_gray_HW, config.rgb).astype(np.float16)


def tactile_pair_flow(
    prev_HW: np.ndarray, next_HW: np.ndarray, config: FlowConfig = DEFAULT_FLOW
) -> np.ndarray:
    """`(180, 40, 2)` float16 tactile flow between two stacked uint8 maps, per pad (see above)."""
    prev_HW, next_HW = np.ascontiguousarray(prev_HW), np.ascontiguousarray(next_HW)
    if not config.tactile_per_pad:
        return farneback(prev_HW, next_HW, config.tactile).astype(np.float16)
    out = np.zeros((*prev_HW.shape, 2), np.float16)
    for k in range(prev_HW.shape[0] // PAD_H):
        rows = slice(k * PAD_H, (k + 1) * PAD_H)
        out[rows] = farneback(prev_HW[rows], next_HW[rows], config.tactile)
    return out
