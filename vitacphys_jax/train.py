"""Train state, pure train and eval steps, and their jitted, donated, seed-vmapped forms.

Single seed (pure, unjitted): `build_train_step(model_cfg, train_cfg)` gives
`train_step(state, batch) -> (state, metrics)`; `build_eval_step(model_cfg)` gives
`eval_step(state, batch) -> predictions`. Several seeds: every state and batch leaf gains a leading
(S,) axis; `make_train_step` / `make_eval_step` return one jitted function that vmaps the step over
seeds (or unrolls it, on a single device), donates the state, shards seeds over devices
(vitacphys_jax.sharding) and optionally fuses a window gather `gather(dataset, episode_B, t_B) ->
batch` and a `lax.scan` over K steps.

The step's gradient: the forward is split into the predictor's `trunk` and `top`
(vitacphys_jax.predictor). One `jax.vjp` of each gives a backward pass through the trunk, once, and
through the small top, once per task (GradNorm needs the per-task gradients of the unweighted
losses at the last shared layer, which lies in the top). The parameters get the gradient of
sum_i w_i L_i with the task weights held constant. Keys per step: fold_in(state.key, state.step),
so a resumed run replays the same keys.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import traverse_util

from vitacphys_jax import augment, inference, training_loop
from vitacphys_jax.batch_spec import batch_spec
from vitacphys_jax.config import SEED_LOOPS, ModelConfig, TrainConfig
from vitacphys_jax.gradnorm import per_task_grad_norms
from vitacphys_jax.losses import TASKS, task_losses
from vitacphys_jax.normalization import StiffnessNormalizer
from vitacphys_jax.predictor import SHARED_PARAM_PATHS, TOP_PARAM_PATHS, ViTacPhys
from vitacphys_jax.sharding import put_seeds, replicated_sharding, seed_mesh, seed_sharding
from vitacphys_jax.task_weighting import make_weighting

Gather = Callable[[Any, jax.Array, jax.Array], Mapping[str, jax.Array]]


@flax.struct.dataclass
class TrainState:
    """Everything one seed's training carries; a pytree (leaves gain (S,) with several seeds)."""

    params: Any
    batch_stats: Any
    opt_state: Any
    weighting: Any  # task-weighting state (its `.weights` are this step's task weights)
    step: jax.Array  # () int32
    key: jax.Array  # () typed PRNG key
    normalizer: StiffnessNormalizer


def _select(tree: Any, paths: tuple[tuple[str, ...], ...], keep: bool) -> dict:
    flat = traverse_util.flatten_dict(tree)
    picked = {k: v for k, v in flat.items() if any(k[: len(p)] == p for p in paths) == keep}
    return traverse_util.unflatten_dict(picked)


def split_params(params: Any) -> tuple[dict, dict]:
    """(trunk parameters, top parameters) of a ViTacPhys params tree."""
    return _select(params, TOP_PARAM_PATHS, False), _select(params, TOP_PARAM_PATHS, True)


def merge_params(a: Any, b: Any) -> dict:
    """Union of two disjoint params trees (the inverse of `split_params`)."""
    flat = traverse_util.flatten_dict(a)
    flat.update(traverse_util.flatten_dict(b))
    return traverse_util.unflatten_dict(flat)


def shared_params(params: Any) -> dict:
    """The last shared layer (GradNorm's W): the layers whose outputs directly form F_fused."""
    return _select(params, SHARED_PARAM_PATHS, True)


def make_optimizer(train_cfg: TrainConfig, steps_per_epoch: int | None = None):
    """AdamW with decoupled weight decay on kernels (ndim >= 2) only; optional clipping, cosine."""
    lr: Any = train_cfg.learning_rate
    if train_cfg.lr_schedule == "cosine":
        if steps_per_epoch is None:
            raise ValueError("lr_schedule='cosine' needs steps_per_epoch")
        lr = optax.cosine_decay_schedule(lr, train_cfg.epochs * steps_per_epoch)
    tx = optax.adamw(
        lr,
        eps=train_cfg.adam_eps,
        weight_decay=train_cfg.weight_decay,
        mask=lambda p: jax.tree.map(lambda x: x.ndim >= 2, p),
    )
    if train_cfg.grad_clip_norm is not None:
        tx = optax.chain(optax.clip_by_global_norm(train_cfg.grad_clip_norm), tx)
    return tx


