"""The predictor's training of S seeds at once, wired to the library's loop.

`vitacphys_jax.training_loop` runs the epochs (chunks of scanned steps, checkpoints, resume, time
budget, non-finite stop, history, model selection); this module supplies what is the
predictor's:

- the states: each seed has its own split, initialisation (`jax.random.key(seed)`) and
  stiffness normaliser (fitted on its training objects);
- the batch source: epoch e of seed s samples its windows with
  `np.random.default_rng([DATA_ORDER_TAG, s, e])` (so a resumed run replays the order an
  uninterrupted one would have used; the train step's keys are fold_in(key, step), see
  vitacphys_jax.train). All seeds take the same number of steps per epoch: the largest seed's
  number of full batches, whatever K is; they run in chunks of K scanned steps (one device call
  each, the window gather fused in; K is the largest divisor of the epoch's steps up to the
  requested one). A seed with fewer windows repeats the start of its shuffled epoch to fill its
  batches;
- the step: `vitacphys_jax.train.make_train_step` with the window gather;
- the validation after each epoch (if the split has any), which gives the curves and, with
  `TrainConfig.model_selection = "val_loss"`, the reported state: per seed, the parameters and
  batch statistics after the epoch of lowest validation loss (`vitacphys_jax.model_selection`),
  checkpointed beside the others (`checkpoints/best`). With "last" the reported state is the one
  after the last epoch (the paper gives no model-selection rule);
- a progress bar and the log line of a resumed run.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from data_pipeline.splits import Split
from experiments.data_prep import HostTables
from experiments.evaluation import evaluate
from vitacphys_jax import model_selection, train, training_loop, windows
from vitacphys_jax.config import ModelConfig, TrainConfig
from vitacphys_jax.losses import TASKS
from vitacphys_jax.normalization import fit_stiffness_normalizer, stack_normalizers
from vitacphys_jax.sharding import put_replicated, seed_mesh

DATA_ORDER_TAG = 271828  # keeps the data-order random stream apart from the split's
LOGGED = ("loss",) + tuple(f"loss/{t}" for t in TASKS) + tuple(f"weight/{t}" for t in TASKS)
# Raised by train_seeds when stopped early; the runner catches it from here.
RunIncomplete = training_loop.RunIncomplete


@dataclasses.dataclass(frozen=True)
class TrainPlan:
    """Steps per epoch (chunks x K scanned steps) and each seed's windows per epoch."""

    chunk_steps: int
    chunks_per_epoch: int
    windows_per_seed: tuple[int, ...]

    @property
    def steps_per_epoch(self) -> int:
        return self.chunk_steps * self.chunks_per_epoch


@dataclasses.dataclass(frozen=True)
class Controls(training_loop.Controls):
    """The loop's stops (a monotonic-clock deadline, after an epoch / a step, the checkpoint
    interval; `vitacphys_jax.training_loop.Controls`) and whether to show a progress bar."""

    progress: bool = True


def _windows_of(host: HostTables, episodes: np.ndarray, per_episode: int | None) -> int:
    if per_episode is None:
        return int(np.sum(host.length[episodes] - host.contact[episodes]))
    return int(per_episode * len(episodes))


