"""Load a validated dataset folder into a device-resident `WindowDataset`.

One pass over the episode files validates them (the same checks and messages as
`python -m data_pipeline.validate`) and keeps frames c..T-1 of each; the flow cache is built for
missing episodes and read; labels come from the fixed ontology.json. An invalid dataset raises
`DatasetError` with every problem; nothing is silently dropped.

Episode order is the sorted episode ids (`dataset_format.list_episode_ids`); text features passed
in must follow that order (`LoadedDataset.episodes.episode_id`).
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_pipeline.dataset_format import DatasetError, Problem, list_episode_ids, read_objects_table
from data_pipeline.flow_cache import DEFAULT_FLOW, FlowConfig, build_flow_cache, read_episode_flow
from data_pipeline.ontology import read_ontology
from data_pipeline.splits import Split, make_split
from data_pipeline.validate import validate_dataset
from vitacphys_jax.ontology import Ontology
from vitacphys_jax.windows import (
    RGB_HW3,
    TACTILE_HW,
    TEXT_LEN,
    WindowDataset,
    layout,
    make_window_dataset,
)

DEFAULT_TEXT_DIM = 384  # MiniLM-L6 sentence width; the text engineer's features set their own D


@dataclasses.dataclass(frozen=True)
class EpisodeTable:
    """Host metadata of the loaded episodes, index i = global episode index in the WindowDataset."""

    episode_id: tuple[str, ...]
    object_id: tuple[str, ...]
    category: tuple[str, ...]
    protocol: tuple[str, ...]
    embodiment: tuple[str, ...]
    trial: np.ndarray  # (N,) int64
    length: np.ndarray  # (N,) int64, T
    contact: np.ndarray  # (N,) int64, c
    dropped: np.ndarray  # (N,) bool
    over_force: np.ndarray  # (N,) bool
    # (N,) the grasp evaluator's verdict (`outcome` attribute; "" where the episode has none)
    outcome: tuple[str, ...] = ()

    def clean(self) -> np.ndarray:
        """(N,) bool: neither flagged dropped / over-force nor judged other than "clean"."""
        outcome = np.array([o in ("", "clean") for o in self.outcome] or [True] * len(self))
        return ~self.dropped & ~self.over_force & outcome

    def __len__(self) -> int:
        return len(self.episode_id)


@dataclasses.dataclass(frozen=True)
class LoadedDataset:
    windows: WindowDataset
    episodes: EpisodeTable
    objects: list
    ontology: Ontology
    dataset_dir: Path
    flow_key: str

    def split(self, protocol: str, seed: int, ood: str = "exclude") -> Split:
        """`data_pipeline.splits.make_split` over this dataset's objects and episode order."""
        return make_split(protocol, self.objects, self.episodes.object_id, seed, ood)


