"""The robot's teleoperator: the paper's expert, driving the `robot` hand in the vertical protocol.

The paper collects robot demonstrations by glove teleoperation of the same pinch-lift, where
"the operator applies stronger grip forces to objects with lower friction coefficients while
avoiding excessive deformation of soft objects". The teleoperator here is the simulated person of
`demonstrator.py` (the same grip-load policy: planned grip ~ mass / friction, a crush guard under
the estimated crushing force, load following and a slip reflex) with another `OperatorConfig`:

- it knows the objects' **measured** labels (mass, stiffness, friction from objects.csv, the
  `beliefs` of `rollout.simulate`) and estimates around them closely (spreads 5-15 % instead of a
  person's 12-30 % visual and haptic guesses); it cannot know more, so the operational stiffness
  (which reads below the jaw spring) is what its crush guard believes;
- it keeps a wider margin (1.6-2.4) and plans at most `robot_objects.grip_limit_n()` (24 N);
- its crush guard stays under 70 % of the believed crushing force;
- the glove maps its intended force to the hand's with a per-trial error (log-normal, sigma 0.2):
  sometimes firmer than meant (a soft object crushed, an over-force success), sometimes weaker
  (a heavy slippery object slides or falls). Outcomes are counted, never forced;
- it watches the object in the camera during the long hold: a slide of 4 mm through the
  fingers since the grasp (or since the last correction) is answered like a felt slip (x1.25,
  up to x3), which catches the slow creep of a marginal grip.

Per-trial variation comes from the environment (object placement and yaw, approach offset and
duration, grasp height, wrist yaw, hold before the lift, lift height and speed) and the plan
(estimates, margin, least grip, closing speeds, force ramp, force error); every draw has its own
key. After the lift the wrist stays at lift height for the rest of the trial, so a trial of
`trial_frames(hold_s)` frames holds more than `hold_s` after the lift has completed.
"""

from __future__ import annotations

import dataclasses
import math

import jax

from vitacphys_jax.sim import demonstrator, outcomes, robot_objects, rollout
from vitacphys_jax.sim import env as env_lib
from vitacphys_jax.sim.objects import ObjectSpec

EMBODIMENT = "robot"
PROTOCOL = "vertical"
# Frames before the hold can start: onset <= 24 (the generator re-draws later onsets), the grasp
# closing (~3), the pause before the lift (<= 9), the lift itself (<= 10 cm at >= 0.10 m/s: 30).
LEAD_FRAMES = 90

ROBOT_OPERATOR = demonstrator.OperatorConfig(
    mass_sigma=0.05,
    friction_sigma=0.08,
    stiffness_sigma=0.15,
    width_sigma=0.02,
    safety=(1.6, 2.4),
    max_pinch_n=robot_objects.grip_limit_n(),
    crush_fraction=0.7,
    f_min=(0.7, 1.1),
    force_sigma=0.2,
    creep_m=0.004,
    max_boost=3.0,
)


def trial_frames(hold_s: float, fps: float = 30.0) -> int:
    """Frames of a teleoperation trial whose hold may last more than `hold_s` after the lift."""
    return LEAD_FRAMES + math.ceil(hold_s * fps)


def outcome_config(hold_s: float = 5.0) -> outcomes.OutcomeConfig:
    """The evaluator for a required hold: the paper's 3-s g-bar interval within the last 5 s for a
    5-s hold; shorter holds (tests) scale both to 0.6 and 1.0 of the hold."""
    return outcomes.OutcomeConfig(
        hold_s=hold_s, gbar_window_s=min(3.0, 0.6 * hold_s), gbar_search_s=min(5.0, hold_s)
    )


@dataclasses.dataclass(frozen=True)
class TeleopConfig:
    """A teleoperation session: the operator, the required hold (s) and the trial length."""

    operator: demonstrator.OperatorConfig = ROBOT_OPERATOR
    hold_s: float = 5.0

    def __post_init__(self):
        if not self.hold_s > 0:
            raise ValueError(f"TeleopConfig: hold_s={self.hold_s} must be > 0")

    @property
    def n_frames(self) -> int:
        return trial_frames(self.hold_s)

    @property
    def env_config(self) -> env_lib.EnvConfig:
        return env_lib.EnvConfig(outcome=outcome_config(self.hold_s))


def measured_beliefs(specs, rows) -> tuple[ObjectSpec, ...]:
    """What the operator believes: each spec with its measured mass, stiffness and friction.

    Args:
      specs: B `ObjectSpec`s. rows: the matching objects.csv rows (dicts with `object_id`,
        `mass_g_mean`, `stiffness_n_per_mm_mean`, `friction_mean`), any order, a superset.
    """
    by_id = {r["object_id"]: r for r in rows}
    out = []
    for s in specs:
        r = by_id[s.object_id]
        out.append(
            dataclasses.replace(
                s,
                mass_kg=float(r["mass_g_mean"]) / 1000.0,
                stiffness_n_per_mm=float(r["stiffness_n_per_mm_mean"]),
                friction=float(r["friction_mean"]),
            )
        )
    return tuple(out)


def simulate(specs, beliefs, keys: jax.Array, config: TeleopConfig = TeleopConfig()) -> dict:
    """Teleoperated vertical trials of `specs[i]` with `keys[i]` (`(B,)` typed keys), the operator
    believing `beliefs[i]`; numpy records `(B, config.n_frames, ...)` as `rollout.simulate`."""
    return rollout.simulate(
        EMBODIMENT, list(specs), [PROTOCOL] * len(specs), keys, config.n_frames,
        beliefs=list(beliefs), operator=config.operator, env_config=config.env_config,
    )
