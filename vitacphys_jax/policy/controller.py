"""The grasping policy's streaming step: one 30 Hz frame in, one hand-joint target out.

This is the deployment loop of the paper's Fig. 4C on the policy side, as a pure pair over an
explicit state, and the code both the simulated closed loop (`closed_loop.py`, vmapped over
thousands of trials) and a real rig run:

    state = init(config, execution)
    state, action_6, info = step(variables, state, obs, belief_3, config=..., execution=...)

Per frame `step`
1. feeds the frame's tactile maps to the streaming contact detector (`vitacphys_jax.contact`,
   the same detector whose offline onset labels the training episodes' `contact_index`), which
   gives the property token's contact indicator c (it stays 1 from the onset on);
2. builds the network's batch of one: wrist RGB, normalised proprioception and, by method, the
   property token indices [c, mass, stiffness bin, friction] (before contact the three
   properties read "unknown", `property_token.indices`) or the tactile history window
   (`tactile_summary.history_update`, normalised like the training windows);
3. predicts an action chunk (`objective.predict`, z = 0) and turns it into this frame's action
   with the execution mode (`ensemble.execution_step`: temporal ensembling or open-loop chunks).

`belief_3` is what the policy is told about the object: ground-truth (mass class, stiffness bin,
friction class) for the GT-conditioned evaluation, or the predictor's voted estimates in the
predictor-in-the-loop one (any values before contact are ignored). In open-loop mode the network
still runs on every frame: under vmap a skipped branch would be computed anyway, and the unused
chunks are discarded by the queue (`info["queried"]` says which frames used theirs).

Variables: {"params", "batch_stats", "normaliser"} of one trained seed (no seed axis).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from vitacphys_jax import contact
from vitacphys_jax.policy import ensemble, objective, property_token, tactile_summary
from vitacphys_jax.policy.config import PolicyConfig

_DEFAULT_EXECUTION = ensemble.ExecutionConfig()
_DEFAULT_CONTACT = contact.ContactConfig()


@struct.dataclass
class ControllerState:
    """What the controller carries between frames.

    execution: the chunk executor's state (`ensemble.EnsembleState` or `QueueState`); onset:
    the streaming contact detector's; tactile: the last H frames' tactile summaries (read by
    method "vitacformer" only, kept for every method so that the state has one structure);
    frame: () int32, frames seen.
    """

    execution: Any
    onset: contact.OnsetState
    tactile: tactile_summary.HistoryState
    frame: jax.Array


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """The network's configuration, the execution mode and the contact detector's settings."""

    policy: PolicyConfig
    execution: ensemble.ExecutionConfig = _DEFAULT_EXECUTION
    contact: contact.ContactConfig = _DEFAULT_CONTACT


def init(config: ControllerConfig) -> ControllerState:
    """The state before the first frame of a trial."""
    pc = config.policy
    return ControllerState(
        execution=ensemble.execution_init(config.execution, pc.chunk, pc.action_dim),
        onset=contact.init(config.contact),
        tactile=tactile_summary.history_init(pc.tactile_history),
        frame=jnp.int32(0),
    )


def network_batch(
    normaliser: objective.Normaliser,
    in_contact: jax.Array,
    obs: Mapping[str, jax.Array],
    belief_3: jax.Array,
    window_Hx36: jax.Array | None,
    config: PolicyConfig,
) -> dict[str, jax.Array]:
    """The network's batch of one frame (leading axis 1), as `objective.sample_batch` builds it
    in training (without the action chunk)."""
    batch = {
        "rgb": jnp.asarray(obs["rgb"], jnp.uint8)[None],
        "proprio": objective.normalise_proprio(normaliser, obs["proprio"])[None],
    }
    if config.uses_props:
        b = jnp.asarray(belief_3, jnp.int32)
        batch["props"] = property_token.indices(in_contact[None], b[:1], b[1:2], b[2:3])
    if config.uses_tactile:
        batch["tactile"] = objective.normalise_tactile(normaliser, window_Hx36)[None]
    return batch


def step(
    variables: Mapping[str, Any],
    state: ControllerState,
    obs: Mapping[str, jax.Array],
    belief_3: jax.Array,
    config: ControllerConfig,
) -> tuple[ControllerState, jax.Array, dict[str, jax.Array]]:
    """One frame: (state, action (6,) float32 joint targets in radians, info).

    obs: "rgb" (90, 160, 3) uint8, "proprio" (6,) float32 (the hand's joint angles, raw),
    "tactile" (180, 40) uint8 (thumb, index, middle pads stacked). belief_3: (3,) int32 (mass
    class 0..2, stiffness bin 0..9, friction class 0..2). config is static.
    info: "in_contact" () bool, "queried" () bool, "chunk" (k, 6) float32 (raw joint targets).
    """
    pc = config.policy
    onset, in_contact = contact.update(state.onset, obs["tactile"], config.contact)
    # Only the ViTacFormer-style method reads the tactile window; the others keep the history
    # untouched so that the state keeps one structure without paying for it every frame.
    tactile, window = state.tactile, None
    if pc.uses_tactile:
        features = tactile_summary.frame_features(obs["tactile"])
        tactile, window = tactile_summary.history_update(state.tactile, features)
    batch = network_batch(variables["normaliser"], in_contact, obs, belief_3, window, pc)
    chunk_kA = objective.predict(variables["params"], variables["batch_stats"], batch, pc)[0]
    chunk_kA = objective.denormalise_action(variables["normaliser"], chunk_kA)
    execution, action, queried = ensemble.execution_step(
        config.execution, state.execution, chunk_kA
    )
    new = ControllerState(execution=execution, onset=onset, tactile=tactile, frame=state.frame + 1)
    return new, action, {"in_contact": in_contact, "queried": queried, "chunk": chunk_kA}


@dataclasses.dataclass(frozen=True)
class PolicyAct:
    """`step` with its configuration bound, hashable, as `closed_loop` takes a controller:
    `act(variables, state, obs, belief_3) -> (state, action_6, info)`."""

    config: ControllerConfig

    def __call__(self, variables, state, obs, belief_3):
        return step(variables, state, obs, belief_3, self.config)