def load_dataset(
    dataset_dir: str | os.PathLike,
    *,
    text: np.ndarray | None = None,
    text_mask: np.ndarray | None = None,
    text_dim: int = DEFAULT_TEXT_DIM,
    flow_config: FlowConfig = DEFAULT_FLOW,
    build_flow: bool = True,
    processes: int | None = None,
    read_processes: int | None = None,
    checksums: bool = True,
    held_out: bool = True,
    progress: bool = True,
    device=None,
) -> LoadedDataset:
    """Validate `dataset_dir`, build or read its flow cache and put everything on the device.

    Args:
      text: `(N_episodes, 257, D)` float16 text features in episode order, or None for zeros of
        width `text_dim`; text_mask: `(N_episodes, 257)` bool (all False when text is None, all
        True when text is given without a mask).
      flow_config: Farneback parameters (part of the cache key). build_flow: compute missing flow
        (else a missing cache file is an error). processes: flow worker processes.
      read_processes: worker processes that read and check the episode files (`validate_dataset`'s
        `processes`; 0 reads here). The default, `workers.default_processes()`, reads here below
        6 cores, where the workers' start-up and the pipe that brings every episode's arrays back
        cost more than they save, and in up to 8 workers above (on 16 cores the paper dataset
        loaded in 15 s with 8 workers against 38 s here; BENCHMARKS.md).
      checksums, held_out: passed to `validate_dataset`. device: target of `jax.device_put`.
    Raises:
      DatasetError with every problem of an invalid dataset, a missing ontology.json or flow.
    """
    dataset_dir = Path(dataset_dir)
    kept: dict[int, dict] = {}

    def keep(index: int, episode: dict) -> None:
        c = int(episode["attrs"]["contact_index"])
        kept[index] = {
            "rgb": episode["rgb"][c:],
            "tactile": episode["tactile"][c:],
            "T": int(episode["rgb"].shape[0]),
            "attrs": episode["attrs"],
        }

    problems = validate_dataset(
        dataset_dir,
        checksums=checksums,
        held_out=held_out,
        progress=progress,
        on_episode=keep,
        processes=read_processes,
    )
    if problems:
        raise DatasetError(problems)
    ontology = read_ontology(dataset_dir)
    objects = read_objects_table(dataset_dir)
    by_id = {r["object_id"]: r for r in objects}
    episode_ids = list_episode_ids(dataset_dir)
    n = len(episode_ids)
    attrs = [kept[i]["attrs"] for i in range(n)]
    length_N = np.array([kept[i]["T"] for i in range(n)], np.int64)
    contact_N = np.array([a["contact_index"] for a in attrs], np.int64)

    if build_flow:
        build_flow_cache(dataset_dir, flow_config, processes=processes, progress=progress)
    lay = layout(length_N, contact_N)
    rgb = (
        np.concatenate([kept[i]["rgb"] for i in range(n)])
        if n
        else np.zeros((0, *RGB_HW3), np.uint8)
    )
    tactile = (
        np.concatenate([kept[i]["tactile"] for i in range(n)])
        if n
        else np.zeros((0, *TACTILE_HW), np.uint8)
    )
    kept.clear()
    rgb_flow = np.zeros((lay.n_flow_rows, *RGB_HW3[:2], 2), np.float16)
    tactile_flow = np.zeros((lay.n_flow_rows, *TACTILE_HW, 2), np.float16)
    for i, episode_id in enumerate(
        tqdm(episode_ids, desc="flow", unit="episode", disable=not progress)
    ):
        rf, tf = read_episode_flow(
            dataset_dir, episode_id, flow_config, length=length_N[i], contact=contact_N[i]
        )
        rows = slice(lay.flow_offset[i], lay.flow_offset[i] + rf.shape[0])
        rgb_flow[rows], tactile_flow[rows] = rf, tf

    text, text_mask = _text_arrays(text, text_mask, n, text_dim)
    rows = [by_id[a["object_id"]] for a in attrs]
    mass_N = np.array([r["mass_g_mean"] for r in rows])
    friction_N = np.array([r["friction_mean"] for r in rows])
    windows = make_window_dataset(
        rgb=rgb,
        tactile=tactile,
        rgb_flow=rgb_flow,
        tactile_flow=tactile_flow,
        length=length_N,
        contact=contact_N,
        mass_class=ontology.mass_class(mass_N),
        friction_class=ontology.friction_class(friction_N),
        stiffness=np.array([r["stiffness_n_per_mm_mean"] for r in rows], np.float32),
        text=text,
        text_mask=text_mask,
        device=device,
    )
    episodes = EpisodeTable(
        episode_id=tuple(episode_ids),
        object_id=tuple(a["object_id"] for a in attrs),
        category=tuple(r["category"] for r in rows),
        protocol=tuple(a["protocol"] for a in attrs),
        embodiment=tuple(a["embodiment"] for a in attrs),
        trial=np.array([a["trial"] for a in attrs], np.int64),
        length=length_N,
        contact=contact_N,
        dropped=np.array([bool(a.get("dropped", False)) for a in attrs]),
        over_force=np.array([bool(a.get("over_force", False)) for a in attrs]),
        outcome=tuple(str(a.get("outcome", "")) for a in attrs),
    )
    return LoadedDataset(windows, episodes, objects, ontology, dataset_dir, flow_config.key())


def _text_arrays(text, text_mask, n: int, text_dim: int) -> tuple[np.ndarray, np.ndarray]:
    if text is None:
        if text_mask is not None:
            raise ValueError("text_mask given without text")
        if text_dim < 1:
            raise ValueError(f"text_dim={text_dim} must be >= 1")
        return np.zeros((n, TEXT_LEN, text_dim), np.float16), np.zeros((n, TEXT_LEN), bool)
    text = np.asarray(text)
    if text.ndim != 3 or text.shape[:2] != (n, TEXT_LEN):
        raise DatasetError(
            [Problem("text features", "shape", f"{text.shape}, expected ({n}, {TEXT_LEN}, D)")]
        )
    text_mask = np.ones((n, TEXT_LEN), bool) if text_mask is None else np.asarray(text_mask, bool)
    if text_mask.shape != (n, TEXT_LEN):
        raise DatasetError(
            [
                Problem(
                    "text features", "mask shape", f"{text_mask.shape}, expected ({n}, {TEXT_LEN})"
                )
            ]
        )
    return text.astype(np.float16), text_mask
