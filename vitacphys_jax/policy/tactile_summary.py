"""Low-dimensional tactile features for the ViTacFormer-style baseline, from the pressure maps.

ViTacFormer reads a force/torque vector per fingertip; the lab's sensors give 60 x 40 pressure
maps (`sim/tactile.py`: thumb, index, middle stacked along rows to (180, 40) uint8). This module
reduces each pad's map to an F/T-like summary of 6 numbers, in this order:

  0 force_n   calibrated normal force F = a S + b if S > 0 else 0, N (S = the mean active reading
              / 255, `outcomes.pad_readings`; a, b per pad from `OutcomeConfig.calib_a/calib_b`)
  1 row       intensity-weighted centroid along the pad, proximal edge 0 to fingertip 1
  2 col       intensity-weighted centroid across the pad, 0 to 1
  3 area      active area: the fraction of taxels > 0
  4 var_row   intensity-weighted second central moment along rows, in pad lengths squared
  5 var_col   the same across columns, in pad widths squared

Taxel r sits at (r + 0.5) / 60 of the pad's length (column c at (c + 0.5) / 40 of its width), so
a centroid lies in (0, 1), a uniformly loaded pad has centroid 0.5 and moment (n^2 - 1) / (12 n^2)
(about 1/12), and one active taxel has moment 0. An empty pad has centroid 0.5 (the pad's centre),
area 0 and moments 0. Intensities are the raw 8-bit counts. A frame is 3 x 6 = 18 values
(`FEATURE_NAMES`: thumb's six, then index, then middle).

Windows for the policy, as ViTacFormer builds them (18 frames at 30 Hz, `padding_value=
"closest"`): each row is [18 absolute, 18 minus a reference row] = 36 values.
- `history(features_T18, t, H)`: frames t-H+1..t (before 0: frame 0), relative to the window's
  first row. `history_init` / `history_update` give the same windows one frame at a time.
- `future(features_T18, t, H, length)`: the prediction target, frames t+1..t+H (past the episode's
  last frame `length - 1`: that frame), relative to the HISTORY window's first row, so target and
  input share one reference. ViTacFormer's own loader differs in two details: its future window
  is frames t..t+H-1 (it includes the current frame) and its relative part is taken from the
  future window's own first row.

Everything is pure JAX, jit- and vmap-able, with `t` and `length` possibly traced; `H` sets
shapes and is static.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from vitacphys_jax.sim import hand as hand_lib
from vitacphys_jax.sim import outcomes

PADS = ("thumb", "index", "middle")
PER_PAD = ("force_n", "row", "col", "area", "var_row", "var_col")
FEATURE_NAMES = tuple(f"{pad}_{name}" for pad in PADS for name in PER_PAD)
N_FEATURES = len(FEATURE_NAMES)  # 18
_R, _C = hand_lib.PAD_ROWS, hand_lib.PAD_COLS


def pad_forces_n(tactile_HW, config: outcomes.OutcomeConfig = outcomes.DEFAULT) -> jax.Array:
    """Calibrated force per pad `(3,)` float32, N: a S + b where the pad reads (S > 0), else 0.
    Their sum is `outcomes.grasp_force_n`."""
    s_P = outcomes.pad_readings(tactile_HW)
    a_P = jnp.asarray(config.calib_a, jnp.float32)
    b_P = jnp.asarray(config.calib_b, jnp.float32)
    return jnp.where(s_P > 0, a_P * s_P + b_P, 0.0)


def frame_features(tactile_HW, config: outcomes.OutcomeConfig = outcomes.DEFAULT) -> jax.Array:
    """The 18 features `(18,)` float32 of one frame's stacked maps `(180, 40)` uint8."""
    tactile_HW = jnp.asarray(tactile_HW)
    if tactile_HW.shape != (len(PADS) * _R, _C):
        raise ValueError(f"tactile_HW has shape {tactile_HW.shape}, expected {(3 * _R, _C)}")
    x_PRC = tactile_HW.reshape(len(PADS), _R, _C).astype(jnp.float32)
    mass_P = jnp.sum(x_PRC, axis=(1, 2))
    loaded_P = mass_P > 0
    safe_P = jnp.where(loaded_P, mass_P, 1.0)
    row_R = (jnp.arange(_R, dtype=jnp.float32) + 0.5) / _R
    col_C = (jnp.arange(_C, dtype=jnp.float32) + 0.5) / _C
    mass_PR = jnp.sum(x_PRC, axis=2)  # marginals
    mass_PC = jnp.sum(x_PRC, axis=1)
    mean_row_P = jnp.sum(mass_PR * row_R[None, :], axis=1) / safe_P
    mean_col_P = jnp.sum(mass_PC * col_C[None, :], axis=1) / safe_P
    var_row_P = jnp.sum(mass_PR * (row_R[None, :] - mean_row_P[:, None]) ** 2, axis=1) / safe_P
    var_col_P = jnp.sum(mass_PC * (col_C[None, :] - mean_col_P[:, None]) ** 2, axis=1) / safe_P
    features_P6 = jnp.stack(
        [
            pad_forces_n(tactile_HW, config),
            jnp.where(loaded_P, mean_row_P, 0.5),
            jnp.where(loaded_P, mean_col_P, 0.5),
            jnp.mean((x_PRC > 0).astype(jnp.float32), axis=(1, 2)),
            jnp.where(loaded_P, var_row_P, 0.0),
            jnp.where(loaded_P, var_col_P, 0.0),
        ],
        axis=-1,
    )
    return features_P6.reshape(N_FEATURES)


