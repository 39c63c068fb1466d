"""Grasp outcomes as the paper's evaluator judges them, and the steady-state grasp signal g-bar.

A trial is a **clean success** when the object is lifted and held for more than `hold_s`
seconds (the paper: 5 s) without being dropped and, for a deformable object, without being
compressed past its crush limit; an **over-force success** when it is held as long but a
deformable object was compressed past its crush limit `crush_mm` (the paper's "visibly
compressed"); a **failure** when it was dropped or never lifted (or not held long enough).

What the evaluator watches, per 30 Hz frame (all observable, no simulator internals beyond the
object's pose and the jaw compression a camera would see):

- **lifted**: the object has risen more than `lift_m` above its height at the first frame. The
  object's position relative to the wrist at that frame is the hold's reference.
- **dropped**: once lifted, the object has moved more than `slip_m` from that reference
  relative to the wrist (fell out of the hand or slid far through the fingers).
- **held frames**: frames observed from the lift frame on, the lift frame included, while not
  dropped; held seconds = held frames / fps. Success needs held seconds > `hold_s`.
- **compression**: the largest jaw compression (mm, both jaws) seen.

The evaluator **judges** a trial at the first frame at which its outcome is settled: a drop
(failure) or the hold passing `hold_s` (success, clean or over-force by the compression seen
until then). From that frame on the accumulators are frozen, so what happens later in a recorded
trial (which goes on after the judgement) does not change the verdict. A trial never judged is
classified at its last frame: not lifted or not held long enough, a failure.

**Grasp signal.** Per frame, g = sum over thumb, index and middle of S, S = the mean of a pad's
active (nonzero) taxels / 255 (0 when none is active), as in the paper's calibration; in newtons,
F = sum over pads of a S + b where S > 0, else 0 (below the dead band b a pad reads 0). **g-bar**
is the mean of g over the steadiest `gbar_window_s` (3 s, 90 frames) interval within the last
`gbar_search_s` (5 s, 150 frames) observed up to the judgement (for a success: the final part
of the hold): among the candidate intervals of consecutive frames, the one whose g has the
smallest standard deviation (population, ddof 0), the latest of those tied; g-bar in newtons is
the mean of F over the same interval. NaN until a full interval has been observed.

Two forms of one computation: `init` / `update` on one frame at a time (the environment carries
the state and updates it every step, under jit and vmap), and `scan` over a trial's recorded
per-frame arrays (the generator). `classify`, `grasp_signal_bar` and `summary` read either.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from vitacphys_jax.sim import tactile as tactile_lib

OUTCOMES = ("clean", "over_force", "failure")
CLEAN, OVER_FORCE, FAILURE = 0, 1, 2
_TACTILE = tactile_lib.TactileConfig()


@dataclasses.dataclass(frozen=True)
class OutcomeConfig:
    """The evaluator's rules (see the module docstring).

    Attributes:
      hold_s: a success is held for more than this, s (the paper: 5 s).
      fps: frames per second of the observations.
      lift_m: rise above the start height that counts as lifted, m.
      slip_m: movement relative to the wrist after the lift that counts as a drop, m.
      gbar_window_s: length of the g-bar interval, s (the paper: 3 s).
      gbar_search_s: g-bar's interval lies within this last stretch before the judgement, s.
      over_force_score: the score of an over-force success (clean 1, failure 0); the reward is
        the change of the score, so a trial's rewards sum to its final score.
      calib_a, calib_b: per-pad calibration F = a S + b (N), thumb / index / middle.
    """

    hold_s: float = 5.0
    fps: float = 30.0
    lift_m: float = 0.02
    slip_m: float = 0.03
    gbar_window_s: float = 3.0
    gbar_search_s: float = 5.0
    over_force_score: float = 0.5
    calib_a: tuple[float, float, float] = _TACTILE.calib_a
    calib_b: tuple[float, float, float] = _TACTILE.calib_b

    def __post_init__(self):
        if not self.hold_s > 0 or not self.fps > 0:
            raise ValueError(f"OutcomeConfig: hold_s={self.hold_s} and fps={self.fps} must be > 0")
        if not self.lift_m > 0 or not self.slip_m > 0:
            raise ValueError(
                f"OutcomeConfig: lift_m={self.lift_m}, slip_m={self.slip_m} must be > 0"
            )
        if self.window_frames < 2:
            raise ValueError(f"OutcomeConfig: gbar_window_s={self.gbar_window_s} is under 2 frames")
        if self.search_frames < self.window_frames:
            raise ValueError(
                f"OutcomeConfig: gbar_search_s={self.gbar_search_s} shorter than "
                f"gbar_window_s={self.gbar_window_s}"
            )
        if not 0.0 <= self.over_force_score <= 1.0:
            raise ValueError(
                f"OutcomeConfig: over_force_score={self.over_force_score} not in [0, 1]"
            )
        if len(self.calib_a) != 3 or len(self.calib_b) != 3 or min(self.calib_a) <= 0:
            raise ValueError(f"OutcomeConfig: calib_a={self.calib_a}, calib_b={self.calib_b}")

    @property
    def window_frames(self) -> int:
        return round(self.gbar_window_s * self.fps)

    @property
    def search_frames(self) -> int:
        return round(self.gbar_search_s * self.fps)


DEFAULT = OutcomeConfig()


@struct.dataclass
class OutcomeState:
    """Running accumulators of one trial (scalars unless noted; batch by vmap).

    z0: object height at the first frame, m. crush_mm: the object's crush limit (>= 1e6 for
    rigid objects). rel_ref `(3,)`: object minus wrist position at the lift frame, m.
    g_L, force_L `(L,)` float32: grasp signal and calibrated force of the last L =
    `search_frames` frames taken in, oldest first; n_taken: frames taken into them in all (every
    frame up to the judgement), so slot i holds frame n_taken - L + i.
    """

    z0: jax.Array
    crush_mm: jax.Array
    t: jax.Array  # frames seen
    lifted: jax.Array
    dropped: jax.Array
    judged: jax.Array
    held_frames: jax.Array
    max_compression_mm: jax.Array
    rel_ref: jax.Array
    g_L: jax.Array
    force_L: jax.Array
    n_taken: jax.Array


def pad_readings(tactile_HW) -> jax.Array:
    """S per pad `(3,)` float32 from stacked maps `(180, 40)` uint8 (thumb, index, middle):
    mean of the active (> 0) taxels / 255, 0 for a pad with none active."""
    x_PN = jnp.asarray(tactile_HW).reshape(3, -1).astype(jnp.float32)
    count_P = jnp.sum(x_PN > 0, axis=-1)
    total_P = jnp.sum(x_PN, axis=-1)
    return jnp.where(
        count_P > 0, total_P / jnp.maximum(count_P, 1).astype(jnp.float32) / 255.0, 0.0
    )


def grasp_signal(s_3) -> jax.Array:
    """g: the sum of the three pads' S."""
    return jnp.sum(s_3, axis=-1)


