"""Training the policy: normaliser, batch sampling from device-resident episodes, loss, train step.

- `Normaliser` / `fit_normaliser`: ACT's per-dimension mean and std of proprio and actions over
  the training frames, std clipped at >= 1e-2 (ring and little targets are nearly constant);
  optionally the same for the 18 tactile summary features (vitacformer).
- `PolicyData`: the training episodes on the device; `sample_batch` gathers frame t of episode
  ep: RGB, normalised proprio, the normalised action chunk a_t..a_t+k-1 with its padding mask,
  the property token's indices (noisy ground truth in training) and the tactile windows.
- `loss`: L1 over the valid action entries normalised by their number (LeRobot), plus
  kl_weight * KL(N(mu, exp(logvar)) || N(0, I)) (summed over latent dims, mean over the batch),
  plus, for vitacformer, tactile_weight * L1 of the predicted next tactile frames.
- `PolicyState`, `create_state(s)`, `train_step`, `make_chunk_step` (the `training_loop` step:
  S seeds vmapped, K steps scanned, batches gathered on the device from host-sampled indices)
  and `predict` (eval mode, z = 0).

Keys per step: `step_keys(state)` = fold_in(state.key, state.step) split into "dropout",
"latent" (the CVAE reparameterisation) and "noise" (the property-index perturbation), so a
resumed run replays the same keys and no key is used twice.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax

from vitacphys_jax.policy import property_token, tactile_summary
from vitacphys_jax.policy.config import PolicyConfig, PolicyTrainConfig
from vitacphys_jax.policy.network import Policy

MIN_STD = 1e-2  # ACT utils.py: std clipped at 1e-2


# ------------------------------------------------------------------------------ normalisation


@flax.struct.dataclass
class Normaliser:
    """Per-dimension statistics: proprio (P,), action (A,) and optionally tactile (F,) float32."""

    proprio_mean: jax.Array
    proprio_std: jax.Array
    action_mean: jax.Array
    action_std: jax.Array
    tactile_mean: jax.Array | None = None
    tactile_std: jax.Array | None = None


def _masked_stats(x_NTxD: np.ndarray, mask_NT: np.ndarray) -> tuple[jax.Array, jax.Array]:
    x = np.asarray(x_NTxD, np.float64)
    x = x.reshape(-1, x.shape[-1])[np.asarray(mask_NT, bool).reshape(-1)]
    if x.shape[0] == 0:
        raise ValueError("fit_normaliser: the mask selects no frames")
    mean, std = x.mean(axis=0), np.maximum(x.std(axis=0), MIN_STD)
    return jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32)


def fit_normaliser(
    proprio_NT6: Any, action_NT6: Any, mask_NT: Any, tactile_NTF: Any | None = None
) -> Normaliser:
    """Mean and population std (ddof 0, clipped at >= MIN_STD) over the frames where mask_NT
    (N, T) bool is True (the valid frames, t < length). proprio (N, T, P), action (N, T, A) and
    tactile (N, T, F) (the per-frame summary features; optional). Host-side, in float64."""
    p_mean, p_std = _masked_stats(proprio_NT6, mask_NT)
    a_mean, a_std = _masked_stats(action_NT6, mask_NT)
    t_mean = t_std = None
    if tactile_NTF is not None:
        t_mean, t_std = _masked_stats(tactile_NTF, mask_NT)
    return Normaliser(p_mean, p_std, a_mean, a_std, t_mean, t_std)


def _affine(x: jax.Array, mean_D: jax.Array, std_D: jax.Array, inverse: bool) -> jax.Array:
    shape = (1,) * (x.ndim - 1) + (-1,)
    mean, std = mean_D.reshape(shape), std_D.reshape(shape)
    return x * std + mean if inverse else (x - mean) / std


def normalise_proprio(n: Normaliser, proprio_xP: jax.Array) -> jax.Array:
    """(..., P) raw proprio -> normalised."""
    return _affine(jnp.asarray(proprio_xP, jnp.float32), n.proprio_mean, n.proprio_std, False)


def normalise_action(n: Normaliser, action_xA: jax.Array) -> jax.Array:
    """(..., A) raw joint targets -> normalised."""
    return _affine(jnp.asarray(action_xA, jnp.float32), n.action_mean, n.action_std, False)


def denormalise_action(n: Normaliser, action_xA: jax.Array) -> jax.Array:
    """(..., A) normalised actions (the network's output) -> raw joint targets."""
    return _affine(jnp.asarray(action_xA, jnp.float32), n.action_mean, n.action_std, True)


def normalise_tactile(n: Normaliser, window_x2F: jax.Array) -> jax.Array:
    """(..., 2F) tactile window frames [absolute F, relative to the window's first frame F] ->
    [(x - mean) / std, (x - x_0) / std]; the identity when the normaliser has no tactile stats.
    Applies equally to `tactile_summary.history`'s output at deployment."""
    if n.tactile_mean is None:
        return jnp.asarray(window_x2F, jnp.float32)
    mean = jnp.concatenate([n.tactile_mean, jnp.zeros_like(n.tactile_mean)])
    std = jnp.concatenate([n.tactile_std, n.tactile_std])
    return _affine(jnp.asarray(window_x2F, jnp.float32), mean, std, False)


# ------------------------------------------------------------------------------ data and batches


@flax.struct.dataclass
class PolicyData:
    """Training episodes on the device, padded to T frames.

    rgb (N, T, H, W, 3) uint8; proprio, action (N, T, 6) float32 (raw); contact_index (N,) int32
    (the detector's onset frame; >= length: no contact); props_gt (N, 3) int32 (mass class,
    stiffness bin, friction class, 0-based); length (N,) int32 (valid frames, >= 1);
    tactile_features (N, T, F) float32, the per-frame tactile summary (F = 18), read only by
    method "vitacformer": None for the other methods.
    """

    rgb: jax.Array
    proprio: jax.Array
    action: jax.Array
    contact_index: jax.Array
    props_gt: jax.Array
    length: jax.Array
    tactile_features: jax.Array | None = None


def tactile_windows(
    features_TxF: jax.Array, t: jax.Array, length: jax.Array, history: int
) -> tuple[jax.Array, jax.Array]:
    """(history window, future window), each (H, 2F) float32, of one episode at frame t:
    `tactile_summary.history` (frames t-H+1..t) and `tactile_summary.future` (frames t+1..t+H,
    clamped at length-1, relative to the history window's first row), so that training and the
    closed loop (`history_update`) build the same windows."""
    return (
        tactile_summary.history(features_TxF, t, history),
        tactile_summary.future(features_TxF, t, history, length),
    )


def sample_batch(
    data: PolicyData,
    ep_B: jax.Array,
    t_B: jax.Array,
    key: jax.Array | None,
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    normaliser: Normaliser,
    *,
    train: bool = True,
) -> dict[str, jax.Array]:
    """The network's batch at frame t_B of episodes ep_B (both (B,) int32, t < length).

    Returns "rgb" (B, H, W, 3) uint8, "proprio" (B, 6) normalised, "actions" (B, k, 6) =
    normalised actions[t : t+k] (zeros where padded), "action_pad" (B, k) bool (t + j >= length);
    phys: "props" (B, 4) int32 = indices(t >= contact_index, ground truth perturbed with
    train_config's sigmas when train, using `key`); vitacformer: "tactile" and "tactile_target"
    (B, H, 36), normalised (`tactile_windows`, `normalise_tactile`). key may be None when not
    train.
    """
    ep_B, t_B = jnp.asarray(ep_B, jnp.int32), jnp.asarray(t_B, jnp.int32)
    k = config.chunk
    length_B = data.length[ep_B]
    idx_BxK = t_B[:, None] + jnp.arange(k, dtype=jnp.int32)[None, :]
    pad_BxK = idx_BxK >= length_B[:, None]
    idx_BxK = jnp.minimum(idx_BxK, length_B[:, None] - 1)
    actions = normalise_action(normaliser, data.action[ep_B[:, None], idx_BxK])
    batch = {
        "rgb": data.rgb[ep_B, t_B],
        "proprio": normalise_proprio(normaliser, data.proprio[ep_B, t_B]),
        "actions": jnp.where(pad_BxK[..., None], 0.0, actions),
        "action_pad": pad_BxK,
    }
    if config.uses_props:
        gt_Bx3 = data.props_gt[ep_B]
        mass, stiff, fric = gt_Bx3[:, 0], gt_Bx3[:, 1], gt_Bx3[:, 2]
        if train and any(s > 0 for s in train_config.sigmas):
            if key is None:
                raise ValueError("sample_batch(train=True) with non-zero sigmas needs a key")
            mass, stiff, fric = property_token.perturb(key, mass, stiff, fric, train_config.sigmas)
        contact_B = t_B >= data.contact_index[ep_B]
        batch["props"] = property_token.indices(contact_B, mass, stiff, fric)
    if config.uses_tactile:
        feats = data.tactile_features
        if feats is None or 2 * feats.shape[-1] != config.tactile_dim:
            raise ValueError(
                f"method 'vitacformer' needs data.tactile_features (N, T, "
                f"{config.tactile_dim // 2}), got {None if feats is None else feats.shape}"
            )
        windows = functools.partial(tactile_windows, history=config.tactile_history)
        past, future = jax.vmap(windows)(feats[ep_B], t_B, length_B)
        batch["tactile"] = normalise_tactile(normaliser, past)
        batch["tactile_target"] = normalise_tactile(normaliser, future)
    return batch


# ------------------------------------------------------------------------------ loss


def loss(
    outputs: Mapping[str, jax.Array], batch: Mapping[str, jax.Array], config: PolicyConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(total, aux) scalars: total = l1 + kl_weight * kl (+ tactile_weight * tactile).

    l1: |a - a_hat| summed over non-padded entries / their number (>= 1); kl: closed-form
    KL(N(mu, exp(logvar)) || N(0, I)) summed over latent dims, mean over the batch; tactile
    (vitacformer): mean |tactile_next - tactile_target| over all entries (the future window is
    clamped at the episode's end, so every entry is a valid target).
    aux: "loss/l1", "loss/kl" (and "loss/tactile").
    """
    valid_BxKx1 = (~jnp.asarray(batch["action_pad"], bool))[..., None].astype(jnp.float32)
    err = jnp.abs(outputs["actions"] - batch["actions"]) * valid_BxKx1
    count = jnp.sum(valid_BxKx1) * outputs["actions"].shape[-1]
    l1 = jnp.sum(err) / jnp.maximum(count, 1.0)
    mu, logvar = outputs["mu"], outputs["logvar"]
    kl = jnp.mean(-0.5 * jnp.sum(1.0 + logvar - mu**2 - jnp.exp(logvar), axis=-1))
    total = l1 + config.kl_weight * kl
    aux = {"loss/l1": l1, "loss/kl": kl}
    if config.uses_tactile:
        tactile = jnp.mean(jnp.abs(outputs["tactile_next"] - batch["tactile_target"]))
        total = total + config.tactile_weight * tactile
        aux["loss/tactile"] = tactile
    return total, aux


# ------------------------------------------------------------------------------ state and steps


@flax.struct.dataclass
class PolicyState:
    """One seed's training state (leaves gain a leading (S,) axis with several seeds)."""

    params: Any
    batch_stats: Any
    opt_state: Any
    step: jax.Array  # () int32
    key: jax.Array  # () typed PRNG key


def learning_rate_schedule(train_config: PolicyTrainConfig) -> optax.Schedule:
    """Linear warm-up from 0 over warmup_steps, then cosine decay to 0 at `steps` (or constant)."""
    tc = train_config
    if tc.lr_schedule == "cosine":
        if tc.warmup_steps == 0:
            return optax.cosine_decay_schedule(tc.learning_rate, tc.steps)
        return optax.warmup_cosine_decay_schedule(
            0.0, tc.learning_rate, tc.warmup_steps, tc.steps, end_value=0.0
        )
    if tc.warmup_steps == 0:
        return optax.constant_schedule(tc.learning_rate)
    return optax.join_schedules(
        [
            optax.linear_schedule(0.0, tc.learning_rate, tc.warmup_steps),
            optax.constant_schedule(tc.learning_rate),
        ],
        [tc.warmup_steps],
    )


def make_optimizer(train_config: PolicyTrainConfig) -> optax.GradientTransformation:
    """clip_by_global_norm(grad_clip), then AdamW with the schedule; weight decay on parameters
    of ndim >= 2 (kernels, embeddings, positions), not on biases and norms."""
    tc = train_config
    return optax.chain(
        optax.clip_by_global_norm(tc.grad_clip),
        optax.adamw(
            learning_rate_schedule(tc),
            eps=tc.adam_eps,
            weight_decay=tc.weight_decay,
            mask=lambda p: jax.tree.map(lambda x: x.ndim >= 2, p),
        ),
    )


def _with_actions(config: PolicyConfig, batch: Mapping[str, jax.Array]) -> dict:
    """The batch with "actions" / "action_pad" (zeros) added if absent, so init builds the
    CVAE encoder."""
    batch = dict(batch)
    b = batch["rgb"].shape[0]
    batch.setdefault("actions", jnp.zeros((b, config.chunk, config.action_dim), jnp.float32))
    batch.setdefault("action_pad", jnp.zeros((b, config.chunk), bool))
    return batch


def create_state(
    key: jax.Array,
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    example_batch: Mapping[str, jax.Array],
) -> PolicyState:
    """One seed's initial state from a typed key (pure and jittable; see `create_states`).

    example_batch: any batch of the network's form (only shapes matter; actions are added if
    absent so that the CVAE encoder's parameters exist).
    """
    init_key, state_key = jax.random.split(key)
    variables = Policy(config).init(
        {"params": init_key}, _with_actions(config, example_batch), train=False
    )
    params = variables["params"]
    return PolicyState(
        params=params,
        batch_stats=variables.get("batch_stats", {}),
        opt_state=make_optimizer(train_config).init(params),
        step=jnp.zeros((), jnp.int32),
        key=state_key,
    )


@functools.lru_cache(maxsize=8)
def _jitted_create_states(config: PolicyConfig, train_config: PolicyTrainConfig):
    create = functools.partial(create_state, config=config, train_config=train_config)
    return jax.jit(jax.vmap(lambda k, b: create(k, example_batch=b), in_axes=(0, None)))


def create_states(
    keys_S: jax.Array,
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    example_batch: Mapping[str, jax.Array],
) -> PolicyState:
    """S seeds' initial states (every leaf with a leading (S,) axis): `create_state` of each
    key, vmapped and jitted once per configuration."""
    return _jitted_create_states(config, train_config)(keys_S, dict(example_batch))


def step_keys(state: PolicyState) -> dict[str, jax.Array]:
    """This step's keys: fold_in(state.key, state.step) split into "dropout", "latent", "noise"."""
    dropout, latent, noise = jax.random.split(jax.random.fold_in(state.key, state.step), 3)
    return {"dropout": dropout, "latent": latent, "noise": noise}


def train_step(
    state: PolicyState,
    batch: Mapping[str, jax.Array],
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
) -> tuple[PolicyState, dict[str, jax.Array]]:
    """One optimisation step of one seed (pure). Uses the "dropout" and "latent" keys of
    `step_keys(state)` ("noise" is the batch sampler's).

    metrics: "loss", "loss/l1", "loss/kl" (and "loss/tactile") of this step's forward, and
    "step" (the step they belong to, before the increment).
    """
    keys = step_keys(state)
    model = Policy(config)

    def loss_fn(params):
        outputs, mutated = model.apply(
            {"params": params, "batch_stats": state.batch_stats},
            batch,
            train=True,
            rngs={"dropout": keys["dropout"], "latent": keys["latent"]},
            mutable=["batch_stats"],
        )
        total, aux = loss(outputs, batch, config)
        return total, (aux, mutated["batch_stats"])

    (total, (aux, batch_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    updates, opt_state = make_optimizer(train_config).update(grads, state.opt_state, state.params)
    new_state = state.replace(
        params=optax.apply_updates(state.params, updates),
        batch_stats=batch_stats,
        opt_state=opt_state,
        step=state.step + 1,
    )
    return new_state, {"loss": total, **aux, "step": state.step}


def make_chunk_step(
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    data: PolicyData,
    normaliser: Normaliser,
    num_seeds: int,
):
    """The `training_loop` step: jitted `step(state_S, inputs) -> (state_S, metrics)`.

    state_S: PolicyState with leading (S,) leaves (donated). inputs: (ep, t), int arrays
    (S, K, B) of episode and frame indices sampled on the host (t < length[ep]); a mapping with
    keys "ep", "t" is also accepted. Each seed scans its K steps; every step gathers its batch on
    the device (`sample_batch` with the step's "noise" key) and runs `train_step`. data and the
    normaliser are shared by all seeds and passed to the compiled program as arguments (not
    baked in as constants). metrics: each (S, K).
    """

    def per_seed(state, ep_KxB, t_KxB, data, normaliser):
        def body(state, et):
            ep_B, t_B = et
            batch = sample_batch(
                data, ep_B, t_B, step_keys(state)["noise"], config, train_config, normaliser
            )
            return train_step(state, batch, config, train_config)

        return jax.lax.scan(body, state, (ep_KxB, t_KxB))

    program = jax.jit(jax.vmap(per_seed, in_axes=(0, 0, 0, None, None)), donate_argnums=(0,))

    def step(state_S: PolicyState, inputs) -> tuple[PolicyState, dict[str, jax.Array]]:
        ep, t = (inputs["ep"], inputs["t"]) if isinstance(inputs, Mapping) else inputs
        ep, t = jnp.asarray(ep, jnp.int32), jnp.asarray(t, jnp.int32)
        if ep.ndim != 3 or ep.shape != t.shape or ep.shape[0] != num_seeds:
            raise ValueError(
                f"inputs must be (ep, t) of shape (S={num_seeds}, K, B), got {ep.shape}, {t.shape}"
            )
        return program(state_S, ep, t, data, normaliser)

    return step


def predict(
    params: Any, batch_stats: Any, batch: Mapping[str, jax.Array], config: PolicyConfig
) -> jax.Array:
    """Actions (B, k, action_dim) float32 in normalised space (`denormalise_action` for joint
    targets), eval mode: running batch statistics, no dropout, z = 0 (any "actions" in batch are
    ignored). Pure; jit with config static (e.g. functools.partial)."""
    batch = {k: v for k, v in batch.items() if k not in ("actions", "action_pad")}
    outputs = Policy(config).apply(
        {"params": params, "batch_stats": batch_stats}, batch, train=False
    )
    return outputs["actions"]