def plan_epochs(
    host: HostTables, train_episodes: Sequence[np.ndarray], train_cfg: TrainConfig, scan_steps: int
) -> TrainPlan:
    """Chunking of an epoch into device calls of at most scan_steps scanned steps.

    The number of steps per epoch is the largest seed's windows // batch size whatever
    scan_steps is: a chunk takes the largest divisor of it up to scan_steps, so that scan_steps
    changes how the steps are executed, never which steps are taken (an epoch of a prime number
    of steps runs one step per call).
    """
    counts = tuple(_windows_of(host, e, train_cfg.windows_per_episode) for e in train_episodes)
    if min(counts) == 0:
        raise ValueError("a seed's split has no training windows")
    steps = max(1, max(counts) // train_cfg.batch_size)
    k, chunks = training_loop.plan_chunks(steps, scan_steps)
    return TrainPlan(chunk_steps=k, chunks_per_epoch=chunks, windows_per_seed=counts)


def epoch_order(
    seed: int,
    epoch: int,
    host: HostTables,
    episodes: np.ndarray,
    per_episode: int | None,
    total: int,
) -> tuple[np.ndarray, np.ndarray]:
    """`(total,)` episode and window end t of one seed's epoch (seeded by seed and epoch)."""
    rng = np.random.default_rng([DATA_ORDER_TAG, int(seed), int(epoch)])
    tables = (host.length, host.contact)
    if per_episode is None:
        w = windows.all_windows(tables, episodes, batch_size=1)
        order = rng.permutation(w["episode"].size)
        episode_M, t_M = w["episode"][order], w["t"][order]
    else:
        w = windows.sample_windows(rng, tables, episodes, per_episode)
        episode_M, t_M = w["episode"], w["t"]
    return np.resize(episode_M, total).astype(np.int32), np.resize(t_M, total).astype(np.int32)


def seed_normalizers(host: HostTables, splits: Sequence[Split]):
    """Each seed's stiffness normaliser, fitted on its training objects (one value per object)."""
    return stack_normalizers(
        [fit_stiffness_normalizer(host.stiffness[s.train], host.object_id[s.train]) for s in splits]
    )


def _start_from(states: train.TrainState, variables: Sequence[Mapping], num_seeds: int):
    """`states` with each seed's parameters, batch statistics and normaliser from `variables`.

    Adam's moments and step count start at zero whatever the parameters, so the freshly
    initialised optimiser state is that of training from these parameters."""
    if len(variables) != num_seeds:
        raise ValueError(f"init_variables: {len(variables)} entries for {num_seeds} seeds")
    stacked = {
        k: jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, jnp.float32) for x in xs]),
                        *[v[k] for v in variables])
        for k in ("params", "batch_stats")
    }
    for k in ("params", "batch_stats"):
        want = jax.tree.map(lambda x: (x.shape, x.dtype), getattr(states, k))
        got = jax.tree.map(lambda x: (x.shape, x.dtype), stacked[k])
        if jax.tree.structure(want) != jax.tree.structure(got) or want != got:
            raise ValueError(f"init_variables: their {k} do not fit this model's (another config?)")
    normalizer = stack_normalizers([v["normalizer"] for v in variables])
    placed = jax.device_put(
        (stacked["params"], stacked["batch_stats"], normalizer),
        jax.tree.map(lambda x: x.sharding, (states.params, states.batch_stats, states.normalizer)),
    )
    return states.replace(params=placed[0], batch_stats=placed[1], normalizer=placed[2])


def place_dataset(dataset: windows.WindowDataset, num_seeds: int) -> windows.WindowDataset:
    """The device dataset replicated over the seed mesh, as the jitted steps expect it (a dataset
    placed otherwise would be resharded, and the steps recompiled; placing twice is a no-op)."""
    return put_replicated(dataset, seed_mesh(num_seeds))


class StepInputs:
    """Per row, the model config its steps are built with and the placed dataset they read.

    A row whose streams pool their inputs (the `cpu` and `tiny` presets' input_downscale of 5)
    reads the dataset pooled once (`windows.pool_window_dataset`) with `pooled_inputs` set: on 2
    CPU cores pooling every window's full-size frames in every step took about a quarter of the
    `cpu` preset's step (BENCHMARKS.md). Not with frame augmentation, which acts on the
    full-size 8-bit frames. Each pooling setting is pooled and placed once per run and shared
    by its rows; the row's own config (what is recorded and checkpointed) is unchanged.
    """

    def __init__(self, dataset: windows.WindowDataset, num_seeds: int):
        self._dataset, self._num_seeds, self._placed = dataset, num_seeds, {}

    def __call__(
        self, model_cfg: ModelConfig, train_cfg: TrainConfig
    ) -> tuple[ModelConfig, windows.WindowDataset]:
        pools = model_cfg.visual_downscale > 1 or model_cfg.input_downscale > 1
        key = None
        if pools and train_cfg.rgb_augment == "none" and not model_cfg.pooled_inputs:
            key = (model_cfg.visual_downscale, model_cfg.input_downscale,
                   model_cfg.tactile_input_scale)  # fmt: skip
        if key not in self._placed:
            data = self._dataset
            if key is not None:
                data = windows.pool_window_dataset(data, *key)
            self._placed[key] = place_dataset(data, self._num_seeds)
        step_cfg = model_cfg if key is None else dataclasses.replace(model_cfg, pooled_inputs=True)
        return step_cfg, self._placed[key]


