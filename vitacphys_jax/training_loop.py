"""The training loop of S seeds at once: epochs of chunks of scanned steps, checkpoints, resume.

The loop knows nothing of the model. It gets a state, a step and a source of batches:

- `state`: any pytree whose leaves have a leading seed axis (S,) (the seeds train together). The
  step may donate it; the loop checkpoints it with orbax as it is.
- `step(state, inputs) -> (state, metrics)`: one device call of K = `chunk_steps` scanned
  steps. `metrics` maps names to device arrays of one scalar per seed and step, reshapeable to
  (S, K) ((S,) for K = 1), and includes "step" (the global step number of each entry). The
  step's randomness must come from the state (e.g. `fold_in(key, step)`), so that a resumed
  run replays its keys.
- `chunks(epoch) -> Sequence`: the inputs of the epoch's `chunks_per_epoch` calls
  (`chunks(epoch)[c]` for chunk c), built on the host, e.g. per-seed window indices. It must
  depend on the epoch alone (an `np.random.Generator` seeded by seed and epoch, say), so that a
  resumed run replays the data order an uninterrupted one would have used.

What the loop does:

- A chunk's metrics are read and checked while the next chunk runs (reading them waits for the
  device, and the host issuing the next call meanwhile keeps the device busy). A non-finite
  loss raises NonFiniteLossError naming step, seed and loss; the last good checkpoint stays.
- After each epoch: `Hooks.on_epoch_end` (validation: entries for the epoch's history record,
  and per-seed scores), model selection (with `select`: per seed, the selected part of the
  state after the epoch of lowest score, kept on the device and checkpointed beside the others
  in `<checkpoint_dir>/best`), and an orbax checkpoint written in the background while the next
  epoch trains (every exit from `run` waits for it).
- `Controls` stop the run cleanly between chunks (a time budget, or after an epoch or step),
  with a checkpoint, raising RunIncomplete; `run(..., resume=True)` then continues mid-epoch,
  and the result equals an uninterrupted run's.

History: one record per epoch, `{"epoch": e (1-based), "train": {name: (S,) mean over the
epoch's steps}, **on_epoch_end's entries, "selected": (S,) bool (with select), "seconds"}`.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax import checkpoint, model_selection

Step = Callable[[Any, Any], tuple[Any, Mapping[str, Any]]]


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or infinite; the message names the step, the seed and the loss."""


class RunIncomplete(Exception):
    """Training stopped before its last epoch (time budget or a requested stop), checkpoint
    saved."""

    def __init__(self, message: str, epoch: int, step: int):
        super().__init__(message)
        self.epoch, self.step = epoch, step


class CheckpointMismatch(ValueError):
    """The checkpoint to resume from was written with another fingerprint (configuration)."""


def _positive_int(name: str, value: Any) -> None:
    if not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """The loop's fixed shape: epochs x chunks_per_epoch device calls of chunk_steps steps each.

    Attributes:
      epochs, chunks_per_epoch, chunk_steps: as named (see `plan_chunks`).
      num_seeds: S, the leading axis of the state and of every metric.
      logged: metrics whose per-epoch means enter the history, in this order (None: all but
        "step").
      loss_names: the metrics checked for finiteness; at one step and seed the first of them
        that is not finite is the one reported.
      max_to_keep: checkpoints kept (the newest ones).
    """

    epochs: int
    chunks_per_epoch: int
    chunk_steps: int = 1
    num_seeds: int = 1
    logged: tuple[str, ...] | None = None
    loss_names: tuple[str, ...] = ("loss",)
    max_to_keep: int = 2

    def __post_init__(self):
        for name in ("epochs", "chunks_per_epoch", "chunk_steps", "num_seeds", "max_to_keep"):
            _positive_int(name, getattr(self, name))

    @property
    def steps_per_epoch(self) -> int:
        return self.chunk_steps * self.chunks_per_epoch