def init_train_state(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    key: jax.Array,
    normalizer: StiffnessNormalizer,
    steps_per_epoch: int | None = None,
) -> TrainState:
    """One seed's initial state (pure; jit it, or use `init_train_states`)."""
    model = ViTacPhys(model_cfg)
    init_key, state_key = jax.random.split(key)
    spec = batch_spec(model_cfg, 1)
    example = {k: jnp.ones(s.shape, s.dtype) for k, s in spec.items()}
    variables = model.init(init_key, example, train=False)
    params = variables["params"]
    tx = make_optimizer(train_cfg, steps_per_epoch)
    weighting = make_weighting(train_cfg, len(TASKS), steps_per_epoch)
    return TrainState(
        params=params,
        batch_stats=variables.get("batch_stats", {}),
        opt_state=tx.init(params),
        weighting=weighting.init(),
        step=jnp.zeros((), jnp.int32),
        key=state_key,
        normalizer=StiffnessNormalizer(
            jnp.asarray(normalizer.mu, jnp.float32), jnp.asarray(normalizer.sigma, jnp.float32)
        ),
    )


@functools.lru_cache(maxsize=16)
def _jitted_init(model_cfg, train_cfg, steps_per_epoch):
    return jax.jit(
        functools.partial(init_train_state, model_cfg, train_cfg, steps_per_epoch=steps_per_epoch)
    )


def init_train_states(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    keys: jax.Array,
    normalizers: StiffnessNormalizer,
    steps_per_epoch: int | None = None,
    devices: list[jax.Device] | None = None,
    init_device: jax.Device | None = None,
) -> TrainState:
    """Initial states of S seeds: keys (S,) typed keys, normalisers with (S,) fields.

    Seed i's state is exactly `init_train_state(..., keys[i], normalizer i)`: one compiled
    single-seed initialisation runs S times (initialisation is cheap to run but expensive to
    compile, mostly for the random initialisers), then the states are stacked and sharded over
    the "seed" mesh of `devices` (default: all) when there are several. `init_device` is where
    the initialisation runs (default: the default device); see `preferred_init_device`.
    """
    num_seeds = keys.shape[0]
    init = _jitted_init(model_cfg, train_cfg, steps_per_epoch)
    if init_device is not None:
        keys, normalizers = jax.device_put((keys, normalizers), init_device)
    # The non-partitionable threefry draws from the same distributions and compiles about twice
    # as fast on CPU (the random initialisers dominate the compile); each seed's initialisation
    # runs on one device, so partitionable bits would buy nothing here.
    with jax.threefry_partitionable(False):
        states = [
            init(keys[i], StiffnessNormalizer(normalizers.mu[i], normalizers.sigma[i]))
            for i in range(num_seeds)
        ]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
    return put_seeds(stacked, seed_mesh(num_seeds, devices))


def preferred_init_device() -> jax.Device | None:
    """The CPU when the default backend is an accelerator (and a CPU backend exists), else None.

    XLA compiles the paper preset's initialisers faster for the host than for a GPU (S = 3 on
    one H100 host with 16 cores: 20.8 s on the CPU, transfer included, against 49.4 s on the
    GPU; BENCHMARKS.md), and running them is cheap either way.
    """
    if jax.default_backend() == "cpu":
        return None
    try:
        return jax.devices("cpu")[0]
    except RuntimeError:
        return None


class StepGradients(flax.struct.PyTreeNode):
    """What a step's gradient phase hands to its update phase (one seed's, or (S,)-stacked)."""

    grads: Any  # the parameter gradient of sum_i w_i L_i, shaped like params
    batch_stats: Any  # the batch statistics after this step's forward
    weighting: Any  # the task-weighting state after this step
    metrics: dict


