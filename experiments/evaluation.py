"""Window-level evaluation of S seeds at once (paper: "Metrics").

Test: every window of every test episode. Each seed has its own split, so the seeds' window lists
differ in length: each is padded to a common length (a multiple of the evaluation batch) by
repeating a window with weight 0, and the padding is dropped before the metrics. Accuracy is
episode-balanced (each window weighs 1 / windows of its episode, `metrics.table_row`).

Validation (per-epoch curves only): at most `cap` windows per episode, evenly spaced over the
episode's window end frames (deterministic, so every epoch sees the same windows).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from tqdm import tqdm

from experiments.data_prep import HostTables
from vitacphys_jax.metrics import table_row
from vitacphys_jax.windows import all_windows


def episode_windows(host: HostTables, episodes: np.ndarray, cap: int | None = None) -> dict:
    """`(M,)` episode, t of the episodes' windows: all of them, or at most `cap` per episode."""
    episodes = np.asarray(episodes, np.int64)
    if cap is None:
        w = all_windows((host.length, host.contact), episodes, batch_size=1)
        return {"episode": w["episode"], "t": w["t"]}
    parts_e, parts_t = [], []
    for e in episodes:
        c, n = int(host.contact[e]), int(host.length[e] - host.contact[e])
        k = min(cap, n)
        offsets = np.unique(np.round(np.linspace(0, n - 1, k)).astype(np.int64))
        parts_e.append(np.full(offsets.size, e))
        parts_t.append(c + offsets)
    if not parts_e:
        return {"episode": np.zeros(0, np.int32), "t": np.zeros(0, np.int32)}
    return {
        "episode": np.concatenate(parts_e).astype(np.int32),
        "t": np.concatenate(parts_t).astype(np.int32),
    }


def stack_seeds(per_seed: Sequence[dict], batch_size: int) -> dict:
    """`(S, M)` episode, t, weight: each seed's windows padded (weight 0) to a common M."""
    longest = max(w["episode"].size for w in per_seed)
    m = max(batch_size, -(-longest // batch_size) * batch_size)
    out = {
        "episode": np.zeros((len(per_seed), m), np.int32),
        "t": np.zeros((len(per_seed), m), np.int32),
        "weight": np.zeros((len(per_seed), m), np.float32),
    }
    for s, w in enumerate(per_seed):
        n = w["episode"].size
        if n == 0:
            continue
        out["episode"][s, :n], out["t"][s, :n], out["weight"][s, :n] = w["episode"], w["t"], 1.0
        out["episode"][s, n:], out["t"][s, n:] = w["episode"][0], w["t"][0]
    return out


def predict(
    eval_fn: Callable,
    states,
    dataset,
    stacked: dict,
    batch_size: int,
    progress: bool = False,
    desc: str = "evaluate",
) -> dict[str, np.ndarray]:
    """Run the seed-vmapped eval step over `(S, M)` windows; host predictions `(S, M, ...)`."""
    m = stacked["episode"].shape[1]
    chunks = []
    for start in tqdm(
        range(0, m, batch_size), desc=desc, unit="batch", disable=not progress, leave=False
    ):
        sl = slice(start, start + batch_size)
        out = eval_fn(states, dataset, stacked["episode"][:, sl], stacked["t"][:, sl])
        chunks.append(
            {
                k: np.asarray(out[k])
                for k in (
                    "mass_class",
                    "friction_class",
                    "stiffness",
                    "mass_probs",
                    "friction_probs",
                )
            }
        )
    return {k: np.concatenate([c[k] for c in chunks], axis=1) for k in chunks[0]}


def seed_rows(predictions: dict, stacked: dict, host: HostTables) -> list[dict | None]:
    """One Table II row per seed (None for a seed without windows)."""
    rows = []
    for s in range(stacked["episode"].shape[0]):
        keep = stacked["weight"][s] > 0
        if not keep.any():
            rows.append(None)
            continue
        ep = stacked["episode"][s]
        labels = {
            "mass_class": host.mass_class[ep],
            "friction_class": host.friction_class[ep],
            "stiffness": host.stiffness[ep],
            "episode": ep,
            "weight": stacked["weight"][s],
        }
        preds = {k: predictions[k][s] for k in ("mass_class", "friction_class", "stiffness")}
        rows.append(table_row(preds, labels))
    return rows


def evaluate(
    eval_fn: Callable,
    states,
    dataset,
    host: HostTables,
    episodes_per_seed: Sequence[np.ndarray],
    batch_size: int,
    *,
    cap: int | None = None,
    progress: bool = False,
    desc: str = "evaluate",
) -> tuple[list[dict | None], dict, dict]:
    """(rows per seed, predictions (S, M, ...), stacked windows (S, M)) for each seed's episodes."""
    stacked = stack_seeds([episode_windows(host, e, cap) for e in episodes_per_seed], batch_size)
    predictions = predict(eval_fn, states, dataset, stacked, batch_size, progress, desc)
    return seed_rows(predictions, stacked, host), predictions, stacked