@dataclasses.dataclass(frozen=True)
class Controls:
    """When to stop early: a deadline on the loop's clock, or after an epoch / a step."""

    deadline: float | None = None
    stop_after_epoch: int | None = None
    stop_after_steps: int | None = None
    # Seconds between end-of-epoch checkpoints (None: after every epoch). Checkpoints are also
    # written after the last epoch and wherever a run stops early, so resuming loses nothing
    # but the replay of the epochs since the last one (the same steps, the same numbers).
    checkpoint_interval_s: float | None = None


class Position(NamedTuple):
    """Where training is: epoch (0-based) in progress, chunks of it done, steps done in all."""

    epoch: int
    chunk: int
    step: int


class EpochEnd(NamedTuple):
    """What `Hooks.on_epoch_end` returns: history entries, and (S,) scores (lower is better)
    for model selection, or None (no selection this epoch)."""

    record: Mapping[str, Any]
    scores: Any = None


@dataclasses.dataclass(frozen=True)
class Hooks:
    """Callbacks of the loop (all optional); none of them may change the state.

    on_start(position, resumed): once, before the first chunk (after restoring, if resumed).
    on_chunk(position, metrics): after a chunk's metrics are read and checked; position is the
      one after that chunk, metrics host arrays (S, K) (progress bars).
    on_epoch_end(state, epoch) -> EpochEnd: after each epoch's last chunk, with the state after
      it and the 0-based epoch (validation).
    """

    on_start: Callable[[Position, bool], None] | None = None
    on_chunk: Callable[[Position, dict], None] | None = None
    on_epoch_end: Callable[[Any, int], EpochEnd] | None = None


@dataclasses.dataclass(frozen=True)
class LoopResult:
    """What `run` returns.

    state: the state after the last epoch. history: one record per epoch (module docstring).
    resumed_from_step: the checkpoint's step when resumed, else None. seconds: "restore"
    (managers and restore) and "first chunk" (this invocation's first call, compilation
    included). selected: with `select`, `select(state)` of each seed's best epoch (seed-stacked);
    selected_epochs: those epochs, 1-based, per seed (0: none).
    """

    state: Any
    history: list[dict]
    resumed_from_step: int | None
    seconds: dict
    selected: Any = None
    selected_epochs: list[int] | None = None


def plan_chunks(steps_per_epoch: int, max_chunk_steps: int) -> tuple[int, int]:
    """(chunk_steps, chunks_per_epoch): K is the largest divisor of steps_per_epoch up to
    max_chunk_steps, so that the chunk size changes how the steps are executed, never which steps
    are taken (an epoch of a prime number of steps runs one step per call)."""
    _positive_int("steps_per_epoch", steps_per_epoch)
    _positive_int("max_chunk_steps", max_chunk_steps)
    top = min(max_chunk_steps, steps_per_epoch)
    k = max(d for d in range(1, top + 1) if steps_per_epoch % d == 0)
    return k, steps_per_epoch // k


def check_finite(metrics: Mapping[str, Any], names: Sequence[str] = ("loss",)) -> None:
    """Raise NonFiniteLossError at the first non-finite value among the named metrics.

    Leaves (), (S,) or (S, K) (seed axis first), on the host or the device; metrics["step"] has
    the same shape and gives the step numbers. "First" orders by step, then seed, then the
    order of `names`. The message calls "loss" the total loss and "loss/<x>" the x loss.
    """
    steps = np.asarray(metrics["step"])
    found = []
    for rank, name in enumerate(names):
        if name not in metrics:
            continue
        values = np.asarray(metrics[name])
        for index in np.argwhere(~np.isfinite(values)):
            where = tuple(index)
            seed = int(where[0]) if where else None
            found.append((int(steps[where]), seed or 0, rank, seed, name, float(values[where])))
    if not found:
        return
    step, _, _, seed, name, value = min(found)
    what = "total" if name == "loss" else name.removeprefix("loss/")
    of_seed = "" if seed is None else f" of seed {seed}"
    raise NonFiniteLossError(f"non-finite {what} loss ({value}) at step {step}{of_seed}")


