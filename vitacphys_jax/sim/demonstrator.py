"""The simulated person: a grip-force policy over the lab's `step(state, action)`.

People set grip force from the load they expect and feel and from the friction they sense at
first touch, with a safety margin (Johansson and Westling's grip-load coupling): heavier or more
slippery objects get a firmer grip, softer ones a gentler grip that stays under the force at
which they would be crushed. This person

- plans a steady grip from their own estimate of mass (visual guess, tens of percent off),
  friction (felt at touch, closer), the acceleration the protocol will bring (lifting, or the
  large lateral swings of shaking) and a per-trial safety margin; softer objects are gripped
  more gently and never planned past ~75% of their estimated crush force;
- closes each finger fast, slows down near the expected contact, then regulates each pad's
  normal force to its share of the grip (thumb opposes index and middle together), ramping it
  up over a few frames after touch;
- follows the load felt once the object leaves the table: the grip rises to margin x load /
  (2 mu), still under the crush guard, so an underestimated heavy or slippery object is caught
  late or dropped (drops are kept);
- in the stiffness-measurement pinch, squeezes thumb against index with a slow force ramp.

The policy is pure: `plan(key, lab, episode, script, operator)` draws the person's per-trial
estimates; `act(lab, plan, demo_state, env_state, operator)` returns the six joint targets.
`OperatorConfig` holds who is acting: its defaults are this person's values; the robot's
teleoperator (`teleop.py`) is another instance of the same policy.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from vitacphys_jax.sim import env as env_lib
from vitacphys_jax.sim import world

GRAVITY = 9.81
MAX_PINCH_N = 35.0  # a person's comfortable thumb-finger pinch
LEVER_M = 0.075  # pad force ~ joint torque / lever
SLIP_M = 0.0003  # felt slip per frame (~1 cm/s)
TOUCH_N = 3.0  # most actuator force a closing finger carries into first touch


@dataclasses.dataclass(frozen=True)
class OperatorConfig:
    """Who sets the grip: the defaults are the glove-wearing person of the human dataset.

    Attributes:
      mass_sigma, friction_sigma, stiffness_sigma, width_sigma: log-normal spreads of the
        per-trial estimates around the believed values (a visual guess of mass, friction felt
        at touch, ...).
      safety: range of the per-trial safety margin; shake_safety multiplies it for shaking.
      max_pinch_n: the most thumb force ever planned, N. crush_fraction: the plan stays under
        this fraction of the estimated crushing force.
      f_min: range of the per-trial least planned grip, N.
      force_sigma: log-normal spread of a per-trial error of the force actually applied against
        the force intended (a teleoperator's glove-to-hand mapping); scales the plan, the crush
        guard and the load-following grip. 0: none (and no draw).
      slip_boost, max_boost: grip multiplier per felt slip, and its ceiling.
      creep_m: a slow slide of the object through the fingers, accumulated since the grasp (or
        the last correction), that counts as a slip; 0: not watched (the person, whose trials
        last under 2 s).
    """

    mass_sigma: float = 0.2
    friction_sigma: float = 0.12
    stiffness_sigma: float = 0.3
    width_sigma: float = 0.04
    safety: tuple[float, float] = (1.5, 2.2)
    shake_safety: float = 1.3
    max_pinch_n: float = MAX_PINCH_N
    crush_fraction: float = 0.75
    f_min: tuple[float, float] = (0.6, 1.0)
    force_sigma: float = 0.0
    slip_boost: float = 1.25
    max_boost: float = 2.5
    creep_m: float = 0.0

    def __post_init__(self):
        for name in (
            "mass_sigma",
            "friction_sigma",
            "stiffness_sigma",
            "width_sigma",
            "force_sigma",
        ):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"OperatorConfig: {name}={getattr(self, name)} not in [0, 1]")
        for name in ("safety", "f_min"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(
                    f"OperatorConfig: {name}={getattr(self, name)} must be 0 < lo <= hi"
                )
        if not 0 < self.crush_fraction <= 1.0:
            raise ValueError(f"OperatorConfig: crush_fraction={self.crush_fraction} not in (0, 1]")
        if self.max_pinch_n <= self.f_min[1]:
            raise ValueError(
                f"OperatorConfig: max_pinch_n={self.max_pinch_n} <= f_min {self.f_min}"
            )
        if not 0.0 <= self.creep_m <= 0.05:
            raise ValueError(f"OperatorConfig: creep_m={self.creep_m} not in [0, 0.05] m")
        if self.shake_safety < 1.0 or self.slip_boost < 1.0 or self.max_boost < 1.0:
            raise ValueError("OperatorConfig: shake_safety, slip_boost and max_boost must be >= 1")


HUMAN_OPERATOR = OperatorConfig()


@struct.dataclass
class Plan:
    """A person's intentions for one trial."""

    f_plan: jax.Array  # planned steady grip: thumb force, N (index and middle share it)
    f_cap: jax.Array  # crush guard, N per side
    force_scale: jax.Array  # applied / intended force (the operator's force error)
    safety: jax.Array
    mu_est: jax.Array
    split: jax.Array  # (3,) share of the grip per pad
    engaged: jax.Array  # (3,) bool
    t_close: jax.Array  # frame at which fingers start closing
    v_fast: jax.Array  # rad per frame
    v_slow: jax.Array
    theta_slow: jax.Array  # (3,) where to slow down
    gain_n_per_rad: jax.Array  # (3,) the person's sense of how force follows finger flexion
    ramp_frames: jax.Array
    pinch: jax.Array  # bool: stiffness-measurement pinch instead of a grasp
    pinch_rate: jax.Array  # N per frame
    pinch_max: jax.Array  # N


@struct.dataclass
class DemoState:
    target: jax.Array  # (6,) joint targets
    boost: jax.Array  # grip multiplier raised by felt slips
    rel_z: jax.Array  # object height relative to the wrist at the previous frame
    creep_ref: jax.Array  # relative height at the grasp or at the last creep correction
    t_touch: (
        jax.Array
    )  # first frame the grasp closed (thumb and the opposing side touch); -1 before


def plan(
    key: jax.Array, lab: env_lib.Lab, episode: env_lib.Episode, script: env_lib.Script,
    operator: OperatorConfig = HUMAN_OPERATOR,
) -> Plan:
    """Draw the operator's per-trial estimates (around `episode`'s values, what they believe)
    and intentions."""
    # One key per draw. Partitionable threefry: split(key, 11)[:10] equals split(key, 10), so
    # the force error's key (10) left the person's ten draws as they were.
    k = jax.random.split(key, 11)
    u = lambda i, lo, hi: jax.random.uniform(k[i], (), minval=lo, maxval=hi)
    op = operator
    mass_est = episode.mass * jnp.exp(op.mass_sigma * jax.random.normal(k[0]))
    mu_est = episode.friction * jnp.exp(op.friction_sigma * jax.random.normal(k[1]))
    k_est = episode.stiffness * jnp.exp(op.stiffness_sigma * jax.random.normal(k[2]))
    # People keep a wider margin when they are about to swing an object about.
    safety = u(3, *op.safety) * jnp.where(episode.protocol == env_lib.SHAKING, op.shake_safety, 1.0)
    shaking = episode.protocol == env_lib.SHAKING
    pinch = episode.protocol == env_lib.PINCH
    # Peak acceleration the person expects: a lift start, or the swings of shaking.
    omega = 2.0 * jnp.pi * script.shake_cycles_per_frame * world.FPS
    accel = jnp.where(shaking, script.shake_amp * omega**2, 2.5)
    # Friction must carry weight plus the swings; a swing along the pinch axis also pulls the
    # object off one side, which only squeezing harder than its inertia prevents.
    pinch_axis = jnp.array([jnp.cos(script.yaw), jnp.sin(script.yaw), 0.0])
    along = jnp.abs(jnp.dot(script.shake_dir, pinch_axis)) * jnp.where(shaking, 1.0, 0.0)
    f_need = safety * mass_est * jnp.maximum((GRAVITY + accel) / (2.0 * mu_est), accel * along)
    gentle = jnp.clip((k_est / 2.0) ** 0.1, 0.8, 1.0)
    f_crush_est = k_est * episode.crush_mm / 2.0  # both jaws compress: x_total = 2 F / k
    f_cap = jnp.minimum(op.crush_fraction * f_crush_est, op.max_pinch_n)
    f_min = u(4, *op.f_min)
    f_plan = jnp.clip(f_need * gentle, f_min, f_cap)
    f_plan = jnp.maximum(f_plan, 2.0 * env_lib.F_TOUCH)
    if op.force_sigma > 0:  # static: the person's program has no such draw
        # The hand applies another force than the operator means, the same way all trial long.
        force_scale = jnp.exp(op.force_sigma * jax.random.normal(k[10]))
    else:
        force_scale = jnp.float32(1.0)
    hx_est = episode.half[0] * jnp.exp(op.width_sigma * jax.random.normal(k[5]))
    theta_c = jnp.stack([lab.theta_for_width(hx_est, f) for f in range(3)])
    # The stiffness pinch stays pre-yield: at most 60% of the crush force, up to 12 N.
    pinch_max = jnp.clip(0.6 * episode.stiffness * episode.crush_mm / 2.0, 0.6, 12.0)
    return Plan(
        f_plan=f_plan,
        f_cap=jnp.maximum(f_cap, 2.0 * env_lib.F_TOUCH),
        force_scale=force_scale,
        safety=safety,
        mu_est=mu_est,
        split=jnp.where(pinch, jnp.array([1.0, 1.0, 0.0]), jnp.array([1.0, 0.5, 0.5])),
        engaged=script.engaged,
        t_close=jnp.floor(script.approach_frames * u(6, 0.3, 0.6)),
        v_fast=u(7, 3.0, 4.0) / world.FPS,
        v_slow=u(8, 0.6, 0.9) / world.FPS,
        theta_slow=theta_c - 0.06,
        gain_n_per_rad=_force_gain(lab, k_est),
        ramp_frames=u(9, 1.5, 3.0),
        pinch=pinch,
        pinch_rate=pinch_max / 24.0,
        pinch_max=pinch_max,
    )


def _force_gain(lab: env_lib.Lab, k_est) -> jax.Array:
    """dF/d(target angle) per pad, N/rad: the actuator's compliance in series with one side of
    the object (a jaw of stiffness k), both seen through the finger's lever."""
    kp_3 = jnp.array([lab.spec.kp_thumb, lab.spec.kp_finger, lab.spec.kp_finger])
    k_side = jnp.maximum(k_est, 0.01) * 1000.0  # N/m
    compliance_3 = LEVER_M / kp_3 + 1.0 / (k_side * LEVER_M)
    return 1.0 / compliance_3


def init(state: env_lib.State) -> DemoState:
    return DemoState(
        target=state.data.ctrl[:6],
        t_touch=jnp.int32(-1),
        boost=jnp.float32(1.0),
        rel_z=_rel_z(state),
        creep_ref=_rel_z(state),
    )


def _rel_z(state: env_lib.State):
    return state.metrics["object_pos"][2] - state.metrics["wrist_pos"][2]


def desired_forces(
    plan: Plan, demo: DemoState, state: env_lib.State, scaled: bool = False
) -> jax.Array:
    """Desired normal force per pad `(3,)` at this frame; `scaled` (static) applies the
    operator's force error (the person's program leaves it out)."""
    t = state.t.astype(jnp.float32)
    since = jnp.where(demo.t_touch >= 0, t - demo.t_touch.astype(jnp.float32), 0.0)
    ramp = jnp.clip(since / plan.ramp_frames, 0.0, 1.0)
    load = jnp.sum(state.obs["pad_load"])
    follow = plan.safety * load / (2.0 * plan.mu_est)
    grip = jnp.minimum(jnp.maximum(plan.f_plan * ramp * demo.boost, follow), plan.f_cap)
    # Ramp, then hold at pinch_max: the measurement never squeezes past its pre-yield limit.
    squeeze = jnp.minimum(plan.pinch_rate * since, plan.pinch_max)
    closed = demo.t_touch >= 0
    # Until every engaged pad touches, a touching finger only keeps a light contact.
    grip = jnp.where(closed, jnp.where(plan.pinch, squeeze, grip), 0.0)
    if scaled:
        grip = grip * plan.force_scale
    return jnp.maximum(plan.split * grip, 1.5 * env_lib.F_TOUCH)


def act(
    lab: env_lib.Lab, plan: Plan, demo: DemoState, state: env_lib.State,
    operator: OperatorConfig = HUMAN_OPERATOR,
) -> tuple[jax.Array, DemoState]:
    """Joint targets `(6,)` for this frame and the operator's updated state."""
    force_3 = state.obs["pad_force"]
    touching_3 = force_3 > env_lib.F_TOUCH
    closed = env_lib.grasp_closed(force_3, plan.engaged)
    t_touch = jnp.where((demo.t_touch < 0) & closed, state.t, demo.t_touch)
    # Slip reflex: the object sliding down through the fingers (> 0.3 mm in a frame) is felt at
    # once and answered with a firmer grip, as people do within ~0.1 s.
    rel_z = _rel_z(state)
    slipped = (t_touch >= 0) & (demo.rel_z - rel_z > SLIP_M) & ~plan.pinch
    creep_ref = demo.creep_ref
    if operator.creep_m > 0:  # static: the person's program has no creep watch
        # A teleoperator watching the camera sees a slow slide that no single frame shows (the
        # grip creeping over seconds of holding) and squeezes harder each time it adds up.
        creep_ref = jnp.where((demo.t_touch < 0) & (t_touch >= 0), rel_z, creep_ref)
        crept = (t_touch >= 0) & (creep_ref - rel_z > operator.creep_m) & ~plan.pinch
        slipped = slipped | crept
        creep_ref = jnp.where(crept, rel_z, creep_ref)
    boost = jnp.where(
        slipped, jnp.minimum(demo.boost * operator.slip_boost, operator.max_boost), demo.boost
    )
    demo = demo.replace(t_touch=t_touch, boost=boost, rel_z=rel_z, creep_ref=creep_ref)
    f_des_3 = desired_forces(plan, demo, state, scaled=operator.force_sigma > 0)

    target_3 = demo.target[1:4]
    q_3 = state.obs["proprio"][1:4]
    closing = state.t >= plan.t_close
    near_3 = target_3 >= plan.theta_slow
    speed_3 = jnp.where(near_3, plan.v_slow, plan.v_fast)
    # Near the object a finger leads its own position by at most what ~3 N of actuator force
    # needs, so first touch is gentle whatever the speed.
    kp_3 = jnp.array([lab.spec.kp_thumb, lab.spec.kp_finger, lab.spec.kp_finger])
    lead_3 = jnp.where(near_3, TOUCH_N * LEVER_M / kp_3, 0.08)
    approach_3 = jnp.minimum(target_3 + speed_3, q_3 + lead_3) - target_3
    # Index and middle press on the same face: regulating them apart makes them see-saw (one
    # pushes the object away from the other), so a person moves them together on their summed
    # force, and a finger that has not touched yet keeps creeping in.
    err_3 = f_des_3 - force_3
    pair_err = jnp.where(plan.engaged[2], err_3[1] + err_3[2], 2.0 * err_3[1])
    pair_gain = plan.gain_n_per_rad[1] * jnp.where(plan.engaged[2], 2.0, 1.0)
    reg_thumb = 0.9 * err_3[0] / plan.gain_n_per_rad[0]
    reg_pair = 0.9 * pair_err / pair_gain
    regulate_3 = jnp.clip(jnp.stack([reg_thumb, reg_pair, reg_pair]), -0.04, 0.04)
    pair_touch = touching_3[1] | touching_3[2]
    grasping_3 = jnp.stack([touching_3[0], pair_touch, pair_touch])
    creep_3 = jnp.where(touching_3, 0.0, jnp.clip(approach_3, 0.0, 0.3 * plan.v_slow))
    step_3 = jnp.where(
        grasping_3,
        regulate_3 + creep_3,
        jnp.where(closing, jnp.maximum(approach_3, 0.0), 0.0),
    )
    step_3 = jnp.where(plan.engaged, step_3, 0.0)
    lo, hi = lab.spec.fingers[0].open_range
    target_3 = jnp.clip(target_3 + step_3, lo, hi)
    target = demo.target.at[1:4].set(target_3)
    return target, demo.replace(target=target)