def build_train_phases(
    model_cfg: ModelConfig, train_cfg: TrainConfig, steps_per_epoch: int | None = None
) -> tuple[
    Callable[[TrainState, Mapping[str, jax.Array]], StepGradients],
    Callable[[TrainState, StepGradients], tuple[TrainState, dict]],
]:
    """The single-seed train step in two pure phases: `gradients(state, batch) -> StepGradients`
    (forward, backward, task weighting) and `update(state, step_gradients) -> (state, metrics)`
    (the optimiser). `build_train_step` composes them; the unrolled seed loop runs the first per
    seed and the second, elementwise, vmapped over the stacked state (see `_unrolled_train_step`).
    """
    model = ViTacPhys(model_cfg)
    tx = make_optimizer(train_cfg, steps_per_epoch)
    weighting = make_weighting(train_cfg, len(TASKS), steps_per_epoch)
    per_task = train_cfg.task_weighting == "gradnorm"
    num_tasks = len(TASKS)

    augmenting = train_cfg.rgb_augment != "none"

    def gradients(state: TrainState, batch: Mapping[str, jax.Array]) -> StepGradients:
        step_key = jax.random.fold_in(state.key, state.step)
        # The top's dropout keeps the step key itself when nothing else draws, so that runs
        # without augmentation or trunk dropout repeat the numbers they gave before these existed.
        if augmenting or model_cfg.trunk_dropout:
            step_key, augment_key, trunk_key = jax.random.split(step_key, 3)
        if augmenting:
            batch = augment.augment_batch(augment_key, batch, train_cfg.rgb_augment)
        trunk_rngs = {"dropout": trunk_key} if model_cfg.trunk_dropout else {}
        trunk_params, top_params = split_params(state.params)

        def trunk_fn(p):
            (features, _), mutated = model.apply(
                {"params": p, "batch_stats": state.batch_stats},
                batch,
                True,
                method=ViTacPhys.trunk,
                mutable=["batch_stats"],
                rngs=trunk_rngs,
            )
            return features, mutated.get("batch_stats", {})

        def top_fn(p, features):
            text_mask = batch["text_mask"] if model_cfg.uses_text else None
            outputs, aux = model.apply(
                {"params": p},
                features,
                text_mask,
                True,
                method=ViTacPhys.top,
                rngs={"dropout": step_key},
            )
            return task_losses(outputs, aux, batch, state.normalizer, model_cfg)

        features, trunk_vjp, batch_stats = jax.vjp(trunk_fn, trunk_params, has_aux=True)
        losses_T, top_vjp = jax.vjp(top_fn, top_params, features)
        weights_T = jax.lax.stop_gradient(state.weighting.weights)
        metrics = {}
        if per_task:
            g_top_T, g_feat_T = jax.vmap(top_vjp)(jnp.eye(num_tasks, dtype=losses_T.dtype))

            def weigh(g):
                return jnp.tensordot(weights_T, g.astype(jnp.float32), axes=1).astype(g.dtype)

            g_top, g_feat = jax.tree.map(weigh, g_top_T), jax.tree.map(weigh, g_feat_T)
            task_grads = shared_params(g_top_T)
            shared_norms = per_task_grad_norms(task_grads, num_tasks)
            for i, task in enumerate(TASKS):
                metrics[f"shared_grad_norm/{task}"] = shared_norms[i]
        else:
            g_top, g_feat = top_vjp(weights_T)
            task_grads = None
        (g_trunk,) = trunk_vjp(g_feat)
        grads = merge_params(g_trunk, g_top)
        _, weighting_state = weighting.update(
            state.weighting, task_grads=task_grads, task_losses=losses_T
        )
        metrics.update(
            {
                "step": state.step,
                "loss": jnp.dot(weights_T, losses_T),
                "grad_norm": optax.tree.norm(grads),
            }
        )
        for i, task in enumerate(TASKS):
            metrics[f"loss/{task}"] = losses_T[i]
            metrics[f"weight/{task}"] = weights_T[i]
        return StepGradients(grads, batch_stats, weighting_state, metrics)

    def update(state: TrainState, g: StepGradients) -> tuple[TrainState, dict]:
        updates, opt_state = tx.update(g.grads, state.opt_state, state.params)
        new_state = state.replace(
            params=optax.apply_updates(state.params, updates),
            batch_stats=g.batch_stats,
            opt_state=opt_state,
            weighting=g.weighting,
            step=state.step + 1,
        )
        return new_state, g.metrics

    return gradients, update


