"""Batched episodes: the simulated person in the lab, one jit over vmapped trials.

`simulate` runs `n_frames` 30 Hz frames per trial and records, per frame, everything the
dataset and the measurements need: tactile maps, the state to render from, hand joints and
actions, pad forces, object and wrist motion, jaw compression and pad separation. Nothing is
rendered here; the generator renders only the frames it keeps (rendering dominates cost).

One compiled function serves every object (objects differ only in batched model fields) and
every protocol (protocols differ only in data), for a given embodiment, batch size and length.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from vitacphys_jax.sim import camera, demonstrator, outcomes, presets, world
from vitacphys_jax.sim import env as env_lib

DEFAULT_ENV = env_lib.EnvConfig()


def episodes_from_specs(specs, protocols) -> env_lib.Episode:
    """Stacked `Episode` of `(B,)` leaves from object specs and protocol names (one per trial)."""
    if len(specs) != len(protocols):
        raise ValueError(f"{len(specs)} objects but {len(protocols)} protocols")
    bad = [p for p in protocols if p not in env_lib.PROTOCOLS]
    if bad:
        raise ValueError(f"protocols {bad} not in {env_lib.PROTOCOLS}")
    return env_lib.Episode(
        half=jnp.asarray(np.array([s.half for s in specs], dtype=np.float32)),
        mass=jnp.asarray(np.array([s.mass_kg for s in specs], dtype=np.float32)),
        friction=jnp.asarray(np.array([s.friction for s in specs], dtype=np.float32)),
        stiffness=jnp.asarray(np.array([s.stiffness_n_per_mm for s in specs], dtype=np.float32)),
        crush_mm=jnp.asarray(np.array([min(s.crush_mm, 1e6) for s in specs], dtype=np.float32)),
        protocol=jnp.asarray(
            np.array([env_lib.PROTOCOLS.index(p) for p in protocols], dtype=np.int32)
        ),
    )


def trial(
    lab: env_lib.Lab,
    mx: mjx.Model,
    key: jax.Array,
    episode: env_lib.Episode,
    n_frames: int,
    belief: env_lib.Episode | None = None,
    operator: demonstrator.OperatorConfig = demonstrator.HUMAN_OPERATOR,
) -> dict:
    """One trial of the simulated operator; per-frame records with a leading `(n_frames,)` axis.

    `episode` is the object as it is (the world and the evaluator use it), `belief` what the
    operator believes it is (default: the same). Frame t holds the observation at t, the action
    taken from it, and the evaluator's verdict after frames 0..t (`outcome/<name>`, the keys of
    `outcomes.summary`).
    """
    belief = episode if belief is None else belief
    k_reset, k_plan = jax.random.split(key)
    state, _ = lab.reset(mx, k_reset, episode)
    person = demonstrator.plan(k_plan, lab, belief, state.script, operator)
    demo = demonstrator.init(state)
    out_cfg = lab.config.outcome

    def frame(carry, _):
        state, demo = carry
        action, demo = demonstrator.act(lab, person, demo, state, operator)
        record = {
            "tactile": state.obs["tactile"],
            "qpos": state.data.qpos.astype(jnp.float32),
            "hand_qpos": state.obs["proprio"].astype(jnp.float32),
            "action": action.astype(jnp.float32),
            "pad_force": state.obs["pad_force"],
            "pad_load": state.obs["pad_load"],
            "object_pos": state.metrics["object_pos"],
            "wrist_pos": state.metrics["wrist_pos"],
            "compression_m": state.metrics["compression_m"],
            "separation_m": state.metrics["separation_m"],
            "t_grasp": state.t_grasp,
            "reward": state.reward,
            "done": state.done,
        }
        verdict = outcomes.summary(state.info["outcome"], out_cfg)
        record.update({f"outcome/{k}": v for k, v in verdict.items()})
        state = lab.step(mx, state, action)
        return (state, demo), record

    _, records = jax.lax.scan(frame, (state, demo), None, length=n_frames)
    records["f_plan"] = jnp.broadcast_to(person.f_plan, (n_frames,))
    return records


@functools.cache
def compiled_trials(
    embodiment: str,
    n_frames: int,
    operator: demonstrator.OperatorConfig = demonstrator.HUMAN_OPERATOR,
    env_config: env_lib.EnvConfig = DEFAULT_ENV,
):
    """`jit(vmap(trial))` for an embodiment, length, operator and environment configuration.

    Returns a function `(batched_model, in_axes, keys (B,), episodes (B,), beliefs (B,)) ->
    records (B, T, ...)`; jax caches one executable per batch size and in_axes structure.
    """
    lab = env_lib.Lab(embodiment, env_config)

    @functools.partial(jax.jit, static_argnums=(1,))
    def run(mx_b, in_axes, keys, episodes, beliefs):
        fn = functools.partial(trial, lab, n_frames=n_frames, operator=operator)
        return jax.vmap(lambda m, k, e, b: fn(m, k, e, belief=b), in_axes=(in_axes.tree, 0, 0, 0))(
            mx_b, keys, episodes, beliefs
        )

    return run


class StaticAxes:
    """Hashable wrapper so an in_axes pytree can be a static jit argument."""

    def __init__(self, tree):
        self.tree = tree
        self._key = tuple(jax.tree_util.tree_leaves(tree, is_leaf=lambda x: x is None))

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, StaticAxes) and self._key == other._key


def simulate(
    embodiment: str,
    specs,
    protocols,
    keys,
    n_frames: int,
    beliefs=None,
    operator: demonstrator.OperatorConfig = demonstrator.HUMAN_OPERATOR,
    env_config: env_lib.EnvConfig = DEFAULT_ENV,
) -> dict:
    """Run trials of `specs[i]` under `protocols[i]` with `keys[i]`; returns numpy records.

    Args:
      specs: B `ObjectSpec`s (repeat an object for several trials). protocols: B names from
        `env.PROTOCOLS`. keys: `(B,)` typed PRNG keys. n_frames: frames per trial.
      beliefs: optional B `ObjectSpec`s the operator believes they are handling (their estimates
        are drawn around these values instead of the true ones), e.g. to provoke a too-weak grip,
        or the measured labels a teleoperator knows. The world and the evaluator see `specs`.
      operator: who acts (`demonstrator.OperatorConfig`; default the person of the human data).
      env_config: the environment's configuration (e.g. the evaluator's hold time).
    Returns:
      dict of `(B, n_frames, ...)` numpy arrays (see `trial`).
    Raises:
      ValueError: B > presets.CPU_BATCH_LIMIT on XLA's CPU backend, where such batches deadlock.
    """
    if jax.default_backend() == "cpu" and len(specs) > presets.CPU_BATCH_LIMIT:
        raise ValueError(
            f"a physics batch of {len(specs)} trials on the CPU: above {presets.CPU_BATCH_LIMIT}, "
            "XLA's CPU backend deadlocks in MJX's batched Cholesky (see "
            "vitacphys_jax.sim.presets.CPU_BATCH_LIMIT); use smaller batches"
        )
    mx = world.mjx_model(embodiment)
    fields = world.object_model_fields(embodiment, specs)
    mx_b, in_axes = world.batched_model(mx, fields)
    episodes = episodes_from_specs(specs, protocols)
    believed = episodes if beliefs is None else episodes_from_specs(beliefs, protocols)
    run = compiled_trials(embodiment, n_frames, operator, env_config)
    out = run(mx_b, StaticAxes(in_axes), keys, episodes, believed)
    return jax.tree_util.tree_map(np.asarray, out)


@functools.cache
def compiled_render(embodiment: str, chunk: int):
    """`jit` of kinematics + wrist-camera rendering for trials' recorded joint positions.

    Returns `run(batched_model, StaticAxes(in_axes), qpos (B, F, nq), materials (B, ...))` ->
    `(B, F, 90, 160, 3)` uint8. Frames are rendered `chunk` at a time (`lax.map`): one at a time
    keeps each frame's working set in cache on a CPU; a GPU wants large chunks.
    """
    lay = camera.layout(embodiment)
    geoms = jnp.asarray(lay.geoms)
    jaws = jnp.asarray(lay.jaw_qpos)

    def poses(mx, qpos):
        d = mjx.make_data(mx).replace(qpos=qpos)
        d = mjx.camlight(mx, mjx.kinematics(mx, d))
        return (
            d.geom_xpos[geoms],
            d.geom_xmat[geoms],
            mx.geom_size[geoms],
            d.cam_xpos[0],
            d.cam_xmat[0],
            qpos[jaws],
        )

    @functools.partial(jax.jit, static_argnums=(1,))
    def run(mx_b, in_axes, qpos_BFq, mats_B):
        B, F = qpos_BFq.shape[:2]
        pose_BF = jax.vmap(jax.vmap(poses, in_axes=(None, 0)), in_axes=(in_axes.tree, 0))(
            mx_b, qpos_BFq
        )
        flat = jax.tree_util.tree_map(lambda x: x.reshape((B * F,) + x.shape[2:]), pose_BF)
        mats = jax.tree_util.tree_map(lambda x: jnp.repeat(x, F, axis=0), mats_B)
        imgs = jax.lax.map(
            lambda a: camera.render(lay, *a[0], a[1]), (flat, mats), batch_size=chunk
        )
        return imgs.reshape(B, F, camera.HEIGHT, camera.WIDTH, 3)

    return run


def render(embodiment: str, specs, qpos_BFq: np.ndarray, chunk: int = 1) -> np.ndarray:
    """Wrist-camera frames `(B, F, 90, 160, 3)` uint8 of trials of `specs` at joint positions
    `qpos_BFq` (as recorded by `simulate`)."""
    mx = world.mjx_model(embodiment)
    mx_b, in_axes = world.batched_model(mx, world.object_model_fields(embodiment, specs))
    mats = camera.materials(embodiment, specs)
    run = compiled_render(embodiment, chunk)
    return np.asarray(run(mx_b, StaticAxes(in_axes), jnp.asarray(qpos_BFq, jnp.float32), mats))
