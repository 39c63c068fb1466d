"""Names, shapes and constants of the on-disk dataset format (version 1, docs/dataset.md), the
problem type every check reports, and the atomic-write and path helpers the writers share.

Import these through `data_pipeline.dataset_format`, the format's public module.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

FORMAT_NAME = "vitacphys-dataset"
FORMAT_VERSION = 1

RGB_HW3 = (90, 160, 3)
TACTILE_HW = (180, 40)
PAD_HW = (60, 40)
FINGERS = ("thumb", "index", "middle")
N_PRECONTACT = 5
QPOS_DIM = 6
PROTOCOLS = ("vertical", "shaking")
EMBODIMENTS = ("human", "robot", "human-robot-style")

OBJECTS_FILE = "objects.csv"
MANIFEST_FILE = "manifest.json"
ONTOLOGY_FILE = "ontology.json"
EPISODES_DIR = "episodes"
EPISODE_SUFFIX = ".hdf5"

ID_PATTERN = re.compile(r"^[A-Za-z0-9_-]+$")

# Required objects.csv columns, in the order they are written.
REQUIRED_COLUMNS = (
    "object_id",
    "name",
    "category",
    "mass_g_mean",
    "mass_g_std",
    "stiffness_n_per_mm_mean",
    "stiffness_n_per_mm_std",
    "friction_mean",
    "friction_std",
)
REQUIRED_FLOAT_COLUMNS = REQUIRED_COLUMNS[3:]
# Known optional columns: written after the required ones, parsed as floats (or str for ood_pair).
OPTIONAL_FLOAT_COLUMNS = (
    *(f"mass_g_{i}" for i in range(1, 6)),
    *(f"stiffness_n_per_mm_{i}" for i in range(1, 6)),
    *(f"friction_{i}" for i in range(1, 6)),
    "sim_mass_g",
    "sim_stiffness_n_per_mm",
    "sim_friction",
)
OPTIONAL_STR_COLUMNS = ("ood_pair",)

# Episode arrays: name -> (per-frame shape or full shape, dtype, leading axis is T).
ARRAY_FIELDS = ("rgb", "tactile", "precontact_rgb", "timestamps", "qpos", "action")
HDF5_PATHS = {
    "rgb": "rgb",
    "tactile": "tactile",
    "precontact_rgb": "precontact_rgb",
    "timestamps": "timestamps",
    "qpos": "observations/qpos",
    "action": "action",
}
REQUIRED_ARRAYS = ("rgb", "tactile", "precontact_rgb", "timestamps")

# Root attributes: name -> python type. format_version is added by the writer.
REQUIRED_ATTRS = {
    "episode_id": str,
    "object_id": str,
    "protocol": str,
    "embodiment": str,
    "trial": int,
    "contact_index": int,
    "fps": float,
}
OPTIONAL_ATTRS = {
    "dropped": bool,
    "over_force": bool,
    "outcome": str,
    "held_s": float,
    "judged_index": int,
    "gbar": float,
    "gbar_n": float,
}
# The grasp evaluator's verdicts (`outcome` attribute; vitacphys_jax.sim.outcomes.OUTCOMES).
OUTCOMES = ("clean", "over_force", "failure")


class Problem(NamedTuple):
    """One defect of a dataset: file (relative to the dataset folder), field, what is wrong."""

    file: str
    field: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: {self.field}: {self.message}"


class DatasetError(ValueError):
    """A dataset (or data about to be written) is invalid; `problems` lists every defect found."""

    def __init__(self, problems: Iterable[Problem]):
        self.problems = list(problems)
        lines = "\n".join(f"  {p}" for p in self.problems)
        super().__init__(f"{len(self.problems)} problem(s):\n{lines}")

    def __reduce__(self):
        # Rebuilt from the problems, not the message, when it crosses a process boundary.
        return (type(self), (self.problems,))


# ----------------------------------------------------------------------------------- paths


def episode_path(dataset_dir: str | os.PathLike, episode_id: str) -> Path:
    """Path of an episode file: `dataset_dir/episodes/<episode_id>.hdf5`."""
    if not isinstance(episode_id, str) or not ID_PATTERN.match(episode_id):
        raise ValueError(f"episode_id {episode_id!r} must match {ID_PATTERN.pattern}")
    return Path(dataset_dir) / EPISODES_DIR / f"{episode_id}{EPISODE_SUFFIX}"


def default_episode_id(object_id: str, protocol: str, trial: int, embodiment: str = "human") -> str:
    """Readable unique id `<object>-<protocol>-<trial:02d>`, plus `-<embodiment>` if not human."""
    episode_id = f"{object_id}-{protocol}-{int(trial):02d}"
    if embodiment != "human":
        episode_id += f"-{embodiment}"
    return episode_id


def list_episode_ids(dataset_dir: str | os.PathLike) -> list[str]:
    """Sorted stems of the `*.hdf5` files in `dataset_dir/episodes/` (temporary files excluded)."""
    folder = Path(dataset_dir) / EPISODES_DIR
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob(f"*{EPISODE_SUFFIX}") if not p.name.startswith("."))


# ----------------------------------------------------------------------------------- atomic writes


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and `os.replace`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def temporary_path(path: str | os.PathLike) -> Path:
    """A fresh temporary file next to `path` (hidden, so listings of finished files skip it)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def sha256_file(path: str | os.PathLike, chunk_bytes: int = 1 << 22) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()
