"""Closed-loop grasping in the simulated lab: a controller drives the robot hand, trials batched.

One trial is a `lax.scan` over 30 Hz frames of the environment (`sim/env.py`: reset, then per
frame `world.SUBSTEPS` physics substeps, the tactile maps, the grasp evaluator); at each frame the
wrist camera renders the scene (`sim/camera.py`, the ray caster the datasets are rendered with, so
the policy sees the frames it was trained on) and the controller maps the observation to the six
hand-joint targets. The wrist follows the environment's script, as on the paper's platform.
Trials are `vmap`ped: objects differ in batched model fields, trials in their keys (placement,
yaw, approach, grasp height, lift; `Lab.reset`) and in what the controller is told (`belief`).
Everything is one jitted program per embodiment, trial length, batch size, controller and
perception.

The controller is any pure `act(variables, state, obs, belief) -> (state, action_6, info)` with
an initial state: `controller.step` for the policy, or, in tests, a replay of recorded actions.

What the controller is told about the object (`belief`, (3,) int32: mass class, stiffness bin,
friction class) comes from an optional perception, a pure `perceive(variables, state, obs) ->
(state, belief_3, info)` with an initial state per trial:
- none (the default): the trial's constant belief, e.g. the ground-truth properties (the
  GT-conditioned evaluation) or zeros for methods that ignore it;
- `PredictorPerception`: the streaming predictor of deployment (`deploy/predictor_stream.py`,
  the paper's Fig. 4C loop), fed each frame's rendered wrist RGB, tactile maps and timestamp;
  its voted (mass class, stiffness bin, friction class) are that frame's belief. Before its
  contact onset the votes are empty (argmax of zeros: 0, 0, 0); the controller's own detector
  (the same detector with the same settings on the same maps) marks those frames "unknown" in
  the property token, so their values never reach the network.
The perception runs before the controller within a frame, so the belief of frame t includes
frame t's prediction, as on the rig (predictor, then policy, in one 30 Hz tick). Under vmap the
predictor's network runs on every frame of every trial (its skip before contact becomes a
select), so it costs the same before contact as after.

What each trial returns: the evaluator's verdict (`outcomes.summary`: outcome code, lifted,
dropped, over_force, held_s, g-bar and its value in newtons; with a perception also its last
frame's info as "perception/<name>") and a few per-frame traces (pad forces, object height,
contact flag, action, the belief the controller received, the perception's info).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax.deploy import predictor_stream
from vitacphys_jax.sim import camera, outcomes, presets, teleop, world
from vitacphys_jax.sim import env as env_lib
from vitacphys_jax.sim.rollout import StaticAxes, episodes_from_specs

Act = Callable[[Any, Any, dict, jax.Array], tuple[Any, jax.Array, dict]]
# perceive(variables, state, obs) -> (state, belief_3 (3,) int32, info {name: array})
Perceive = Callable[[Any, Any, dict], tuple[Any, jax.Array, dict]]
PERCEPTION = "perception/"  # prefix of the perception's traces and summary fields


@dataclasses.dataclass(frozen=True)
class PredictorPerception:
    """The streaming predictor as the loop's perception (hashable, as `compiled` takes it):
    `perceive(variables, state, obs) -> (state, belief_3, info)` with the predictor's variables
    (`inference.load_predictor`'s), a `predictor_stream.StreamState` per trial and obs "rgb"
    (90, 160, 3) uint8, "tactile" (180, 40) uint8, "timestamp" () float32 s.

    belief_3: (3,) int32 voted (mass class, stiffness bin, friction class) (0, 0, 0 before the
    stream's contact onset). info: the voted outputs, the vote count and the stream's contact
    state, () each: "voted_mass_class", "voted_stiffness_bin", "voted_friction_class" int32,
    "voted_stiffness" float32 N/mm (NaN before contact), "n_votes", "contact_index" int32,
    "in_contact" bool.
    predict: `predict(variables, batch)` (`inference.make_predict`); config: the stream's
    (`StreamConfig.from_ontology` of the dataset whose stiffness bins the policy was trained on).
    `init` gives `make_predict`'s predict the stream's feature cache: per trial and frame the
    encoders run on the new frame and flow pair only, and a trial's state keeps per-step
    features instead of the 30-frame and 28-pair rings (about 4 MB of frames and flows per
    trial otherwise).
    """

    predict: predictor_stream.Predict
    config: predictor_stream.StreamConfig
    needs_rgb: ClassVar[bool] = True

    def init(self, text_BLD, text_mask_BL) -> predictor_stream.StreamState:
        """Initial states of B trials from their pre-contact text features `(B, 257, D)` float16
        and masks `(B, 257)` bool (leading axis B on every leaf; `predictor_stream.no_text`
        rows for a model without text)."""
        text_BLD, text_mask_BL = jnp.asarray(text_BLD), jnp.asarray(text_mask_BL)
        if text_BLD.ndim != 3 or text_mask_BL.shape != text_BLD.shape[:2]:
            raise ValueError(
                f"text must be (B, 257, D) and text_mask (B, 257): got {text_BLD.shape}, "
                f"{text_mask_BL.shape}"
            )
        return jax.vmap(lambda t, m: predictor_stream.init(t, m, self.config, self.predict))(
            text_BLD, text_mask_BL
        )

    def __call__(self, variables, state, obs):
        frame = predictor_stream.Frame(obs["rgb"], obs["tactile"], obs["timestamp"])
        state, out = predictor_stream.update(
            variables, state, frame, predict=self.predict, config=self.config
        )
        belief = jnp.stack(
            [out.voted_mass_class, out.voted_stiffness_bin, out.voted_friction_class]
        ).astype(jnp.int32)
        info = {
            "voted_mass_class": out.voted_mass_class,
            "voted_stiffness_bin": out.voted_stiffness_bin,
            "voted_friction_class": out.voted_friction_class,
            "voted_stiffness": out.voted_stiffness,
            "n_votes": out.n_votes,
            "contact_index": out.contact_index,
            "in_contact": out.in_contact,
        }
        return state, belief, info


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """A closed-loop evaluation's fixed shape.

    embodiment: the hand ("robot"). hold_s: the evaluator's required hold (s), which also sets
    the trial length as for the teleoperation episodes (`teleop.trial_frames`); render: whether
    the controller reads the wrist camera (a controller that does not can skip the renderer,
    which dominates the cost on a CPU).
    """

    embodiment: str = teleop.EMBODIMENT
    hold_s: float = 5.0
    render: bool = True

    def __post_init__(self):
        if not self.hold_s > 0:
            raise ValueError(f"LoopConfig: hold_s={self.hold_s} must be > 0")

    @property
    def n_frames(self) -> int:
        return teleop.trial_frames(self.hold_s)

    @property
    def env_config(self) -> env_lib.EnvConfig:
        return env_lib.EnvConfig(outcome=teleop.outcome_config(self.hold_s))


def trial(
    lab: env_lib.Lab,
    layout: camera.SceneLayout | None,
    n_frames: int,
    act: Act,
    mx,
    mats: camera.Materials | None,
    key: jax.Array,
    episode: env_lib.Episode,
    belief: jax.Array,
    act_state: Any,
    act_variables: Any,
    perception_state: Any = None,
    perception_variables: Any = None,
    *,
    perceive: Perceive | None = None,
) -> dict:
    """One closed-loop trial (pure; see the module docstring).

    belief: (3,) int32, the controller's belief on every frame without a perception (ignored
    with one). perceive: the perception (None: the constant belief), with its state of this
    trial and its variables. The observation of frame t (both read it): "proprio" (6,) float32,
    "tactile" (180, 40) uint8, "rgb" (90, 160, 3) uint8 when rendering, "timestamp" () float32
    seconds since the trial's first frame (t / 30).
    The key is split as `rollout.trial` splits it (reset from the first half), so a trial with
    the key of a recorded teleoperation trial starts from the same scene.
    Returns {"summary": outcomes.summary of the final evaluator state (and the perception's
    last info, "perception/<name>"), "frames": per-frame traces with a leading (n_frames,) axis:
    "pad_force", "object_z", "in_contact", "action", "belief" (3,) int32 (what the controller
    received) and "perception/<name>"}.
    """
    k_reset, _ = jax.random.split(key)
    state, _ = lab.reset(mx, k_reset, episode)
    belief = jnp.asarray(belief, jnp.int32)

    def frame(carry, t):
        state, act_state, perception_state = carry
        obs = {
            "proprio": state.obs["proprio"],
            "tactile": state.obs["tactile"],
            "timestamp": t.astype(jnp.float32) / world.FPS,
        }
        if layout is not None:
            obs["rgb"] = camera.render_qpos(layout, mx, state.data.qpos, mats)
        trace = {}
        belief_t = belief
        if perceive is not None:
            perception_state, belief_t, seen = perceive(perception_variables, perception_state, obs)
            belief_t = jnp.asarray(belief_t, jnp.int32)
            trace.update({PERCEPTION + k: v for k, v in seen.items()})
        act_state, action, info = act(act_variables, act_state, obs, belief_t)
        trace.update(
            {
                "pad_force": state.obs["pad_force"],
                "object_z": state.metrics["object_pos"][2],
                "in_contact": info.get("in_contact", jnp.bool_(False)),
                "action": action,
                "belief": belief_t,
            }
        )
        state = lab.step(mx, state, action)
        return (state, act_state, perception_state), trace

    carry = (state, act_state, perception_state)
    (state, _, _), frames = jax.lax.scan(frame, carry, jnp.arange(n_frames, dtype=jnp.int32))
    summary = outcomes.summary(state.info["outcome"], lab.config.outcome)
    # The perception's last frame: its final (voted) estimate of the trial.
    summary.update({k: v[-1] for k, v in frames.items() if k.startswith(PERCEPTION)})
    return {"summary": summary, "frames": frames}


@functools.cache
def compiled(config: LoopConfig, act: Act, perceive: Perceive | None = None):
    """`jit(vmap(trial))` for a loop configuration, controller and perception (all hashable).

    Returns `run(batched_model, StaticAxes(in_axes), mats (B, ...), keys (B,), episodes (B,),
    beliefs (B, 3), act_states (B, ...), act_variables, perception_states (B, ...) = None,
    perception_variables = None)`; act_variables and perception_variables are shared by all
    trials and passed as arguments (never baked into the program as constants).
    Raises ValueError for a perception that reads the wrist camera in a loop without rendering.
    """
    if perceive is not None and getattr(perceive, "needs_rgb", False) and not config.render:
        raise ValueError(f"{type(perceive).__name__} reads the wrist RGB: use render=True")
    lab = env_lib.Lab(config.embodiment, config.env_config)
    layout = camera.layout(config.embodiment) if config.render else None
    one = functools.partial(trial, lab, layout, config.n_frames, act, perceive=perceive)

    @functools.partial(jax.jit, static_argnums=(1,))
    def run(
        mx_b,
        in_axes,
        mats,
        keys,
        episodes,
        beliefs,
        act_states,
        act_variables,
        perception_states=None,
        perception_variables=None,
    ):
        axes = (in_axes.tree, 0 if config.render else None, 0, 0, 0, 0, None, 0, None)
        return jax.vmap(one, in_axes=axes)(
            mx_b,
            mats,
            keys,
            episodes,
            beliefs,
            act_states,
            act_variables,
            perception_states,
            perception_variables,
        )

    return run


def simulate(
    config: LoopConfig,
    act: Act,
    act_state: Any,
    act_variables: Any,
    specs,
    beliefs_B3: np.ndarray,
    keys: jax.Array,
    *,
    perceive: Perceive | None = None,
    perception_states: Any = None,
    perception_variables: Any = None,
) -> dict:
    """Closed-loop trials of objects `specs[i]` with `keys[i]` and beliefs `beliefs_B3[i]`.

    act_state: the controller's initial state of one trial (broadcast to every trial).
    perceive: a perception (e.g. `PredictorPerception`) that replaces the constant beliefs
    (then only their shape is read), with `perception_states`, a (B,)-leading initial state per
    trial (`PredictorPerception.init`), and its `perception_variables` (shared).
    Returns numpy arrays: "summary" {name: (B,)} and "frames" {name: (B, n_frames, ...)}.
    Raises ValueError for a batch above `presets.CPU_BATCH_LIMIT` on the CPU (MJX's batched
    Cholesky deadlocks XLA's CPU backend there) or mismatched lengths.
    """
    b = len(specs)
    if jax.default_backend() == "cpu" and b > presets.CPU_BATCH_LIMIT:
        raise ValueError(
            f"a closed-loop batch of {b} trials on the CPU: above {presets.CPU_BATCH_LIMIT}, "
            "XLA's CPU backend deadlocks in MJX's batched Cholesky; use smaller batches"
        )
    beliefs_B3 = np.asarray(beliefs_B3, np.int32)
    if beliefs_B3.shape != (b, 3) or keys.shape[0] != b:
        raise ValueError(
            f"{b} objects need beliefs (B, 3) and keys (B,): got {beliefs_B3.shape}, {keys.shape}"
        )
    if perceive is not None:
        lead = {np.shape(x)[:1] for x in jax.tree.leaves(perception_states)}
        if lead != {(b,)}:
            raise ValueError(f"perception_states need a leading axis of {b} trials, got {lead}")
    mx = world.mjx_model(config.embodiment)
    mx_b, in_axes = world.batched_model(mx, world.object_model_fields(config.embodiment, specs))
    mats = camera.materials(config.embodiment, specs) if config.render else None
    episodes = episodes_from_specs(list(specs), [teleop.PROTOCOL] * b)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)), act_state)
    run = compiled(config, act, perceive)
    out = run(
        mx_b,
        StaticAxes(in_axes),
        mats,
        keys,
        episodes,
        jnp.asarray(beliefs_B3),
        states,
        act_variables,
        perception_states if perceive is not None else None,
        perception_variables if perceive is not None else None,
    )
    return jax.tree.map(np.asarray, out)
