"""The lab as an environment: `reset(key)` / `step(state, action)` over a struct `State`.

One step is one 30 Hz frame (`world.SUBSTEPS` physics steps). The action is the six hand joint
targets (radians, `hand.ACTUATED_JOINTS` order); the wrist follows a script held in the state
and is not part of the action, as on the paper's platform where the arm is driven separately.
The same environment runs the simulated person (`demonstrator.py`) now and a learned policy in
closed loop later.

The script is event-driven like a person's: approach the grasp pose, and once every engaged
pad touches the object, hold for a moment, then lift (vertical protocol), lift and shake
laterally (shaking protocol), or stay put (the stiffness-measurement pinch). After the lift the
wrist stays at lift height for as long as the trial runs.

The state carries the grasp evaluator (`outcomes.py`) like a mujoco_playground state: its
accumulators in `info["outcome"]`, updated every step, the verdict so far in `metrics`, `reward`
(the change of the outcome score) and `done` (judged). None of it feeds back into the physics.

All functions are pure and jit/vmap-able; batch over objects by vmapping over a batched model
(`world.batched_model`) and stacked `Episode`s.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from vitacphys_jax.sim import hand as hand_lib
from vitacphys_jax.sim import outcomes as outcomes_lib
from vitacphys_jax.sim import tactile as tactile_lib
from vitacphys_jax.sim import world

PROTOCOLS = ("vertical", "shaking", "pinch")
VERTICAL, SHAKING, PINCH = 0, 1, 2
F_TOUCH = 0.2  # N: a pad counts as touching above this normal force
_DEFAULT_TACTILE = tactile_lib.TactileConfig()


@struct.dataclass
class Episode:
    """What a reset needs to know about the object and the protocol (true values).

    half `(3,)` m (half extents; the height is 2 half[2]), mass kg, friction, stiffness N/mm,
    crush_mm (1e6 for rigid objects), protocol int32 (`PROTOCOLS` index).
    """

    half: jax.Array
    mass: jax.Array
    friction: jax.Array
    stiffness: jax.Array
    crush_mm: jax.Array
    protocol: jax.Array


@struct.dataclass
class Script:
    """The wrist's plan for one trial (world frame, metres, frames)."""

    grasp_pos: jax.Array  # (3,) wrist position at the grasp
    yaw: jax.Array  # wrist yaw, rad
    start_offset: jax.Array  # (3,) start = grasp + offset
    approach_frames: jax.Array
    hold_frames: jax.Array  # after every engaged pad touches
    lift_speed: jax.Array  # m per frame
    lift_height: jax.Array
    shake_amp: jax.Array  # m; 0 for no shaking
    shake_cycles_per_frame: jax.Array
    shake_dir: jax.Array  # (3,) unit, horizontal
    engaged: jax.Array  # (3,) bool: pads that must touch before the script moves on


