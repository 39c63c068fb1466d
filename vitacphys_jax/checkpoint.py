"""Orbax checkpoints of the (seed-stacked) train state, one per epoch, and resume from the latest.

Each checkpoint is an orbax step with an increasing number (the epoch just finished, or the global
training step when a run also checkpoints mid-epoch), holding the state pytree and a small JSON
metadata dict (e.g. the epoch, the metrics so far). Restoring needs a template
state of the same structure (e.g. a freshly initialised one): arrays come back with the template's
shapes, dtypes and shardings, so a sharded run restores sharded.

Saving can be asynchronous (`async_save=True`, `block=False`): orbax copies the arrays to host
memory before `save` returns, so the train step may donate the state's buffers right after, and
compresses and writes them in a background thread while training goes on (a paper-preset state of
3 seeds is ~2 GB; writing it took ~10 s on 2 CPU cores, time the accelerator would sit idle).
Call `manager.wait_until_finished()` before reading the folder or leaving the process.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp


def checkpoint_manager(
    directory: str | os.PathLike, *, max_to_keep: int | None = 2, async_save: bool = False
) -> ocp.CheckpointManager:
    """An orbax CheckpointManager on `directory` (created if absent), keeping the last few."""
    options = ocp.CheckpointManagerOptions(
        max_to_keep=max_to_keep, create=True, enable_async_checkpointing=async_save
    )
    return ocp.CheckpointManager(os.path.abspath(os.fspath(directory)), options=options)


def save_checkpoint(
    manager: ocp.CheckpointManager,
    number: int,
    state: Any,
    metadata: dict | None = None,
    *,
    block: bool = True,
) -> None:
    """Save `state` (and JSON-serialisable `metadata`) as checkpoint `number`.

    Overwrites an existing checkpoint of the same number. With `block` (the default) it returns
    once the checkpoint is on disk; otherwise, on an async manager, once the arrays are copied to
    host memory (a save still waits for the previous one to finish).
    """
    args = ocp.args.Composite(
        state=ocp.args.StandardSave(state), metadata=ocp.args.JsonSave(dict(metadata or {}))
    )
    manager.save(int(number), args=args, force=True)
    if block:
        manager.wait_until_finished()


def latest_epoch(manager: ocp.CheckpointManager) -> int | None:
    """The number (epoch or step) of the newest finished checkpoint, or None if there is none."""
    manager.wait_until_finished()
    return manager.latest_step()


def restore_checkpoint(
    manager: ocp.CheckpointManager, template: Any, number: int | None = None
) -> tuple[Any, int, dict] | None:
    """(state, number, metadata) of checkpoint `number` (default: the latest), or None if none.

    `template` is a state of the saved structure; its arrays fix shapes, dtypes and shardings.
    """
    manager.wait_until_finished()
    if number is None:
        number = manager.latest_step()
        if number is None:
            return None
    restored = manager.restore(
        int(number),
        args=ocp.args.Composite(
            state=ocp.args.StandardRestore(template), metadata=ocp.args.JsonRestore()
        ),
    )
    return restored["state"], int(number), dict(restored["metadata"] or {})


def read_metadata(manager: ocp.CheckpointManager, number: int) -> dict:
    """The JSON metadata of checkpoint `number`, without restoring its arrays."""
    manager.wait_until_finished()
    restored = manager.restore(
        int(number), args=ocp.args.Composite(metadata=ocp.args.JsonRestore())
    )
    return dict(restored["metadata"] or {})


def restore_host_arrays(
    manager: ocp.CheckpointManager, number: int, entries: tuple[str, ...]
) -> dict[str, Any]:
    """Some top-level entries of checkpoint `number`'s state as numpy arrays, without a template.

    The arrays come back with their saved shapes (the seed axis included) whatever the devices
    and shardings that wrote them, so that a state trained on accelerators loads on a laptop,
    and the rest of the state (e.g. the optimiser's) is neither needed nor read.
    """
    manager.wait_until_finished()
    # The manager's "state" item of `save_checkpoint` is a standard orbax pytree in <number>/state.
    path = os.path.join(os.fspath(manager.directory), str(int(number)), "state")
    with ocp.PyTreeCheckpointer() as checkpointer:
        saved = checkpointer.metadata(path).item_metadata
        missing = [e for e in entries if e not in saved]
        if missing:
            raise KeyError(f"{path}: the checkpoint's state has no {missing}")
        item = {e: saved[e] for e in entries}
        as_numpy = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), item)
        return checkpointer.restore(
            path,
            args=ocp.args.PyTreeRestore(item=item, restore_args=as_numpy, partial_restore=True),
        )
