"""Robot teleoperation episodes as the grasping policy's training data and evaluation objects.

Reads a robot dataset (`python -m data_pipeline.generate --preset robot*`): every episode's wrist
RGB `(T, 90, 160, 3)`, hand joints `/observations/qpos (T, 6)`, teleoperation joint targets
`/action (T, 6)`, tactile maps `(T, 180, 40)` and its attributes (`contact_index`, `outcome`,
`gbar_n`, `object_id`), and per object the measured labels of objects.csv classed with the
dataset's fixed ontology.json (mass class, stiffness bin, friction class; 0-based), and its OOD
tag. The policy trains on clean in-distribution demonstrations only (the paper: "Teleoperation
demonstrations that are not clean successes are ... never used for training"); flagged ones stay
in the table for the teleoperation reference counts.

    episodes = read_policy_episodes(DIR)                     # host metadata, all episodes
    train, val = split_demonstrations(episodes, val_fraction=0.2, seed=0)
    data = load_policy_data(DIR, episodes, train)            # PolicyData on the device

A wrong dataset (not robot episodes, missing fields, a label outside the ontology) raises
`DatasetError` naming the file and field.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from data_pipeline.dataset_format import (
    DatasetError,
    Problem,
    episode_path,
    list_episode_ids,
    read_objects_table,
)
from data_pipeline.episode_file import read_episode
from data_pipeline.ontology import read_ontology
from vitacphys_jax.ontology import Ontology
from vitacphys_jax.policy import objective, tactile_summary


@dataclasses.dataclass(frozen=True)
class ObjectLabels:
    """Per object (sorted ids): measured means, 0-based classes / bin and the OOD pair tag."""

    object_id: tuple[str, ...]
    mass_g: np.ndarray
    stiffness: np.ndarray  # N/mm
    friction: np.ndarray
    props: np.ndarray  # (O, 3) int32: mass class, stiffness bin, friction class
    ood_pair: tuple[str, ...]  # "" for in-distribution objects

    def index(self, object_id: str) -> int:
        return self.object_id.index(object_id)

    def is_ood(self, object_id: str) -> bool:
        return bool(self.ood_pair[self.index(object_id)])


@dataclasses.dataclass(frozen=True)
class PolicyEpisodes:
    """Host metadata of a robot dataset's episodes (sorted episode ids)."""

    dataset_dir: Path
    episode_id: tuple[str, ...]
    object_id: tuple[str, ...]
    outcome: tuple[str, ...]
    length: np.ndarray  # (N,) int
    contact_index: np.ndarray  # (N,) int
    gbar_n: np.ndarray  # (N,) float, NaN where the evaluator had no full interval
    objects: ObjectLabels
    ontology: Ontology
    gbar: np.ndarray | None = None  # (N,) normalised g-bar (sum over pads of mean reading / 255)

    def __len__(self) -> int:
        return len(self.episode_id)

    @property
    def clean(self) -> np.ndarray:
        return np.array([o == "clean" for o in self.outcome])

    @property
    def ood(self) -> np.ndarray:
        return np.array([self.objects.is_ood(o) for o in self.object_id])

    def props(self, idx) -> np.ndarray:
        """(n, 3) int32 ground-truth property indices of episodes idx."""
        rows = [self.objects.index(self.object_id[i]) for i in np.asarray(idx, int)]
        return self.objects.props[rows].reshape(-1, 3)


def read_object_labels(dataset_dir: str | os.PathLike, ontology: Ontology) -> ObjectLabels:
    """objects.csv's measured means classed with the ontology (sorted by object id)."""
    rows = sorted(read_objects_table(dataset_dir), key=lambda r: r["object_id"])
    problems = []
    for r in rows:
        for col in ("mass_g_mean", "stiffness_n_per_mm_mean", "friction_mean"):
            value = r.get(col)
            if value is None or not np.isfinite(float(value)):
                problems.append(
                    Problem("objects.csv", col, f"object {r['object_id']}: a finite number needed")
                )
    if problems:
        raise DatasetError(problems)
    mass = np.array([float(r["mass_g_mean"]) for r in rows])
    stiff = np.array([float(r["stiffness_n_per_mm_mean"]) for r in rows])
    fric = np.array([float(r["friction_mean"]) for r in rows])
    props = np.stack(
        [
            np.asarray(ontology.mass_class(mass)),
            np.asarray(ontology.stiffness_bin(stiff)),
            np.asarray(ontology.friction_class(fric)),
        ],
        axis=1,
    ).astype(np.int32)
    return ObjectLabels(
        object_id=tuple(r["object_id"] for r in rows),
        mass_g=mass,
        stiffness=stiff,
        friction=fric,
        props=props,
        ood_pair=tuple(r.get("ood_pair") or "" for r in rows),
    )


