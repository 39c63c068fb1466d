"""The robot's object set: 40 robot-graspable in-distribution objects and the 12 OOD look-alikes.

The paper selects "40 robot-graspable objects from the ViTacPhys dataset as the ID set" and keeps
six pairs of look-alikes as the OOD set. Here the choice is a fixed rule over a seed's catalogue
(`catalogue.make_catalogue(seed)`), on the objects' true properties (what makes an object
graspable is physics, not its measured label):

1. **Fits the hand.** The pinch width lies in the robot hand's range: at least `MIN_WIDTH_M`
   (narrower objects are a precision grasp, not this hand's pad pinch) and at most what the
   open hand clears with the approach's 18 mm per side (`max_width_m`, from the hand's
   kinematics: the smaller of the thumb's and the index's widest face position).
2. **Within the payload.** The grip a careful operator needs to lift it, `f_need = SAFETY x m
   (g + a) / (2 mu)` (two friction faces, lift acceleration a = 2.5 m/s^2, the operator's least
   margin 1.5), is at most `grip_limit_n`: half the robot thumb's force limit (its torque limit
   over the fingertip lever), so the hand keeps a 2x reserve for slips.
3. **Holdable without crushing.** A deformable object's crushing force, `k crush / 2` (both jaws
   compress), is at least `CRUSH_MARGIN` (1.5) x `f_need`.

The **grasp margin** is `min(grip_limit / f_need, crush force / f_need)` (infinite crush force for
rigid objects). Of the eligible non-OOD objects, 40 are taken: each category's share is the
largest-remainder apportionment of 40 by its number of eligible objects (remainder ties: earlier
category in `catalogue.CATEGORIES`), and within a category the objects of largest margin (ties:
smaller object id). All 12 OOD objects are added whatever their margin (the paper's OOD set is
fixed). For seed 0: 54 of the 60 non-OOD objects are eligible, so 40 + 12 = 52 objects.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vitacphys_jax.sim import catalogue, world
from vitacphys_jax.sim import hand as hand_lib
from vitacphys_jax.sim.objects import ObjectSpec

N_IN_DISTRIBUTION = 40
MIN_WIDTH_M = 0.02  # a pad's width
APPROACH_CLEARANCE_M = 0.018  # the open hand's pads stand this far outside the faces (env.py)
GRAVITY = 9.81
LIFT_ACCEL = 2.5  # m/s^2, the operator's expected lift acceleration (demonstrator.py)
SAFETY = 1.5  # the operator's least safety margin
CRUSH_MARGIN = 1.5
LEVER_M = 0.075  # pad force ~ joint torque / lever (demonstrator.LEVER_M)


def grip_limit_n(spec: hand_lib.HandSpec = hand_lib.ROBOT) -> float:
    """Half the thumb's force limit, N: the largest planned grip that leaves a 2x reserve."""
    return 0.5 * spec.max_torque_thumb / LEVER_M


def max_width_m(face_x_open_3) -> float:
    """Widest object the open hand clears: `face_x_open_3` are the thumb, index and middle face
    positions (m, wrist frame) at the fingers' most open angle."""
    reach = min(abs(float(face_x_open_3[0])), abs(float(face_x_open_3[1])))
    return 2.0 * (reach - APPROACH_CLEARANCE_M)


@dataclasses.dataclass(frozen=True)
class Graspability:
    """The rule's view of one object: needed grip, crushing force (N; inf if rigid), margin."""

    object_id: str
    fits: bool
    f_need_n: float
    f_crush_n: float
    margin: float
    eligible: bool


def graspability(
    spec: ObjectSpec, width_range_m: tuple[float, float], grip_limit: float
) -> Graspability:
    f_need = SAFETY * spec.mass_kg * (GRAVITY + LIFT_ACCEL) / (2.0 * spec.friction)
    f_crush = spec.stiffness_n_per_mm * spec.crush_mm / 2.0 if spec.deformable else math.inf
    lo, hi = width_range_m
    fits = lo <= spec.width_m <= hi
    margin = min(grip_limit / f_need, f_crush / f_need)
    eligible = fits and f_need <= grip_limit and f_crush >= CRUSH_MARGIN * f_need
    return Graspability(spec.object_id, fits, f_need, f_crush, margin, eligible)


def apportion(total: int, counts: dict[str, int]) -> dict[str, int]:
    """Largest-remainder apportionment of `total` seats by `counts` (dict order breaks ties)."""
    n = sum(counts.values())
    if total > n:
        raise ValueError(f"cannot take {total} of {n}")
    quota = {c: total * v / n for c, v in counts.items()}
    seats = {c: math.floor(q) for c, q in quota.items()}
    order = sorted(counts, key=lambda c: (-(quota[c] - seats[c]), list(counts).index(c)))
    for c in order[: total - sum(seats.values())]:
        seats[c] += 1
    return seats


def select(
    specs, width_range_m: tuple[float, float], grip_limit: float, n_id: int = N_IN_DISTRIBUTION
) -> tuple[ObjectSpec, ...]:
    """The robot objects of a catalogue, in catalogue order: `n_id` in-distribution objects by the
    rule of the module docstring, plus every OOD-tagged object.

    Raises:
      ValueError: fewer than `n_id` non-OOD objects are eligible.
    """
    rated = {s.object_id: graspability(s, width_range_m, grip_limit) for s in specs}
    eligible = [s for s in specs if not s.ood_pair and rated[s.object_id].eligible]
    if len(eligible) < n_id:
        raise ValueError(f"only {len(eligible)} robot-graspable non-OOD objects, need {n_id}")
    by_cat = {c: [s for s in eligible if s.category == c] for c in catalogue.CATEGORIES}
    by_cat = {c: v for c, v in by_cat.items() if v}
    seats = apportion(n_id, {c: len(v) for c, v in by_cat.items()})
    chosen = set()
    for c, members in by_cat.items():
        ranked = sorted(members, key=lambda s: (-rated[s.object_id].margin, s.object_id))
        chosen.update(s.object_id for s in ranked[: seats[c]])
    return tuple(s for s in specs if s.object_id in chosen or s.ood_pair)


def robot_objects(seed: int, n_id: int = N_IN_DISTRIBUTION) -> tuple[ObjectSpec, ...]:
    """The robot object set of `seed`'s catalogue, for the robot hand (`hand.ROBOT`)."""
    face_x = world.pinch_table("robot")["face_x"]
    width = (MIN_WIDTH_M, max_width_m(np.asarray(face_x[0])))
    return select(catalogue.make_catalogue(seed), width, grip_limit_n(hand_lib.ROBOT), n_id)