def build_train_step(
    model_cfg: ModelConfig, train_cfg: TrainConfig, steps_per_epoch: int | None = None
) -> Callable[[TrainState, Mapping[str, jax.Array]], tuple[TrainState, dict]]:
    """Pure single-seed `train_step(state, batch) -> (state, metrics)`.

    metrics: "step" (the step these losses belong to), "loss" (sum_i w_i L_i), "loss/<task>",
    "weight/<task>" (weights used), "grad_norm" (global norm of the parameter gradient) and, with
    GradNorm, "shared_grad_norm/<task>" (||grad L_i|| at the last shared layer).
    """
    return _composed(*build_train_phases(model_cfg, train_cfg, steps_per_epoch))


def _composed(gradients: Callable, update: Callable) -> Callable:
    """The whole single-seed step `(state, batch) -> (state, metrics)` from its two phases."""

    def train_step(state: TrainState, batch: Mapping[str, jax.Array]):
        return update(state, gradients(state, batch))

    return train_step


def build_eval_step(
    model_cfg: ModelConfig,
) -> Callable[[TrainState, Mapping[str, jax.Array]], dict]:
    """Pure single-seed `eval_step(state, batch) -> predictions`: the state's model through
    `vitacphys_jax.inference.make_predict` (predictions as documented there).

    predictions: "mass_class", "friction_class" (B,) int32 (ordinal: the paper's cutpoint rule;
    ce: argmax), "mass_probs", "friction_probs" (B, 3), "stiffness" (B,) in N/mm,
    "stiffness_normalized" (B,).
    """
    predict = inference.make_predict(model_cfg)

    def eval_step(state: TrainState, batch: Mapping[str, jax.Array]) -> dict:
        variables = {
            "params": state.params,
            "batch_stats": state.batch_stats,
            "normalizer": state.normalizer,
        }
        return predict(variables, batch)

    return eval_step


def _with_inputs(step: Callable, gather: Gather | None, num_steps: int, carries_state: bool):
    """Per-seed function of (state, batch) or (state, dataset, episode, t), optionally scanned."""
    if gather is None:
        one = step
    else:

        def one(state, dataset, episode_B, t_B):
            return step(state, gather(dataset, episode_B, t_B))

    if num_steps == 1:
        return one
    if not carries_state:
        raise ValueError("num_steps > 1 is for training steps only")

    def scanned(state, *inputs):
        # inputs: a batch with leaves (K, B, ...) or (dataset, episode (K, B), t (K, B)).
        if gather is None:
            return jax.lax.scan(one, state, inputs[0])
        dataset, episode_KxB, t_KxB = inputs
        return jax.lax.scan(lambda s, et: one(s, dataset, *et), state, (episode_KxB, t_KxB))

    return scanned


def resolve_seed_loop(seed_loop: str, mesh) -> str:
    """ "vmap", "unroll" or "serial" for a mesh: "auto" unrolls on a single device, else vmaps.

    vmap turns convolutions with per-seed kernels into grouped convolutions, which both backends
    run well below the speed of S plain ones. Unrolled (S plain copies of the step in one
    program; for training, S copies of its gradient phase and one vmapped optimiser update, see
    `_unrolled_train_step`), the 3-seed step ran 1.75x faster than vmapped on 2 CPU cores (cpu
    preset) and 1.37x faster on one GPU (paper preset, bf16), for about twice the compile time
    (BENCHMARKS.md).
    Across several devices the vmap is the form that shards (one seed per device is then a plain
    convolution). A lax.map over seeds is no alternative: on CPU it ran about 12x slower.
    "serial" issues per step S calls of one single-seed gradient program and one call of the
    vmapped optimiser update (training; see `_serial_train_step`), or S calls of one single-seed
    program (evaluation); compiled once for all seeds, one device only. It needs the least
    memory (paper preset, S = 3, one H100: 6.1 GiB against 12.8 unrolled) but ran 42% slower
    per seed-window than S = 1 there, where the unrolled step ran 5% faster: on the GPU each
    single-seed call costs the host more time to launch than the GPU spends on it (BENCHMARKS.md).
    """
    if seed_loop not in SEED_LOOPS:
        raise ValueError(f"seed_loop must be one of {SEED_LOOPS}, got {seed_loop!r}")
    if seed_loop == "auto":
        return "unroll" if mesh.devices.size == 1 else "vmap"
    if seed_loop in ("unroll", "serial") and mesh.devices.size > 1:
        raise ValueError(f"seed_loop={seed_loop!r} runs on one device; pass devices=[one device]")
    return seed_loop