def grasp_force_n(s_3, config: OutcomeConfig = DEFAULT) -> jax.Array:
    """Calibrated three-pad force, N: sum of a S + b over pads with S > 0."""
    a_3 = jnp.asarray(config.calib_a, jnp.float32)
    b_3 = jnp.asarray(config.calib_b, jnp.float32)
    return jnp.sum(jnp.where(s_3 > 0, a_3 * s_3 + b_3, 0.0), axis=-1)


def init(object_pos_3, crush_mm, config: OutcomeConfig = DEFAULT) -> OutcomeState:
    """Accumulators before the first frame; `object_pos_3` is the object's position at frame 0."""
    L = config.search_frames
    f32 = jnp.float32
    return OutcomeState(
        z0=jnp.asarray(object_pos_3, f32)[2],
        crush_mm=jnp.asarray(crush_mm, f32),
        t=jnp.int32(0),
        lifted=jnp.bool_(False),
        dropped=jnp.bool_(False),
        judged=jnp.bool_(False),
        held_frames=jnp.int32(0),
        max_compression_mm=f32(0.0),
        rel_ref=jnp.zeros(3, f32),
        g_L=jnp.zeros(L, f32),
        force_L=jnp.zeros(L, f32),
        n_taken=jnp.int32(0),
    )


def _succeeded(lifted, dropped, held_frames, config: OutcomeConfig):
    return lifted & ~dropped & (held_frames.astype(jnp.float32) / config.fps > config.hold_s)


def update(
    state: OutcomeState, object_pos_3, wrist_pos_3, compression_m, tactile_HW,
    config: OutcomeConfig = DEFAULT,
) -> OutcomeState:
    """Feed one frame: object and wrist positions `(3,)` m, jaw compression (m, both jaws) and
    the stacked tactile maps `(180, 40)` uint8. Frozen once judged."""
    f32 = jnp.float32
    live = ~state.judged
    obj = jnp.asarray(object_pos_3, f32)
    rel_3 = obj - jnp.asarray(wrist_pos_3, f32)[:3]
    new_lift = live & ~state.lifted & (obj[2] - state.z0 > config.lift_m)
    rel_ref = jnp.where(new_lift, rel_3, state.rel_ref)
    lifted = state.lifted | new_lift
    slipped = lifted & (jnp.linalg.norm(rel_3 - rel_ref) > config.slip_m)
    dropped = state.dropped | (live & slipped)
    held = jnp.where(live & lifted & ~dropped, state.held_frames + 1, state.held_frames)
    comp_mm = jnp.asarray(compression_m, f32) * 1000.0
    max_comp = jnp.where(
        live, jnp.maximum(state.max_compression_mm, comp_mm), state.max_compression_mm
    )
    s_3 = pad_readings(tactile_HW)
    g_L = jnp.where(live, jnp.concatenate([state.g_L[1:], grasp_signal(s_3)[None]]), state.g_L)
    force_new = grasp_force_n(s_3, config)[None]
    force_L = jnp.where(live, jnp.concatenate([state.force_L[1:], force_new]), state.force_L)
    n_taken = jnp.where(live, state.n_taken + 1, state.n_taken)
    judged = state.judged | dropped | _succeeded(lifted, dropped, held, config)
    return state.replace(
        t=state.t + 1, lifted=lifted, dropped=dropped, judged=judged, held_frames=held,
        max_compression_mm=max_comp, rel_ref=rel_ref, g_L=g_L, force_L=force_L, n_taken=n_taken,
    )