def read_policy_episodes(
    dataset_dir: str | os.PathLike, ontology: Ontology | None = None
) -> PolicyEpisodes:
    """Attributes of every episode of a robot dataset, its objects' labels and its ontology.

    ontology: the class boundaries that turn objects.csv's measured labels into property
    indices (default: the dataset's own ontology.json). A predictor in the grasping loop answers
    in the ontology of its training data, so the policy's token must use that one too.
    """
    dataset_dir = Path(dataset_dir)
    ontology = read_ontology(dataset_dir) if ontology is None else ontology
    objects = read_object_labels(dataset_dir, ontology)
    ids = list_episode_ids(dataset_dir)
    if not ids:
        raise DatasetError([Problem(str(dataset_dir), "episodes", "no episode files")])
    cols: dict[str, list] = {
        k: [] for k in ("object", "outcome", "length", "contact", "gbar_n", "gbar")
    }
    problems = []
    for eid in ids:
        path = episode_path(dataset_dir, eid)
        ep = read_episode(path, ("timestamps",))
        attrs = ep["attrs"]
        file = f"episodes/{path.name}"
        if attrs.get("embodiment") != "robot":
            problems.append(
                Problem(file, "embodiment", f"'robot' expected, got {attrs.get('embodiment')!r}")
            )
            continue
        if attrs.get("object_id") not in objects.object_id:
            problems.append(
                Problem(file, "object_id", f"{attrs.get('object_id')!r} is not in objects.csv")
            )
            continue
        for name in ("outcome", "contact_index"):
            if name not in attrs:
                problems.append(Problem(file, name, "missing attribute (a robot episode's)"))
        if any(p.file == file for p in problems):
            continue
        cols["object"].append(attrs["object_id"])
        cols["outcome"].append(str(attrs["outcome"]))
        cols["length"].append(len(ep["timestamps"]))
        cols["contact"].append(int(attrs["contact_index"]))
        cols["gbar_n"].append(float(attrs.get("gbar_n", np.nan)))
        cols["gbar"].append(float(attrs.get("gbar", np.nan)))
    if problems:
        raise DatasetError(problems)
    return PolicyEpisodes(
        dataset_dir=dataset_dir,
        episode_id=tuple(ids),
        object_id=tuple(cols["object"]),
        outcome=tuple(cols["outcome"]),
        length=np.array(cols["length"], int),
        contact_index=np.array(cols["contact"], int),
        gbar_n=np.array(cols["gbar_n"], float),
        gbar=np.array(cols["gbar"], float),
        objects=objects,
        ontology=ontology,
    )


def split_demonstrations(
    episodes: PolicyEpisodes, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """(train, val) episode indices of the clean in-distribution demonstrations.

    round(val_fraction * n) of the n usable demonstrations go to validation, drawn with `seed`
    one per object in turn (objects in a random order, each object's demonstrations shuffled),
    never an object's last one, so every object keeps a demonstration for training and the
    validation frames spread over as many objects as possible (with 2 demonstrations per
    object, per-object rounding would leave validation empty).
    """
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction={val_fraction} must be in [0, 1)")
    rng = np.random.default_rng(seed)
    object_ids = np.asarray(episodes.object_id)
    usable = episodes.clean & ~episodes.ood
    pools = [
        list(rng.permutation(np.flatnonzero(usable & (object_ids == obj))))
        for obj in sorted(set(object_ids[usable]))
    ]
    n_val = round(val_fraction * int(usable.sum()))
    val: list[int] = []
    while len(val) < n_val:
        takers = [p for p in pools if len(p) > 1]
        if not takers:
            break
        for k in rng.permutation(len(takers)):
            if len(val) == n_val:
                break
            val.append(int(takers[k].pop()))
    train = [int(i) for p in pools for i in p]
    return np.sort(np.array(train, int)), np.sort(np.array(val, int))


@jax.jit
def _features(tactile_THW):
    return jax.vmap(tactile_summary.frame_features)(tactile_THW)


def load_policy_data(
    dataset_dir: str | os.PathLike,
    episodes: PolicyEpisodes,
    idx: np.ndarray,
    *,
    tactile: bool = True,
) -> objective.PolicyData:
    """The episodes `idx` as `objective.PolicyData` on the default device, padded to the
    longest (padded frames repeat nothing: `length` marks them invalid).

    tactile: also compute each frame's tactile summary features (N, T, 18), read by the
    ViTacFormer-style method.
    """
    idx = np.asarray(idx, int)
    if idx.size == 0:
        raise ValueError("load_policy_data: no episodes selected")
    t_max = int(episodes.length[idx].max())
    n = len(idx)
    rgb = np.zeros((n, t_max, 90, 160, 3), np.uint8)
    proprio = np.zeros((n, t_max, 6), np.float32)
    action = np.zeros((n, t_max, 6), np.float32)
    feats = np.zeros((n, t_max, tactile_summary.N_FEATURES), np.float32) if tactile else None
    for j, i in enumerate(idx):
        path = episode_path(dataset_dir, episodes.episode_id[i])
        ep = read_episode(path, ("rgb", "tactile", "qpos", "action"))
        file = f"episodes/{path.name}"
        for name in ("qpos", "action"):
            if name not in ep:
                raise DatasetError([Problem(file, f"/{name}", "missing (a robot episode's)")])
        t = ep["rgb"].shape[0]
        rgb[j, :t] = ep["rgb"]
        proprio[j, :t] = ep["qpos"]
        action[j, :t] = ep["action"]
        if tactile:
            feats[j, :t] = np.asarray(_features(jnp.asarray(ep["tactile"])))
    return objective.PolicyData(
        rgb=jnp.asarray(rgb),
        proprio=jnp.asarray(proprio),
        action=jnp.asarray(action),
        contact_index=jnp.asarray(episodes.contact_index[idx], jnp.int32),
        props_gt=jnp.asarray(episodes.props(idx), jnp.int32),
        length=jnp.asarray(episodes.length[idx], jnp.int32),
        tactile_features=None if feats is None else jnp.asarray(feats),
    )