def _of_seed(args: tuple, in_axes: tuple, i) -> list:
    """Seed i's slice of every argument with a seed axis (in_axes 0); the others as they are.
    Used inside traced functions (the unrolled loops, the serial loop's program), where a traced
    `i` makes each slice a dynamic slice."""
    return [a if ax is None else jax.tree.map(lambda x: x[i], a) for a, ax in zip(args, in_axes)]


def _stack(outs: list) -> Any:
    """Per-seed outputs stacked on a new leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *outs)


def _input_axes(gather: Gather | None) -> tuple:
    """Seed axes of a step's inputs after the state: a batch (0), or (dataset (shared), episode,
    t)."""
    return (0,) if gather is None else (None, 0, 0)


def _stacked_update(update: Callable) -> Callable:
    """`update` of the stacked state from S per-seed gradient phases, vmapped over the seeds
    (the optimiser is elementwise, so vmap costs nothing there, and the donated state is written
    in place)."""

    def update_all(states, *phases):
        return jax.vmap(update)(states, _stack(phases))

    return update_all


def _one_seed_program(fn: Callable, in_axes: tuple, mesh, stepped: bool = False) -> Callable:
    """jit of `fn(seed i's slice of the stacked state, *seed i's inputs)` as
    `program(states, i, *inputs)`, or `program(states, i, k, *inputs)` (stepped) for step k of
    inputs laid out (S, K, ...).

    The inputs go in whole and are indexed inside the program, as the state is: slicing them on
    the host instead costs a dispatch per input leaf and seed (the paper preset's 3-seed serial
    step on one H200 spent 29 ms of its 162 there; BENCHMARKS.md). The indices are arguments, so
    one compilation serves every seed and step. Nothing is donated: the program only reads.
    in_axes: per input, 0 (a seed axis) or None (shared).
    """
    seeds, replicated = seed_sharding(mesh), replicated_sharding(mesh)

    def index(tree, j):
        return jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, j, keepdims=False), tree)

    def one_seed(states, i, *rest):
        k, inputs = (rest[0], rest[1:]) if stepped else (None, rest)
        per_seed = _of_seed(inputs, in_axes, i)
        if stepped:
            per_seed = _of_seed(per_seed, in_axes, k)
        return fn(index(states, i), *per_seed)

    input_shardings = tuple(replicated if ax is None else seeds for ax in in_axes)
    return jax.jit(
        one_seed,
        in_shardings=(seeds, replicated) + (replicated,) * int(stepped) + input_shardings,
        out_shardings=replicated,
    )


def _serial_over_seeds(fn: Callable, num_seeds: int, in_axes: tuple, mesh):
    """`fn` (not updating the state: evaluation) over a leading seed axis as S calls of one
    jitted single-seed program. in_axes: of the inputs after the state (0: indexed per seed
    inside the program, None: shared). Outputs are stacked to (S, ...); the program is
    `.one_seed`."""
    program = _one_seed_program(fn, in_axes, mesh)

    def over_seeds(states, *inputs):
        return _stack([program(states, np.int32(i), *inputs) for i in range(num_seeds)])

    over_seeds.one_seed = program
    return over_seeds


def _serial_train_step(
    gradients: Callable, update: Callable, num_seeds: int, gather: Gather | None, num_steps: int
) -> Callable:
    """The training step over a leading seed axis as S calls of one single-seed gradient program
    and one call of the vmapped update of the stacked, donated state (the unrolled loop's two
    phases, `_unrolled_train_step`, as separate programs); K > 1 steps are K such rounds.

    Returns `build(mesh) -> step`; the step carries the programs as `.one_seed` (the gradient
    phase, one compilation for every seed; `one_seed(states, i, *inputs)`, or `one_seed(states,
    i, k, *inputs)` when K > 1) and `.update`. Why not one single-seed program that writes its
    seed's slice back into the donated stack: XLA then copies every leaf of the stacked state
    before the write, in each of the S calls (the paper preset's 3-seed program compiled for the
    CPU: 2.6 GB per call, 1.3 times the 1.9 GB state; BENCHMARKS.md); the vmapped update writes
    in place.
    """
    seed_gradients = _with_inputs(gradients, gather, 1, carries_state=False)
    in_axes = _input_axes(gather)

    def build(mesh):
        gradient_program = _one_seed_program(seed_gradients, in_axes, mesh, num_steps > 1)
        seeds = seed_sharding(mesh)
        # The S phases go in as separate buffers and are stacked inside the program, where the
        # stack fuses into the update's elementwise loops instead of being written out.
        update_program = jax.jit(_stacked_update(update), donate_argnums=(0,), out_shardings=seeds)

        def one_step(states, inputs, *k):  # k: () or (step index,) for inputs (S, K, ...)
            phases = [
                gradient_program(states, np.int32(i), *k, *inputs) for i in range(num_seeds)
            ]
            return update_program(states, *phases)

        def step(states, *inputs):
            if num_steps == 1:
                return one_step(states, inputs)
            metrics = []
            for k in range(num_steps):
                states, m = one_step(states, inputs, np.int32(k))
                metrics.append(m)
            return states, jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *metrics)

        step.one_seed, step.update = gradient_program, update_program
        return step

    return build


def _unrolled_train_step(
    gradients: Callable, update: Callable, num_seeds: int, gather: Gather | None, num_steps: int
) -> Callable:
    """The training step over a leading seed axis as S copies of the gradient phase followed by
    one update of the stacked state, vmapped (the optimiser is elementwise, so vmap costs nothing
    there); K > 1 scans this S-seed step.

    Why not S copies of the whole step, stacked, as the eval step's unrolled loop does: with the
    state donated, XLA then copies every state leaf before overwriting it, an extra pass over all
    seeds' parameters and optimiser state per step (1.9 GB, the whole state, in the paper
    preset's S = 3 step compiled for the CPU; nothing in the S = 1 or vmapped steps;
    BENCHMARKS.md); the vmapped update writes the donated buffers in place, as the single-seed
    step does.
    """
    seed_gradients = _with_inputs(gradients, gather, 1, carries_state=False)
    in_axes = _input_axes(gather)
    update_all = _stacked_update(update)

    def one_step(states, *inputs):
        per_seed = [
            seed_gradients(*_of_seed((states, *inputs), (0, *in_axes), i))
            for i in range(num_seeds)
        ]
        return update_all(states, *per_seed)

    if num_steps == 1:
        return one_step

    def swap(tree):  # (S, K, ...) <-> (K, S, ...)
        return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), tree)

    def scanned(states, *inputs):
        if gather is None:
            states, metrics = jax.lax.scan(one_step, states, swap(inputs[0]))
        else:
            dataset, episode, t = inputs
            states, metrics = jax.lax.scan(
                lambda s, et: one_step(s, dataset, *et), states, swap((episode, t))
            )
        return states, swap(metrics)

    return scanned


def _jit_over_seeds(
    fn: Callable,
    num_seeds: int,
    gather: Gather | None,
    donate: bool,
    devices,
    seed_loop: str = "auto",
    unrolled: Callable | None = None,
    serial: Callable | None = None,
):
    """jit of `fn` over a leading seed axis: vmapped, unrolled into S copies of the step, or
    (serial) one single-seed program called S times; donate=True for training steps.
    `unrolled`: the whole S-seed function to use for the unrolled loop instead of S stacked
    copies of `fn`; `serial`: `build(mesh)` of the serial loop's step (training)."""
    mesh = seed_mesh(num_seeds, None if devices is None else list(devices))
    seeds, replicated = seed_sharding(mesh), replicated_sharding(mesh)
    in_axes = (0, *_input_axes(gather))
    loop = resolve_seed_loop(seed_loop, mesh)
    if loop == "serial":
        if serial is not None:
            return serial(mesh)
        if donate:
            raise ValueError("a state-updating serial loop needs its two-phase `serial` builder")
        return _serial_over_seeds(fn, num_seeds, in_axes[1:], mesh)
    if loop == "vmap":
        over_seeds = jax.vmap(fn, in_axes=in_axes)
    elif unrolled is not None:
        over_seeds = unrolled
    else:

        def over_seeds(*args):
            return _stack([fn(*_of_seed(args, in_axes, i)) for i in range(num_seeds)])

    return jax.jit(
        over_seeds,
        donate_argnums=(0,) if donate else (),
        in_shardings=(seeds, seeds) if gather is None else (seeds, replicated, seeds, seeds),
        out_shardings=seeds,
    )


