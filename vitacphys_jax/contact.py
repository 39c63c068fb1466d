"""Contact-onset detection from the tactile signal (paper: "Contact is detected when the tactile
response within a temporal window changes beyond a preset threshold").

The tactile response of a frame is the sum of its 8-bit readings over all three pads. Contact is
detected at the first frame whose response exceeds the lowest response of the preceding
`window` frames (itself included) by more than `threshold` counts. Comparing with a recent
minimum rather than with zero makes the rule indifferent to a sensor's resting offset or slow
drift, as on a real glove.

Two forms of the same rule: `detect_onset` over a recorded sequence (the dataset generator) and
`init` / `update` over a stream, one frame at a time (deployment at 30 Hz). Both are pure JAX
and also accept NumPy arrays.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True)
class ContactConfig:
    """window: frames in the comparison window (>= 2). threshold: counts of 8-bit readings."""

    window: int = 4
    threshold: float = 24.0

    def __post_init__(self):
        if self.window < 2:
            raise ValueError(f"ContactConfig: window={self.window} must be >= 2")
        if not self.threshold > 0:
            raise ValueError(f"ContactConfig: threshold={self.threshold} must be > 0")


def response(tactile) -> jax.Array:
    """Per-frame tactile response: sum of readings, `(..., H, W)` uint8 -> `(...)` float32."""
    x = jnp.asarray(tactile)
    if x.ndim < 2:
        raise ValueError(f"tactile must be (..., H, W), got shape {x.shape}")
    return jnp.sum(x.astype(jnp.float32), axis=(-2, -1))


def detect_onset(tactile_THW, config: ContactConfig = ContactConfig()) -> jax.Array:
    """First frame of detected contact in a sequence, or -1 if none.

    Args:
      tactile_THW: `(T, H, W)` uint8 maps (e.g. `(T, 180, 40)`), or `(B, T, H, W)` for a batch.
    Returns:
      int32 scalar (or `(B,)`): index t of the first frame with
      response[t] - min(response[max(0, t - window + 1) : t + 1]) > threshold.
    """
    r = response(tactile_THW)
    if r.ndim == 2:
        return jax.vmap(lambda rr: _onset_1d(rr, config))(r)
    if r.ndim != 1:
        raise ValueError(
            f"tactile must be (T, H, W) or (B, T, H, W), got shape {jnp.shape(tactile_THW)}"
        )
    return _onset_1d(r, config)


def _onset_1d(r_T: jax.Array, config: ContactConfig) -> jax.Array:
    T = r_T.shape[0]
    padded = jnp.concatenate([jnp.full((config.window - 1,), jnp.inf, r_T.dtype), r_T])
    windows_TW = jnp.stack([padded[k : k + T] for k in range(config.window)], axis=1)
    rise_T = r_T - jnp.min(windows_TW, axis=1)
    fired_T = rise_T > config.threshold
    return jnp.where(jnp.any(fired_T), jnp.argmax(fired_T), -1).astype(jnp.int32)


@struct.dataclass
class OnsetState:
    """Streaming detector state: the last `window - 1` responses and the onset frame so far."""

    recent: jax.Array  # (window - 1,) float32, +inf before enough frames arrived
    t: jax.Array  # frames seen
    onset: jax.Array  # frame index of detected onset, -1 before


def init(config: ContactConfig = ContactConfig()) -> OnsetState:
    return OnsetState(
        recent=jnp.full((config.window - 1,), jnp.inf, jnp.float32),
        t=jnp.int32(0),
        onset=jnp.int32(-1),
    )


def update(
    state: OnsetState, tactile_HW, config: ContactConfig = ContactConfig()
) -> tuple[OnsetState, jax.Array]:
    """Feed one frame `(H, W)`; returns (state, in_contact) where in_contact stays True from the
    detected onset on (the policy's contact indicator c)."""
    r = response(tactile_HW)
    rise = r - jnp.minimum(jnp.min(state.recent), r)
    fired = (rise > config.threshold) & (state.onset < 0)
    onset = jnp.where(fired, state.t, state.onset)
    recent = jnp.concatenate([state.recent[1:], r[None]])
    new = OnsetState(recent=recent, t=state.t + 1, onset=onset)
    return new, onset >= 0