def run(
    state: Any,
    step: Step,
    chunks: Callable[[int], Sequence[Any]],
    *,
    config: LoopConfig,
    checkpoint_dir: str | Path,
    fingerprint: str = "",
    resume: bool = False,
    controls: Controls = Controls(),
    hooks: Hooks = Hooks(),
    select: Callable[[Any], Any] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> LoopResult:
    """Train (or resume training) `state` for config.epochs; see the module docstring.

    fingerprint: stored with every checkpoint; resuming from one with another raises
    CheckpointMismatch. select: the part of the state that model selection keeps (e.g. the
    parameters); scores come from `hooks.on_epoch_end`. clock: seconds, for the time budget
    (`controls.deadline` is on it) and the history's timings.
    Raises RunIncomplete when stopped early, NonFiniteLossError on a NaN/inf loss.
    """
    cfg, checkpoint_dir = config, Path(checkpoint_dir)
    num_seeds, k, spe = cfg.num_seeds, cfg.chunk_steps, cfg.steps_per_epoch
    t_restore = clock()
    manager = checkpoint.checkpoint_manager(
        checkpoint_dir, max_to_keep=cfg.max_to_keep, async_save=True
    )
    best_manager = (
        checkpoint.checkpoint_manager(checkpoint_dir / "best", max_to_keep=1, async_save=True)
        if select is not None
        else None
    )
    # Per seed: the lowest score so far, its epoch (1-based; 0 = none yet) and selected part.
    best_loss, best_epoch, best = np.full(num_seeds, np.inf), np.zeros(num_seeds, int), None
    history: list[dict] = []
    epoch, chunk, sums, resumed_from = 0, 0, {}, None

    def save(block: bool) -> None:
        number = epoch * spe + chunk * k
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
        checkpoint.save_checkpoint(manager, number, state, meta, block=block)
        if select is not None and best is not None:  # the selected parts so far, as of now
            meta = {"loss": best_loss.tolist(), "epoch": best_epoch.tolist()}
            checkpoint.save_checkpoint(best_manager, number, best, meta, block=block)

    def collect(pending: tuple[Mapping[str, Any], Position] | None) -> None:
        """Read one chunk's metrics (waits for that chunk), check them and add them up."""
        if pending is None:
            return
        metrics_dev, position = pending
        metrics = {n: np.asarray(v).reshape(num_seeds, k) for n, v in metrics_dev.items()}
        check_finite(metrics, cfg.loss_names)
        logged = cfg.logged if cfg.logged is not None else [n for n in metrics if n != "step"]
        for n in logged:
            if n in metrics:
                sums[n] = sums.get(n, np.zeros(num_seeds)) + metrics[n].sum(axis=1)
        if hooks.on_chunk is not None:
            hooks.on_chunk(position, metrics)

    try:
        if resume and checkpoint.latest_epoch(manager) is not None:
            state, number, meta = checkpoint.restore_checkpoint(manager, state)
            if meta.get("fingerprint") != fingerprint:
                raise CheckpointMismatch(
                    f"{checkpoint_dir}: the checkpoint was written by a different configuration"
                )
            epoch, chunk, history = int(meta["epoch"]), int(meta["chunk"]), list(meta["history"])
            sums = {n: np.asarray(v) for n, v in meta.get("sums", {}).items()}
            resumed_from = number
            if select is not None and checkpoint.latest_epoch(best_manager) is not None:
                best, _, best_meta = checkpoint.restore_checkpoint(best_manager, select(state))
                best_loss = np.asarray(best_meta["loss"], float)
                best_epoch = np.asarray(best_meta["epoch"], int)
        seconds = {"restore": clock() - t_restore, "first chunk": 0.0}
        if hooks.on_start is not None:
            hooks.on_start(
                Position(epoch, chunk, epoch * spe + chunk * k), resumed_from is not None
            )
        estimate, val_seconds, chunks_now = 0.0, 0.0, 0  # estimate: seconds per chunk
        last_save = clock()
        while epoch < cfg.epochs:
            epoch_start = clock()
            inputs = chunks(epoch)
            pending = None  # the metrics of the chunk in flight, on the device
            while chunk < cfg.chunks_per_epoch:
                t0 = clock()
                state, metrics = step(state, inputs[chunk])
                collect(pending)
                chunk += 1
                chunks_now += 1
                step_now = epoch * spe + chunk * k
                pending = (metrics, Position(epoch, chunk, step_now))
                chunk_seconds = clock() - t0
                if chunks_now == 1:
                    seconds["first chunk"] = chunk_seconds
                # The first call of an invocation compiles: its time says nothing of the next.
                estimate = chunk_seconds if chunks_now > 1 else 0.0
                stop = None
                if controls.stop_after_steps is not None and step_now >= controls.stop_after_steps:
                    stop = f"stopped after step {step_now} as requested"
                elif (
                    chunk < cfg.chunks_per_epoch
                    and controls.deadline is not None
                    # going on waits for the chunk in flight, and stopping then for one more
                    and clock() + 2.5 * estimate + val_seconds > controls.deadline
                ):
                    stop = "stopped: the time budget is nearly spent"
                if stop and chunk < cfg.chunks_per_epoch:
                    collect(pending)
                    save(block=True)
                    raise RunIncomplete(stop, epoch, step_now)
            collect(pending)
            record = {"epoch": epoch + 1, "train": {n: (v / spe).tolist() for n, v in sums.items()}}
            if hooks.on_epoch_end is not None:
                t0 = clock()
                end = hooks.on_epoch_end(state, epoch)
                record.update(end.record)
                if select is not None and end.scores is not None:
                    scores = np.asarray(end.scores, float)
                    improved = scores < best_loss
                    current = select(state)
                    # A copy, not the buffers themselves: the next step donates the state.
                    best = (
                        jax.tree.map(jnp.copy, current)
                        if best is None
                        else model_selection.keep_best(best, current, improved)
                    )
                    best_loss = np.where(improved, scores, best_loss)
                    best_epoch = np.where(improved, epoch + 1, best_epoch)
                    record["selected"] = improved.tolist()
                val_seconds = clock() - t0
            record["seconds"] = clock() - epoch_start
            history.append(record)
            epoch, chunk, sums = epoch + 1, 0, {}
            step_now = epoch * spe
            stop = None
            if epoch < cfg.epochs:
                if controls.stop_after_epoch is not None and epoch >= controls.stop_after_epoch:
                    stop = f"stopped after epoch {epoch} as requested"
                elif (
                    controls.stop_after_steps is not None and step_now >= controls.stop_after_steps
                ):
                    stop = f"stopped after step {step_now} as requested"
                elif (
                    controls.deadline is not None
                    and chunks_now
                    and clock() + 1.5 * estimate + val_seconds > controls.deadline
                ):
                    stop = "stopped: the time budget is nearly spent"
            # A checkpoint after the last epoch, before any stop, and otherwise once the interval
            # has passed: a paper-preset state is about 2 GB, and writing one after every short
            # epoch made the writes, not the steps, set the pace.
            interval = controls.checkpoint_interval_s
            due = interval is None or clock() - last_save >= interval
            if stop or epoch == cfg.epochs or due:
                save(block=False)
                last_save = clock()
            if stop:
                raise RunIncomplete(stop, epoch, step_now)
    except NonFiniteLossError as error:
        last = checkpoint.latest_epoch(manager)
        where = f"step {last}" if last is not None else "none yet"
        raise NonFiniteLossError(
            f"{error} (last good checkpoint: {where}, in {checkpoint_dir})"
        ) from error
    finally:
        for m in (manager, best_manager):
            if m is not None:
                m.wait_until_finished()
                m.close()
    selected_epochs = None if select is None else best_epoch.tolist()
    return LoopResult(state, history, resumed_from, seconds, best, selected_epochs)