def _needs_steps_per_epoch(train_cfg: TrainConfig) -> bool:
    # Passing it only where it matters keeps one compiled step for datasets of different sizes.
    return train_cfg.lr_schedule == "cosine" or train_cfg.task_weighting == "dwa"


@dataclasses.dataclass
class TrainResult:
    states: train.TrainState  # the reported states (the selected epoch's with "val_loss")
    history: list[dict]
    resumed_from_step: int | None
    seconds: dict  # "init" (state initialisation, restore), "first chunk" (includes compilation)
    selected_epochs: list[int] | None = None  # per seed, with model_selection="val_loss"


def seed_validation_losses(
    predictions: dict, stacked: dict, host: HostTables, normalizers
) -> list[float]:
    """Per seed, `model_selection.validation_loss` of its validation windows (padding dropped)."""
    out = []
    for s in range(stacked["episode"].shape[0]):
        keep = stacked["weight"][s] > 0
        ep = stacked["episode"][s][keep]
        out.append(
            model_selection.validation_loss(
                predictions["mass_probs"][s][keep],
                predictions["friction_probs"][s][keep],
                predictions["stiffness"][s][keep],
                host.mass_class[ep],
                host.friction_class[ep],
                host.stiffness[ep],
                float(normalizers.mu[s]),
                float(normalizers.sigma[s]),
            )
        )
    return out


def _selected_part(states: train.TrainState) -> dict:
    """What a selected epoch contributes to the reported state: parameters and BN statistics."""
    return {"params": states.params, "batch_stats": states.batch_stats}