def make_train_step(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    *,
    num_seeds: int | None = None,
    steps_per_epoch: int | None = None,
    gather: Gather | None = None,
    num_steps: int = 1,
    devices: tuple[jax.Device, ...] | None = None,
    seed_loop: str = "auto",
):
    """Jitted, state-donating training step over a leading seed axis.

    Without `gather`: `step(state, batch) -> (state, metrics)` with batch leaves (S, B, ...)
    ((S, K, B, ...) for num_steps=K > 1). With `gather`: `step(state, dataset, episode, t)`, where
    `dataset` is a pytree of device arrays shared by all seeds and episode, t are int32 (S, B)
    ((S, K, B)). Metrics have leaves (S,) ((S, K): one entry per step, so a NaN can be located).
    num_seeds (default train_cfg.num_seeds) and devices (default: all) fix the sharding of the
    seed axis. seed_loop: "vmap" (one batched step), "unroll" (S copies of the step, one device
    only), "serial" (S calls of a single-seed program per step, one device only) or "auto"
    (unroll on a single device, where it is faster; see `resolve_seed_loop`);
    the results agree to rounding. Calls with the same arguments return the same function, so
    nothing recompiles.
    """
    if not isinstance(num_steps, int) or num_steps < 1:
        raise ValueError(f"num_steps must be a positive int, got {num_steps!r}")
    return _make_train_step(
        model_cfg,
        train_cfg,
        num_seeds or train_cfg.num_seeds,
        steps_per_epoch,
        gather,
        num_steps,
        None if devices is None else tuple(devices),
        seed_loop,
    )