def over_force(state: OutcomeState) -> jax.Array:
    """A deformable object compressed past its crush limit (before the judgement)."""
    return state.max_compression_mm > state.crush_mm


def classify(state: OutcomeState, config: OutcomeConfig = DEFAULT) -> jax.Array:
    """int32 outcome code: `CLEAN`, `OVER_FORCE` or `FAILURE` (`OUTCOMES` index)."""
    success = _succeeded(state.lifted, state.dropped, state.held_frames, config)
    return jnp.where(success, jnp.where(over_force(state), OVER_FORCE, CLEAN), FAILURE).astype(
        jnp.int32
    )


def score(state: OutcomeState, config: OutcomeConfig = DEFAULT) -> jax.Array:
    """1 for a clean success, `over_force_score` for an over-force one, 0 otherwise (float32)."""
    scores_3 = jnp.array([1.0, config.over_force_score, 0.0], jnp.float32)
    return scores_3[classify(state, config)]


def grasp_signal_bar(state: OutcomeState, config: OutcomeConfig = DEFAULT):
    """(g-bar, g-bar in newtons, start of its interval in frames since the first frame), from the
    buffered frames: the steadiest full interval, the latest of ties; (NaN, NaN, -1) before a full
    interval has been observed."""
    L, W = state.g_L.shape[0], config.window_frames
    starts_S = jnp.arange(L - W + 1)
    idx_SW = starts_S[:, None] + jnp.arange(W)[None, :]
    g_SW = state.g_L[idx_SW]
    mean_S = jnp.mean(g_SW, axis=1)
    var_S = jnp.mean((g_SW - mean_S[:, None]) ** 2, axis=1)
    valid_S = starts_S >= L - jnp.minimum(state.n_taken, L)
    key_S = jnp.where(valid_S, var_S, jnp.inf)
    best = (L - W) - jnp.argmin(key_S[::-1])  # argmin takes the first: reversed, the latest
    ok = jnp.any(valid_S)
    gbar = jnp.where(ok, mean_S[best], jnp.nan)
    gbar_n = jnp.where(ok, jnp.mean(state.force_L[idx_SW[best]]), jnp.nan)
    start = jnp.where(ok, state.n_taken - L + best, -1).astype(jnp.int32)
    return gbar, gbar_n, start


def summary(state: OutcomeState, config: OutcomeConfig = DEFAULT) -> dict:
    """Scalars for metrics and dataset attributes."""
    gbar, gbar_n, gbar_start = grasp_signal_bar(state, config)
    return {
        "outcome": classify(state, config),
        "lifted": state.lifted,
        "dropped": state.dropped,
        "over_force": over_force(state),
        "judged": state.judged,
        "held_s": state.held_frames.astype(jnp.float32) / config.fps,
        "max_compression_mm": state.max_compression_mm,
        "gbar": gbar,
        "gbar_n": gbar_n,
        "gbar_start": gbar_start,
        "judged_frame": jnp.where(state.judged, state.n_taken - 1, -1).astype(jnp.int32),
    }


def scan(
    object_pos_T3, wrist_pos_T3, compression_T, tactile_THW, crush_mm,
    config: OutcomeConfig = DEFAULT,
) -> OutcomeState:
    """The accumulators after a recorded trial: `init` on frame 0, then `update` on every frame.

    Args: per-frame arrays of one trial, `(T, 3)` m (wrist: `(T, >= 3)`, the first three are
    its position), `(T,)` m, `(T, 180, 40)` uint8; crush_mm scalar (>= 1e6 for rigid).
    """
    state = init(object_pos_T3[0], crush_mm, config)

    def step(s, frame):
        return update(s, *frame, config=config), None

    frames = (object_pos_T3, wrist_pos_T3[:, :3], compression_T, tactile_THW)
    state, _ = jax.lax.scan(step, state, frames)
    return state