def train_seeds(
    *,
    dataset: windows.WindowDataset,
    host: HostTables,
    seeds: Sequence[int],
    splits: Sequence[Split],
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    plan: TrainPlan,
    checkpoint_dir: Path,
    resume: bool,
    fingerprint: str,
    controls: Controls,
    val_cap: int | None,
    eval_batch: int,
    seed_loop: str = "auto",
    label: str = "train",
    log: Callable[[str], None] = print,
    init_variables: Sequence[Mapping] | None = None,
) -> TrainResult:
    """Train (or resume training) all seeds for train_cfg.epochs; see the module docstring.

    init_variables: per seed, {"params", "batch_stats", "normalizer"} to start from instead of
    the seed's random initialisation (fine-tuning, e.g. `vitacphys_jax.inference.load_predictor`'s
    variables); the optimiser and task-weighting states start fresh, and the stiffness
    normaliser stays the one the parameters were trained with.

    val_cap: validation windows per episode (None: all; 0: no validation). seed_loop: see
    `vitacphys_jax.train.make_train_step`.
    Raises RunIncomplete when stopped early, NonFiniteLossError on a NaN/inf loss.
    """
    num_seeds, k = len(seeds), plan.chunk_steps
    selecting = train_cfg.model_selection == "val_loss"
    validating = val_cap != 0 and all(s.val.size for s in splits)
    if selecting and not validating:
        raise ValueError(
            "model_selection='val_loss' needs validation windows: every seed's split must have "
            "validation objects and --val-windows-per-episode must not be 0"
        )
    dataset = place_dataset(dataset, num_seeds)
    spe = plan.steps_per_epoch if _needs_steps_per_epoch(train_cfg) else None
    t_init = time.monotonic()
    keys = jax.vmap(jax.random.key)(jnp.asarray(list(seeds), jnp.uint32))
    normalizers = seed_normalizers(host, splits)
    states = train.init_train_states(
        model_cfg,
        train_cfg,
        keys,
        normalizers,
        spe,
        init_device=train.preferred_init_device(),
    )
    if init_variables is not None:
        states = _start_from(states, init_variables, num_seeds)
    init_seconds = time.monotonic() - t_init
    step_fn = train.make_train_step(
        model_cfg,
        train_cfg,
        num_seeds=num_seeds,
        steps_per_epoch=spe,
        gather=windows.gather,
        num_steps=k,
        seed_loop=seed_loop,
    )
    eval_fn = evaluation_step(model_cfg, num_seeds, seed_loop)
    batch_shape = (num_seeds, plan.chunks_per_epoch, k, train_cfg.batch_size)

    def chunks(epoch: int) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per chunk, int32 episode and t of the seeds' windows, (S, K, B) ((S, B) for K = 1)."""
        orders = [
            epoch_order(
                s,
                epoch,
                host,
                split.train,
                train_cfg.windows_per_episode,
                plan.steps_per_epoch * train_cfg.batch_size,
            )
            for s, split in zip(seeds, splits)
        ]
        episode_SCKB = np.stack([o[0] for o in orders]).reshape(batch_shape)
        t_SCKB = np.stack([o[1] for o in orders]).reshape(batch_shape)
        if k == 1:
            return [(episode_SCKB[:, c, 0], t_SCKB[:, c, 0]) for c in range(plan.chunks_per_epoch)]
        return [(episode_SCKB[:, c], t_SCKB[:, c]) for c in range(plan.chunks_per_epoch)]

    def step(states, inputs):
        return step_fn(states, dataset, *inputs)

    def on_epoch_end(states, epoch: int) -> training_loop.EpochEnd:
        if not validating:
            return training_loop.EpochEnd({"val": None})
        rows, preds, stacked = evaluate(
            eval_fn, states, dataset, host, [s.val for s in splits], eval_batch, cap=val_cap
        )
        losses = seed_validation_losses(preds, stacked, host, normalizers)
        for row, loss in zip(rows, losses):
            if row is not None:
                row["loss"] = loss
        return training_loop.EpochEnd({"val": rows}, np.asarray(losses))

    bar = None

    def on_start(position: training_loop.Position, resumed: bool) -> None:
        nonlocal bar
        if resumed:
            log(
                f"resumed from step {position.step} (epoch {position.epoch + 1}, chunk "
                f"{position.chunk} of {plan.chunks_per_epoch})"
            )
        bar = tqdm(
            total=train_cfg.epochs * plan.steps_per_epoch,
            initial=position.step,
            desc=label,
            unit="step",
            disable=not controls.progress,
            dynamic_ncols=True,
        )

    def on_chunk(position: training_loop.Position, metrics: dict) -> None:
        bar.update(k)
        bar.set_postfix(
            epoch=f"{position.epoch + 1}/{train_cfg.epochs}",
            **{t[:5]: f"{metrics[f'loss/{t}'].mean():.3f}" for t in TASKS},
        )

    config = training_loop.LoopConfig(
        epochs=train_cfg.epochs,
        chunks_per_epoch=plan.chunks_per_epoch,
        chunk_steps=k,
        num_seeds=num_seeds,
        logged=LOGGED,
        loss_names=train.LOSS_NAMES,
    )
    try:
        result = training_loop.run(
            states,
            step,
            chunks,
            config=config,
            checkpoint_dir=checkpoint_dir,
            fingerprint=fingerprint,
            resume=resume,
            controls=controls,
            hooks=training_loop.Hooks(on_start, on_chunk, on_epoch_end),
            select=_selected_part if selecting else None,
            # looked up here, not in the library, so a test's fake clock of this module applies
            clock=time.monotonic,
        )
    except training_loop.CheckpointMismatch as error:
        raise ValueError(f"{error}; start afresh with --overwrite") from error
    finally:
        if bar is not None:
            bar.close()
    seconds = {
        "init": init_seconds + result.seconds["restore"],
        "first chunk": result.seconds["first chunk"],
    }
    states = result.state
    if selecting:
        best = result.selected
        states = states.replace(params=best["params"], batch_stats=best["batch_stats"])
    return TrainResult(
        states, result.history, result.resumed_from_step, seconds, result.selected_epochs
    )


def evaluation_step(model_cfg: ModelConfig, num_seeds: int, seed_loop: str = "auto"):
    """The jitted eval step over the seed axis, with the fused window gather."""
    return train.make_eval_step(
        model_cfg, num_seeds=num_seeds, gather=windows.gather, seed_loop=seed_loop
    )