@struct.dataclass
class State:
    """Environment state, with the fields of a mujoco_playground `State`.

    obs: what a policy may read (tactile maps, hand joints, pad forces). metrics: the
    evaluator's view of this frame (object and wrist motion, compression, and the grasp outcome
    so far: `outcomes.summary` less g-bar). reward float32: the change of the outcome score at
    this step (`outcomes.score`), so a trial's rewards sum to its score. done float32: 1 once the
    evaluator has judged the trial (dropped, or held for the hold time). info: `"outcome"`, the
    evaluator's accumulators (`outcomes.OutcomeState`); `outcomes.summary` of it adds g-bar.
    """

    data: mjx.Data
    t: jax.Array  # frame index
    key: jax.Array
    script: Script
    t_grasp: jax.Array  # first frame at which every engaged pad touched; -1 before
    obs: dict
    metrics: dict
    reward: jax.Array
    done: jax.Array
    info: dict


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Scene randomisation, sensing and the evaluator.

    object_xy_m: half-range of the object's placement; object_yaw_rad: half-range of its yaw.
    outcome: the grasp evaluator's rules; its calibration must be the tactile sensor's.
    """

    object_xy_m: float = 0.02
    object_yaw_rad: float = 0.8
    tactile: tactile_lib.TactileConfig = _DEFAULT_TACTILE
    outcome: outcomes_lib.OutcomeConfig = outcomes_lib.DEFAULT

    def __post_init__(self):
        if not 0 <= self.object_xy_m <= 0.1:
            raise ValueError(f"EnvConfig: object_xy_m={self.object_xy_m} not in [0, 0.1]")
        if not 0 <= self.object_yaw_rad <= 3.2:
            raise ValueError(f"EnvConfig: object_yaw_rad={self.object_yaw_rad} not in [0, 3.2]")
        tac, out = self.tactile, self.outcome
        if (tuple(out.calib_a), tuple(out.calib_b)) != (tuple(tac.calib_a), tuple(tac.calib_b)):
            raise ValueError(
                f"EnvConfig: the evaluator's calibration ({out.calib_a}, {out.calib_b}) is not "
                f"the sensor's ({tac.calib_a}, {tac.calib_b})"
            )


def grasp_closed(pad_force_3, engaged_3):
    """True once the thumb and the opposing side touch: index or middle (they press on the same
    face, so either carries that side), or the index alone when the middle is not engaged."""
    touching = pad_force_3 > F_TOUCH
    opposing = touching[1] | (touching[2] & engaged_3[2])
    return touching[0] & opposing


def _min_jerk(s):
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def wrist_target(script: Script, t, t_grasp) -> jax.Array:
    """Wrist position and yaw targets `(4,)` at frame `t` (float)."""
    pos = script.grasp_pos + script.start_offset * (1.0 - _min_jerk(t / script.approach_frames))
    grasped = t_grasp >= 0
    tau = jnp.where(grasped, t - t_grasp.astype(jnp.float32) - script.hold_frames, 0.0)
    tau = jnp.maximum(tau, 0.0)
    lift = jnp.minimum(tau * script.lift_speed, script.lift_height)
    t_shake = jnp.maximum(tau - script.lift_height / jnp.maximum(script.lift_speed, 1e-6), 0.0)
    phase = 2.0 * jnp.pi * script.shake_cycles_per_frame * t_shake
    envelope = jnp.clip(t_shake * script.shake_cycles_per_frame * 4.0, 0.0, 1.0)
    shake = script.shake_amp * envelope * jnp.sin(phase)
    pos = pos + jnp.array([0.0, 0.0, 1.0]) * lift + script.shake_dir * shake
    return jnp.concatenate([pos, script.yaw[None]])


def _quat_z(yaw):
    return jnp.array([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])


class Lab:
    """The environment for one embodiment. Methods take the (possibly vmapped) model explicitly.

    `bind(model, episode)` returns an object with the mujoco_playground-style `reset(key)` and
    `step(state, action)`.
    """

    def __init__(self, embodiment: str = "human", config: EnvConfig = EnvConfig()):
        self.embodiment = embodiment
        self.config = config
        self.spec = hand_lib.EMBODIMENTS[embodiment]
        self.ix = world.index(embodiment)
        table = world.pinch_table(embodiment)
        self._theta = jnp.asarray(table["theta"])
        self._face_x = jnp.asarray(table["face_x"])
        self._centre_z = jnp.asarray(table["centre_z"])
        self.couplings = jnp.asarray([f.coupling for f in self.spec.fingers[:3]])

    # --- the hand's own kinematics, as a person knows their hand -------------------------------
    def theta_for_width(self, half_width, finger: int):
        """Flexion at which pad `finger` (0 thumb, 1 index, 2 middle) touches a face at
        +-half_width from the wrist axis."""
        x_n = jnp.abs(self._face_x[:, finger])  # decreasing in theta
        return jnp.interp(-half_width, -x_n, self._theta)

    def pad_height(self, theta, finger: int):
        return jnp.interp(theta, self._theta, self._centre_z[:, finger])

    # --- reset / step ---------------------------------------------------------------------------
    def sample_script(self, key, episode: Episode, object_pos, object_yaw) -> tuple[Script, dict]:
        """The trial's wrist plan and hand posture (per-trial variation of a person)."""
        # One key per draw, each used once: two draws from one key are monotone functions of the
        # same bits (normal(k) and uniform(k) included), so they would move in lockstep.
        # Partitionable threefry makes split(key, n)[i] independent of n: a wider split leaves
        # the draws of indices below 13 unchanged.
        k = jax.random.split(key, 15)

        def u(i, lo, hi):
            return jax.random.uniform(k[i], (), minval=lo, maxval=hi)

        def u_where(i, cond, lo_hi_true, lo_hi_false):
            # One draw whose range depends on `cond` (two draws from k[i] would reuse the key).
            lo = jnp.where(cond, lo_hi_true[0], lo_hi_false[0])
            hi = jnp.where(cond, lo_hi_true[1], lo_hi_false[1])
            return u(i, lo, hi)

        hx, hz = episode.half[0], episode.half[2]
        height = 2.0 * hz
        tall = height > 0.12
        frac = u_where(0, tall, (0.55, 0.75), (0.40, 0.60))
        pad_z = jnp.clip(frac * height, 0.021, jnp.maximum(height - 0.008, 0.021))
        theta_c = self.theta_for_width(hx, 0)
        wrist_z = pad_z - 0.5 * (
            self.pad_height(theta_c, 0) + self.pad_height(self.theta_for_width(hx, 1), 1)
        )
        yaw = object_yaw + 0.06 * jax.random.normal(k[1])
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        ex, ey = jnp.array([c, s, 0.0]), jnp.array([-s, c, 0.0])
        grasp = (
            object_pos + ey * 0.004 * jax.random.normal(k[2]) + jnp.array([0.0, 0.0, 1.0]) * wrist_z
        )
        clearance = jnp.maximum(jnp.abs(self._face_x[0, 0]) - hx, 0.004)
        offset = (
            ex * u(3, -0.3, 0.3) * clearance
            + ey * u(4, -0.06, 0.06)
            + jnp.array([0.0, 0.0, 1.0]) * u(5, 0.04, 0.09)
        )
        protocol = episode.protocol
        shaking = protocol == SHAKING
        pinch = protocol == PINCH
        lift_speed = u_where(6, shaking, (0.22, 0.28), (0.10, 0.16)) / world.FPS
        lift_height = jnp.where(pinch, 0.0, u_where(7, shaking, (0.03, 0.04), (0.06, 0.10)))
        # Shake direction: sideways, mostly across the pinch axis (a wrist swing), partly along it.
        beta = u(8, 1.0, 2.14)
        shake_dir = jnp.cos(beta) * ex + jnp.sin(beta) * ey
        script = Script(
            grasp_pos=grasp,
            yaw=yaw,
            start_offset=offset,
            approach_frames=u(9, 6.5, 11.0),
            hold_frames=jnp.where(pinch, 0.0, u(10, 6.0, 9.0)),
            lift_speed=lift_speed,
            lift_height=lift_height,
            shake_amp=jnp.where(shaking, u(11, 0.03, 0.05), 0.0),
            shake_cycles_per_frame=jnp.where(shaking, u(12, 1.8, 2.5), 0.0) / world.FPS,
            shake_dir=shake_dir,
            engaged=jnp.where(pinch, jnp.array([True, True, False]), jnp.array([True, True, True])),
        )
        posture = {"thumb_rot": 0.08 * jax.random.normal(k[13]), "curl": u(14, 0.8, 1.4)}
        return script, posture

    def initial_hand(self, episode: Episode, posture) -> jax.Array:
        """Open-hand joint targets `(6,)`: pads about 18 mm outside the object's faces."""
        hx = episode.half[0]
        open_ = jnp.stack([self.theta_for_width(hx + 0.018, f) for f in range(3)])
        lo = self.spec.fingers[0].open_range[0]
        open_ = jnp.maximum(open_, lo)
        return jnp.concatenate(
            [posture["thumb_rot"][None], open_, jnp.stack([posture["curl"]] * 2)]
        )

    def reset(self, mx: mjx.Model, key: jax.Array, episode: Episode) -> tuple[State, dict]:
        """A fresh trial: object placed on the table, hand open at the approach start.

        Returns (state, posture); `posture` seeds the demonstrator.
        """
        ix = self.ix
        k_place, k_yaw, k_script, k_state = jax.random.split(key, 4)
        xy = jax.random.uniform(k_place, (2,), minval=-1.0, maxval=1.0) * self.config.object_xy_m
        obj_yaw = (
            jax.random.uniform(k_yaw, (), minval=-1.0, maxval=1.0) * self.config.object_yaw_rad
        )
        obj_pos = jnp.array([xy[0], xy[1], episode.half[2] + 2e-4])
        script, posture = self.sample_script(
            k_script, episode, obj_pos * jnp.array([1.0, 1.0, 0.0]), obj_yaw
        )
        hand_q = self.initial_hand(episode, posture)
        start = wrist_target(script, jnp.float32(0.0), jnp.int32(-1))

        d = mjx.make_data(mx)
        qpos = d.qpos
        qpos = qpos.at[ix.object_qpos : ix.object_qpos + 3].set(obj_pos)
        qpos = qpos.at[ix.object_qpos + 3 : ix.object_qpos + 7].set(_quat_z(obj_yaw))
        qpos = qpos.at[jnp.array(ix.wrist_qpos)].set(start)
        qpos = qpos.at[jnp.array(ix.hand_qpos)].set(hand_q)
        for f in range(3):
            qpos = qpos.at[ix.hand_qpos[1 + f] + 1].set(self.couplings[f] * hand_q[1 + f])
        ctrl = jnp.concatenate([hand_q, start])
        d = d.replace(qpos=qpos, ctrl=ctrl)
        # Kinematics suffice: nothing touches at the start, and the first step runs the full
        # forward pass (a second compiled forward here would double the compile time).
        d = mjx.kinematics(mx, d)
        state = State(
            data=d,
            t=jnp.int32(0),
            key=k_state,
            script=script,
            t_grasp=jnp.int32(-1),
            obs={},
            metrics={},
            reward=jnp.float32(0.0),
            done=jnp.float32(0.0),
            info={},
        )
        state = self._observe(mx, state)
        judge = outcomes_lib.init(
            state.metrics["object_pos"], episode.crush_mm, self.config.outcome
        )
        return self._judge(state, judge), posture

    def _judge(self, state: State, judge: outcomes_lib.OutcomeState) -> State:
        """The evaluator takes in the frame just observed; reward, done and outcome metrics."""
        cfg = self.config.outcome
        m = state.metrics
        new = outcomes_lib.update(
            judge, m["object_pos"], m["wrist_pos"], m["compression_m"], state.obs["tactile"], cfg
        )
        verdict = {
            "outcome": outcomes_lib.classify(new, cfg),
            "lifted": new.lifted,
            "dropped": new.dropped,
            "over_force": outcomes_lib.over_force(new),
            "held_s": new.held_frames.astype(jnp.float32) / cfg.fps,
            "max_compression_mm": new.max_compression_mm,
        }
        reward = outcomes_lib.score(new, cfg) - outcomes_lib.score(judge, cfg)
        return state.replace(
            metrics={**m, **verdict},
            reward=reward,
            done=new.judged.astype(jnp.float32),
            info={**state.info, "outcome": new},
        )

    def _observe(self, mx, state: State) -> State:
        ix, d = self.ix, state.data
        key, k_tac = jax.random.split(state.key)
        normal_3, load_3 = tactile_lib.pad_forces(mx, d, ix)
        sdf_3RC = tactile_lib.footprint_sdf(mx, d, ix)
        maps = tactile_lib.stack_pads(
            tactile_lib.pressure_maps(k_tac, normal_3, sdf_3RC, self.config.tactile)
        )
        obj_pos = d.qpos[ix.object_qpos : ix.object_qpos + 3]
        wrist = d.qpos[jnp.array(ix.wrist_qpos)]
        jaw = d.qpos[jnp.array(ix.jaw_qpos)]
        sites = d.site_xpos[jnp.array(ix.pad_sites)]
        pinch_axis = d.geom_xmat[ix.pad_geoms[0]][:, 0]
        obs = {
            "tactile": maps,
            "proprio": d.qpos[jnp.array(ix.hand_qpos)],
            "pad_force": normal_3,
            "pad_load": load_3,
        }
        metrics = {
            "object_pos": obj_pos,
            "wrist_pos": wrist,
            "compression_m": jaw[0] + jaw[1],
            "separation_m": jnp.dot(sites[1] - sites[0], pinch_axis),
            "pad_sites": sites,
        }
        return state.replace(key=key, obs=obs, metrics=metrics)

    def step(self, mx: mjx.Model, state: State, action: jax.Array) -> State:
        """Advance one 30 Hz frame with hand joint targets `action` `(6,)`.

        Within the frame the hand targets move linearly from the previous ones to `action` and
        the wrist follows its script continuously: a target that jumps once per frame would
        jerk the wrist by tens of m/s^2 and shake objects out of the grip.
        """
        t_grasp = jnp.where(
            (state.t_grasp < 0) & grasp_closed(state.obs["pad_force"], state.script.engaged),
            state.t,
            state.t_grasp,
        )
        hand_prev = state.data.ctrl[: hand_lib.N_ACTION]
        t0 = state.t.astype(jnp.float32)

        def substep(d, s):
            frac = (s + 1).astype(jnp.float32) / world.SUBSTEPS
            hand = hand_prev + (action - hand_prev) * frac
            wrist = wrist_target(state.script, t0 + frac, t_grasp)
            d = d.replace(ctrl=jnp.concatenate([hand, wrist]))
            return mjx.step(mx, d), None

        d, _ = jax.lax.scan(substep, state.data, jnp.arange(world.SUBSTEPS))
        new = self._observe(mx, state.replace(data=d, t=state.t + 1, t_grasp=t_grasp))
        return self._judge(new, state.info["outcome"])

    def bind(self, mx: mjx.Model, episode: Episode) -> BoundLab:
        return BoundLab(self, mx, episode)


@dataclasses.dataclass(frozen=True)
class BoundLab:
    """`reset(key)` / `step(state, action)` for one model and episode (mujoco_playground style)."""

    lab: Lab
    model: mjx.Model
    episode: Episode

    def reset(self, key: jax.Array) -> State:
        return self.lab.reset(self.model, key, self.episode)[0]

    def step(self, state: State, action: jax.Array) -> State:
        return self.lab.step(self.model, state, action)
