"""The training loop of S seeds at once: data order, chunks of scanned steps, checkpoints, resume.

- Each seed has its own split, initialisation (`jax.random.key(seed)`) and data order: epoch e of
  seed s samples its windows with `np.random.default_rng([DATA_ORDER_TAG, s, e])`, so a resumed
  run replays exactly the order an uninterrupted one would have used (and the train step's keys
  are fold_in(key, step), see vitacphys_jax.train).
- All seeds take the same number of steps per epoch: the largest seed's number of full batches,
  whatever K is; they run in chunks of K scanned steps (one device call each, the window gather
  fused in; K is the largest divisor of the epoch's steps up to the requested one). A seed with
  fewer windows repeats the start of its shuffled epoch to fill its batches.
- A chunk's losses are read and checked while the next chunk runs (reading them waits for the
  device, and the host issuing the next call meanwhile keeps the device busy); NonFiniteLossError
  names step, seed and task, and the last good checkpoint stays on disk.
- After each epoch: validation (if the split has any), and an orbax checkpoint, written in the
  background while the next epoch trains (every exit from `train_seeds` waits for it). A time
  budget stops the run cleanly between chunks, with a checkpoint, so that `--resume` continues
  mid-epoch; the result equals an uninterrupted run.
- Validation gives the curves and, with `TrainConfig.model_selection = "val_loss"`, the reported
  state: per seed, the one after the epoch of lowest validation loss
  (`vitacphys_jax.model_selection`), kept on the device and checkpointed beside the others
  (`checkpoints/best`), so that a resumed run selects as an uninterrupted one. With "last" the
  reported state is the one after the last epoch (the paper gives no model-selection rule).
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from data_pipeline.splits import Split
from experiments.data_prep import HostTables
from experiments.evaluation import evaluate
from vitacphys_jax import checkpoint, model_selection, train, windows
from vitacphys_jax.config import ModelConfig, TrainConfig
from vitacphys_jax.losses import TASKS
from vitacphys_jax.normalization import fit_stiffness_normalizer, stack_normalizers
from vitacphys_jax.sharding import put_replicated, seed_mesh

DATA_ORDER_TAG = 271828  # keeps the data-order random stream apart from the split's
LOGGED = ("loss",) + tuple(f"loss/{t}" for t in TASKS) + tuple(f"weight/{t}" for t in TASKS)


class RunIncomplete(Exception):
    """Training stopped before its last epoch (time budget or a requested stop), checkpoint saved."""

    def __init__(self, message: str, epoch: int, step: int):
        super().__init__(message)
        self.epoch, self.step = epoch, step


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
class Controls:
    """When to stop early: a monotonic-clock deadline, or after an epoch / a step (for tests)."""

    deadline: float | None = None
    stop_after_epoch: int | None = None
    stop_after_steps: int | None = None
    progress: bool = True
    # Seconds between end-of-epoch checkpoints (None: after every epoch). Checkpoints are also
    # written after the last epoch and wherever a run stops early, so resuming loses nothing
    # but the replay of the epochs since the last one (the same steps, the same numbers).
    checkpoint_interval_s: float | None = None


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
    k = max(d for d in range(1, min(scan_steps, steps) + 1) if steps % d == 0)
    return TrainPlan(chunk_steps=k, chunks_per_epoch=steps // k, windows_per_seed=counts)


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


def place_dataset(dataset: windows.WindowDataset, num_seeds: int) -> windows.WindowDataset:
    """The device dataset replicated over the seed mesh, as the jitted steps expect it (a dataset
    placed otherwise would be resharded, and the steps recompiled; placing twice is a no-op)."""
    return put_replicated(dataset, seed_mesh(num_seeds))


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
) -> TrainResult:
    """Train (or resume training) all seeds for train_cfg.epochs; see the module docstring.

    val_cap: validation windows per episode (None: all; 0: no validation). seed_loop: see
    `vitacphys_jax.train.make_train_step`.
    Raises RunIncomplete when stopped early, NonFiniteLossError on a NaN/inf loss.
    """
    num_seeds, k = len(seeds), plan.chunk_steps
    selecting = train_cfg.model_selection == "val_loss"
    if selecting and (val_cap == 0 or not all(s.val.size for s in splits)):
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
    manager = checkpoint.checkpoint_manager(checkpoint_dir, max_to_keep=2, async_save=True)
    best_manager = (
        checkpoint.checkpoint_manager(checkpoint_dir / "best", max_to_keep=1, async_save=True)
        if selecting
        else None
    )
    # Per seed: the lowest validation loss so far, its epoch (1-based; 0 = none yet) and state.
    best_loss, best_epoch, best = np.full(num_seeds, np.inf), np.zeros(num_seeds, int), None
    history: list[dict] = []
    epoch, chunk, sums, resumed_from = 0, 0, {}, None
    if resume and checkpoint.latest_epoch(manager) is not None:
        states, step, meta = checkpoint.restore_checkpoint(manager, states)
        if meta.get("fingerprint") != fingerprint:
            raise ValueError(
                f"{checkpoint_dir}: the checkpoint was written by a different "
                "configuration; start afresh with --overwrite"
            )
        epoch, chunk, history = int(meta["epoch"]), int(meta["chunk"]), list(meta["history"])
        sums = {n: np.asarray(v) for n, v in meta.get("sums", {}).items()}
        resumed_from = step
        if selecting and checkpoint.latest_epoch(best_manager) is not None:
            best, _, best_meta = checkpoint.restore_checkpoint(best_manager, _selected_part(states))
            best_loss = np.asarray(best_meta["loss"], float)
            best_epoch = np.asarray(best_meta["epoch"], int)
        log(
            f"resumed from step {step} (epoch {epoch + 1}, chunk {chunk} of {plan.chunks_per_epoch})"
        )
    seconds = {"init": time.monotonic() - t_init, "first chunk": 0.0}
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
    total_steps = train_cfg.epochs * plan.steps_per_epoch
    done = epoch * plan.steps_per_epoch + chunk * k

    def save(block: bool) -> None:
        # a copy: an async save may serialise the metadata after the next epoch appended to history
        meta = copy.deepcopy(
            {
                "epoch": epoch,
                "chunk": chunk,
                "history": history,
                "fingerprint": fingerprint,
                "sums": {n: v.tolist() for n, v in sums.items()},
            }
        )
        checkpoint.save_checkpoint(
            manager, epoch * plan.steps_per_epoch + chunk * k, states, meta, block=block
        )
        if selecting and best is not None:  # the selected states so far, as of this checkpoint
            meta = {"loss": best_loss.tolist(), "epoch": best_epoch.tolist()}
            number = epoch * plan.steps_per_epoch + chunk * k
            checkpoint.save_checkpoint(best_manager, number, best, meta, block=block)

    def collect(metrics_dev: dict | None, epoch: int) -> None:
        """Read one chunk's metrics (waits for that chunk), check them and add them up."""
        if metrics_dev is None:
            return
        metrics = {n: np.asarray(v).reshape(num_seeds, k) for n, v in metrics_dev.items()}
        train.check_finite(metrics)
        for n in LOGGED:
            if n in metrics:
                sums[n] = sums.get(n, np.zeros(num_seeds)) + metrics[n].sum(axis=1)
        bar.update(k)
        bar.set_postfix(
            epoch=f"{epoch + 1}/{train_cfg.epochs}",
            **{t[:5]: f"{metrics[f'loss/{t}'].mean():.3f}" for t in TASKS},
        )

    estimate, val_seconds, chunks_now = 0.0, 0.0, 0  # estimate: seconds per chunk
    last_save = time.monotonic()
    bar = tqdm(
        total=total_steps,
        initial=done,
        desc=label,
        unit="step",
        disable=not controls.progress,
        dynamic_ncols=True,
    )
    try:
        while epoch < train_cfg.epochs:
            epoch_start = time.monotonic()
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
            shape = (num_seeds, plan.chunks_per_epoch, k, train_cfg.batch_size)
            episode_SCKB = np.stack([o[0] for o in orders]).reshape(shape)
            t_SCKB = np.stack([o[1] for o in orders]).reshape(shape)
            pending = None  # the metrics of the chunk in flight, on the device
            while chunk < plan.chunks_per_epoch:
                t0 = time.monotonic()
                ep, tt = episode_SCKB[:, chunk], t_SCKB[:, chunk]
                if k == 1:
                    ep, tt = ep[:, 0], tt[:, 0]
                states, metrics = step_fn(states, dataset, ep, tt)
                collect(pending, epoch)
                pending = metrics
                chunk += 1
                chunks_now += 1
                chunk_seconds = time.monotonic() - t0
                if chunks_now == 1:
                    seconds["first chunk"] = chunk_seconds
                # The first call of an invocation compiles: its time says nothing of the next.
                estimate = chunk_seconds if chunks_now > 1 else 0.0
                step_now = epoch * plan.steps_per_epoch + chunk * k
                stop = None
                if controls.stop_after_steps is not None and step_now >= controls.stop_after_steps:
                    stop = f"stopped after step {step_now} as requested"
                elif (
                    chunk < plan.chunks_per_epoch
                    and controls.deadline is not None
                    # going on waits for the chunk in flight, and stopping then for one more
                    and time.monotonic() + 2.5 * estimate + val_seconds > controls.deadline
                ):
                    stop = "stopped: the time budget is nearly spent"
                if stop and chunk < plan.chunks_per_epoch:
                    collect(pending, epoch)
                    save(block=True)
                    raise RunIncomplete(stop, epoch, step_now)
            collect(pending, epoch)
            train_means = {n: (v / plan.steps_per_epoch).tolist() for n, v in sums.items()}
            record = {"epoch": epoch + 1, "train": train_means, "val": None}
            if val_cap != 0 and all(s.val.size for s in splits):
                t0 = time.monotonic()
                rows, preds, stacked = evaluate(
                    eval_fn, states, dataset, host, [s.val for s in splits], eval_batch, cap=val_cap
                )
                losses = seed_validation_losses(preds, stacked, host, normalizers)
                for row, loss in zip(rows, losses):
                    if row is not None:
                        row["loss"] = loss
                record["val"] = rows
                if selecting:
                    improved = np.asarray(losses) < best_loss
                    current = _selected_part(states)
                    # A copy, not the buffers themselves: the next step donates the state.
                    best = (
                        jax.tree.map(jnp.copy, current)
                        if best is None
                        else model_selection.keep_best(best, current, improved)
                    )
                    best_loss = np.where(improved, losses, best_loss)
                    best_epoch = np.where(improved, epoch + 1, best_epoch)
                    record["selected"] = improved.tolist()
                val_seconds = time.monotonic() - t0
            record["seconds"] = time.monotonic() - epoch_start
            history.append(record)
            epoch, chunk, sums = epoch + 1, 0, {}
            step_now = epoch * plan.steps_per_epoch
            stop = None
            if epoch < train_cfg.epochs:
                if controls.stop_after_epoch is not None and epoch >= controls.stop_after_epoch:
                    stop = f"stopped after epoch {epoch} as requested"
                elif controls.stop_after_steps is not None and step_now >= controls.stop_after_steps:
                    stop = f"stopped after step {step_now} as requested"
                elif (
                    controls.deadline is not None
                    and chunks_now
                    and time.monotonic() + 1.5 * estimate + val_seconds > controls.deadline
                ):
                    stop = "stopped: the time budget is nearly spent"
            # A checkpoint after the last epoch, before any stop, and otherwise once the interval
            # has passed: a paper-preset state is about 2 GB, and writing one after every short
            # epoch made the writes, not the steps, set the pace.
            interval = controls.checkpoint_interval_s
            due = interval is None or time.monotonic() - last_save >= interval
            if stop or epoch == train_cfg.epochs or due:
                save(block=False)
                last_save = time.monotonic()
            if stop:
                raise RunIncomplete(stop, epoch, step_now)
    except train.NonFiniteLossError as error:
        last = checkpoint.latest_epoch(manager)
        where = f"step {last}" if last is not None else "none yet"
        raise train.NonFiniteLossError(
            f"{error} (last good checkpoint: {where}, in {checkpoint_dir})"
        ) from error
    finally:
        bar.close()
        for m in (manager, best_manager):
            if m is not None:
                m.wait_until_finished()
                m.close()
    if not selecting:
        return TrainResult(states, history, resumed_from, seconds)
    reported = states.replace(params=best["params"], batch_stats=best["batch_stats"])
    return TrainResult(reported, history, resumed_from, seconds, best_epoch.tolist())


def evaluation_step(model_cfg: ModelConfig, num_seeds: int, seed_loop: str = "auto"):
    """The jitted eval step over the seed axis, with the fused window gather."""
    return train.make_eval_step(
        model_cfg, num_seeds=num_seeds, gather=windows.gather, seed_loop=seed_loop
    )