@functools.lru_cache(maxsize=32)
def _make_train_step(
    model_cfg, train_cfg, num_seeds, steps_per_epoch, gather, num_steps, devices, seed_loop
):
    gradients, update = build_train_phases(model_cfg, train_cfg, steps_per_epoch)
    fn = _with_inputs(_composed(gradients, update), gather, num_steps, carries_state=True)
    return _jit_over_seeds(
        fn,
        num_seeds,
        gather,
        donate=True,
        devices=devices,
        seed_loop=seed_loop,
        unrolled=_unrolled_train_step(gradients, update, num_seeds, gather, num_steps),
        serial=_serial_train_step(gradients, update, num_seeds, gather, num_steps),
    )


def make_eval_step(
    model_cfg: ModelConfig,
    *,
    num_seeds: int,
    gather: Gather | None = None,
    devices: tuple[jax.Device, ...] | None = None,
    seed_loop: str = "auto",
):
    """Jitted `eval(state, batch)` or `eval(state, dataset, episode, t)` over the seed axis.

    Leaves (S, B, ...) in, predictions (S, B, ...) out (see `build_eval_step`); devices and
    seed_loop as in `make_train_step`, and likewise the same arguments give the same function.
    """
    return _make_eval_step(
        model_cfg, num_seeds, gather, None if devices is None else tuple(devices), seed_loop
    )


@functools.lru_cache(maxsize=32)
def _make_eval_step(model_cfg, num_seeds, gather, devices, seed_loop):
    fn = _with_inputs(build_eval_step(model_cfg), gather, 1, carries_state=False)
    return _jit_over_seeds(
        fn, num_seeds, gather, donate=False, devices=devices, seed_loop=seed_loop
    )


# Raised by check_finite and by the training loop (it lives there; kept here for the steps' users).
NonFiniteLossError = training_loop.NonFiniteLossError
# The loss metrics of the steps, in the order a non-finite one is reported (tasks, then total).
LOSS_NAMES = tuple(f"loss/{t}" for t in TASKS) + ("loss",)


def check_finite(metrics: Mapping[str, Any]) -> None:
    """Raise NonFiniteLossError at the first non-finite loss in a step's (or K steps') metrics.

    Accepts the metrics of the step functions, on the host or the device: leaves () (one seed,
    unvmapped), (S,) or (S, K) (seed axis first). The step number comes from metrics["step"].
    """
    training_loop.check_finite(metrics, LOSS_NAMES)