def episode_features(tactile_THW, config: outcomes.OutcomeConfig = outcomes.DEFAULT) -> jax.Array:
    """`(T, 18)` float32 features of an episode's maps `(T, 180, 40)` uint8."""
    return jax.vmap(lambda x: frame_features(x, config))(jnp.asarray(tactile_THW))


def _absolute_relative(rows_HF, reference_F) -> jax.Array:
    return jnp.concatenate([rows_HF, rows_HF - reference_F[None, :]], axis=-1)


def history(features_TF, t, H: int) -> jax.Array:
    """`(H, 36)` float32: frames t-H+1..t of `features_TF` `(T, 18)` (indices below 0 read frame
    0), each row [absolute, minus the window's first row]."""
    idx_H = jnp.clip(jnp.asarray(t) - H + 1 + jnp.arange(H), 0, features_TF.shape[0] - 1)
    rows_HF = jnp.asarray(features_TF, jnp.float32)[idx_H]
    return _absolute_relative(rows_HF, rows_HF[0])


def future(features_TF, t, H: int, length, *, history_len: int | None = None) -> jax.Array:
    """`(H, 36)` float32 prediction target: frames t+1..t+H of `features_TF` `(T, 18)` (indices
    past `length - 1`, the episode's last valid frame, read that frame), each row [absolute,
    minus the first row of the history window ending at t], i.e. frame max(t - history_len + 1,
    0); `history_len` defaults to H (the same reference as `history(features_TF, t, H)`)."""
    hist = H if history_len is None else history_len
    features_TF = jnp.asarray(features_TF, jnp.float32)
    last = jnp.minimum(jnp.asarray(length) - 1, features_TF.shape[0] - 1)
    t = jnp.asarray(t)
    idx_H = jnp.clip(t + 1 + jnp.arange(H), 0, last)
    reference_F = features_TF[jnp.maximum(t - hist + 1, 0)]
    return _absolute_relative(features_TF[idx_H], reference_F)


class HistoryState(NamedTuple):
    """The last H frames' features `frames_HF` (H, 18) float32, oldest first, and `count` ()
    int32, frames seen so far (0: the buffer is not filled yet)."""

    frames_HF: jax.Array
    count: jax.Array


def history_init(H: int) -> HistoryState:
    """An empty history of H frames."""
    if not isinstance(H, int) or H < 1:
        raise ValueError(f"H={H!r} must be an int >= 1")
    return HistoryState(jnp.zeros((H, N_FEATURES), jnp.float32), jnp.int32(0))


def history_update(state: HistoryState, features_F) -> tuple[HistoryState, jax.Array]:
    """Take frame t's features `(18,)`; return the state and the window `(H, 36)`, equal to
    `history(features_TF, t, H)` when frames 0..t have been fed in order (the first frame fills
    the whole buffer, as the clamp at 0 does)."""
    features_F = jnp.asarray(features_F, jnp.float32)
    if features_F.shape != (N_FEATURES,):
        raise ValueError(f"features_F has shape {features_F.shape}, expected ({N_FEATURES},)")
    shifted_HF = jnp.concatenate([state.frames_HF[1:], features_F[None, :]], axis=0)
    filled_HF = jnp.broadcast_to(features_F[None, :], state.frames_HF.shape)
    frames_HF = jnp.where(state.count == 0, filled_HF, shifted_HF)
    new_state = HistoryState(frames_HF, state.count + 1)
    return new_state, _absolute_relative(frames_HF, frames_HF[0])
