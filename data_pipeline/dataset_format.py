"""Reading and writing the on-disk dataset format (version 1, specified in docs/dataset.md).

A dataset is a folder with `objects.csv`, one HDF5 file per episode under `episodes/`, a
`manifest.json` with checksums and, once fitted, `ontology.json`. Every write goes to a temporary
file in the destination folder and is moved into place with `os.replace`, so a reader never sees
a half-written file. Writers check shapes, dtypes and attributes first and refuse bad input with a
`DatasetError` that lists every problem with the file and the field.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Iterable, NamedTuple

import h5py
import numpy as np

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
OPTIONAL_ATTRS = {"dropped": bool, "over_force": bool}


class Problem(NamedTuple):
    """One defect of a dataset: the file (relative to the dataset folder), the field, what is wrong."""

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


# ----------------------------------------------------------------------------------- paths


def episode_path(dataset_dir: str | os.PathLike, episode_id: str) -> Path:
    """Path of an episode file: `dataset_dir/episodes/<episode_id>.hdf5`."""
    if not isinstance(episode_id, str) or not ID_PATTERN.match(episode_id):
        raise ValueError(f"episode_id {episode_id!r} must match {ID_PATTERN.pattern}")
    return Path(dataset_dir) / EPISODES_DIR / f"{episode_id}{EPISODE_SUFFIX}"


def default_episode_id(object_id: str, protocol: str, trial: int, embodiment: str = "human") -> str:
    """A readable, unique episode id: `<object>-<protocol>-<trial:02d>` (+ `-<embodiment>` if not human)."""
    episode_id = f"{object_id}-{protocol}-{int(trial):02d}"
    if embodiment != "human":
        episode_id += f"-{embodiment}"
    return episode_id


def list_episode_ids(dataset_dir: str | os.PathLike) -> list[str]:
    """Sorted stems of the `*.hdf5` files under `dataset_dir/episodes/` (temporary files excluded)."""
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
    """A fresh temporary file name next to `path` (hidden, so listings of finished files skip it)."""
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


# ----------------------------------------------------------------------------------- episodes


def check_episode_arrays(arrays: dict[str, Any], file: str) -> list[Problem]:
    """Shape, dtype and value checks of an episode's arrays (those present in `arrays`).

    `arrays` maps field names (`rgb`, `tactile`, `precontact_rgb`, `timestamps`, `qpos`, `action`)
    to arrays; the frame count T is taken from `rgb`, else from the first array present.
    """
    problems = []
    expected = {
        "rgb": (("T", *RGB_HW3), np.uint8),
        "tactile": (("T", *TACTILE_HW), np.uint8),
        "precontact_rgb": ((N_PRECONTACT, *RGB_HW3), np.uint8),
        "timestamps": (("T",), np.float64),
        "qpos": (("T", QPOS_DIM), np.float32),
        "action": (("T", QPOS_DIM), np.float32),
    }
    n_frames = None
    for name in ("rgb", "tactile", "timestamps", "qpos", "action"):
        if name in arrays and getattr(arrays[name], "ndim", 0) >= 1:
            n_frames = int(arrays[name].shape[0])
            break
    for name, (shape, dtype) in expected.items():
        if name not in arrays:
            continue
        value = arrays[name]
        field = "/" + HDF5_PATHS[name]
        if not isinstance(value, np.ndarray):
            problems.append(Problem(file, field, f"expected a numpy array, got {type(value).__name__}"))
            continue
        want = tuple(n_frames if s == "T" else s for s in shape)
        shape_text = "(" + ", ".join(str(s) for s in shape) + ")"
        if value.shape != want:
            problems.append(
                Problem(file, field, f"shape {value.shape}, expected {shape_text} with T={n_frames}")
            )
        if value.dtype != dtype:
            problems.append(Problem(file, field, f"dtype {value.dtype}, expected {np.dtype(dtype)}"))
            continue
        if value.dtype.kind == "f" and value.size and not np.all(np.isfinite(value)):
            problems.append(Problem(file, field, f"{int(np.sum(~np.isfinite(value)))} non-finite values"))
    if n_frames is not None and n_frames < 1:
        problems.append(Problem(file, "/rgb", "episode has no frames (T=0)"))
    stamps = arrays.get("timestamps")
    if isinstance(stamps, np.ndarray) and stamps.ndim == 1 and stamps.size > 1:
        if np.all(np.isfinite(stamps)) and not np.all(np.diff(stamps) > 0):
            problems.append(Problem(file, "/timestamps", "not strictly increasing"))
    return problems


def check_episode_attrs(attrs: dict[str, Any], file: str, n_frames: int | None) -> list[Problem]:
    """Presence, type and range of an episode's root attributes."""
    problems = []
    for name, kind in {**REQUIRED_ATTRS, **OPTIONAL_ATTRS}.items():
        field = f"@{name}"
        if name not in attrs:
            if name in REQUIRED_ATTRS:
                problems.append(Problem(file, field, "missing attribute"))
            continue
        value = attrs[name]
        ok = (
            isinstance(value, str)
            if kind is str
            else isinstance(value, (bool, np.bool_))
            if kind is bool
            else isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
            if kind is int
            else isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, (bool, np.bool_))
        )
        if not ok:
            problems.append(Problem(file, field, f"{value!r} is not of type {kind.__name__}"))
    if "format_version" in attrs and attrs["format_version"] != FORMAT_VERSION:
        problems.append(
            Problem(file, "@format_version", f"{attrs['format_version']!r}, expected {FORMAT_VERSION}")
        )
    for name in ("episode_id", "object_id"):
        value = attrs.get(name)
        if isinstance(value, str) and not ID_PATTERN.match(value):
            problems.append(Problem(file, f"@{name}", f"{value!r} must match {ID_PATTERN.pattern}"))
    if isinstance(attrs.get("protocol"), str) and attrs["protocol"] not in PROTOCOLS:
        problems.append(Problem(file, "@protocol", f"{attrs['protocol']!r}, expected one of {PROTOCOLS}"))
    embodiment = attrs.get("embodiment")
    if isinstance(embodiment, str) and embodiment not in EMBODIMENTS:
        problems.append(Problem(file, "@embodiment", f"{embodiment!r}, expected one of {EMBODIMENTS}"))
    trial = attrs.get("trial")
    if isinstance(trial, (int, np.integer)) and trial < 0:
        problems.append(Problem(file, "@trial", f"{trial} is negative"))
    fps = attrs.get("fps")
    if isinstance(fps, (int, float, np.number)) and not (math.isfinite(fps) and fps > 0):
        problems.append(Problem(file, "@fps", f"{fps!r}, expected a positive number"))
    contact = attrs.get("contact_index")
    if isinstance(contact, (int, np.integer)) and n_frames is not None:
        if not 0 <= contact < n_frames:
            problems.append(
                Problem(file, "@contact_index", f"{contact} out of range, expected 0 <= c < T={n_frames}")
            )
    return problems


def _python_scalar(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray) and value.shape == ():
        return _python_scalar(value[()])
    return value


def write_episode(
    path: str | os.PathLike,
    *,
    rgb: np.ndarray,
    tactile: np.ndarray,
    precontact_rgb: np.ndarray,
    timestamps: np.ndarray,
    attrs: dict,
    qpos: np.ndarray | None = None,
    action: np.ndarray | None = None,
    compression: str | None = "gzip",
) -> None:
    """Validate and atomically write one episode file.

    Args:
      rgb: `(T, 90, 160, 3)` uint8. tactile: `(T, 180, 40)` uint8 (thumb, index, middle on H).
      precontact_rgb: `(5, 90, 160, 3)` uint8. timestamps: `(T,)` float64, strictly increasing.
      attrs: the root attributes of docs/dataset.md (`format_version` is added); `episode_id` must
        equal the file stem.
      qpos, action: optional `(T, 6)` float32 (ACT key names `/observations/qpos`, `/action`).
      compression: HDF5 filter for the frame arrays ("gzip" level 4, or None).
    Raises:
      DatasetError listing every problem; nothing is written then.
    """
    path = Path(path)
    file = f"{EPISODES_DIR}/{path.name}"
    arrays = {"rgb": rgb, "tactile": tactile, "precontact_rgb": precontact_rgb, "timestamps": timestamps}
    if qpos is not None:
        arrays["qpos"] = qpos
    if action is not None:
        arrays["action"] = action
    problems = check_episode_arrays(arrays, file)
    n_frames = rgb.shape[0] if isinstance(rgb, np.ndarray) and rgb.ndim >= 1 else None
    attrs = {k: _python_scalar(v) for k, v in attrs.items()}
    problems += check_episode_attrs(attrs, file, n_frames)
    if isinstance(attrs.get("episode_id"), str) and attrs["episode_id"] != path.stem:
        problems.append(Problem(file, "@episode_id", f"{attrs['episode_id']!r} differs from file stem"))
    if path.suffix != EPISODE_SUFFIX:
        problems.append(Problem(file, "path", f"suffix must be {EPISODE_SUFFIX}"))
    if problems:
        raise DatasetError(problems)

    tmp = temporary_path(path)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = FORMAT_VERSION
            for name, value in attrs.items():
                f.attrs[name] = value
            for name, value in arrays.items():
                frame_array = value.ndim >= 3
                f.create_dataset(
                    HDF5_PATHS[name],
                    data=value,
                    chunks=(1, *value.shape[1:]) if frame_array and value.shape[0] else None,
                    compression=compression if frame_array else None,
                    compression_opts=4 if frame_array and compression == "gzip" else None,
                )
        os.replace(tmp, path)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def read_episode(path: str | os.PathLike, fields: Iterable[str] | None = None) -> dict:
    """Read an episode file.

    Args:
      path: the `.hdf5` file.
      fields: array names to read (subset of `rgb`, `tactile`, `precontact_rgb`, `timestamps`,
        `qpos`, `action`); None reads all present. Pass `()` to read the attributes only.
    Returns:
      dict of numpy arrays by field name (optional fields only when present) plus `"attrs"`, a dict
      of Python scalars.
    Raises:
      DatasetError naming the file and field when the file cannot be opened, a requested required
      array is missing, or data cannot be read (for example a truncated file).
    """
    path = Path(path)
    file = f"{EPISODES_DIR}/{path.name}"
    wanted = ARRAY_FIELDS if fields is None else tuple(fields)
    unknown = [name for name in wanted if name not in HDF5_PATHS]
    if unknown:
        raise ValueError(f"unknown episode fields {unknown}; known: {ARRAY_FIELDS}")
    out: dict[str, Any] = {}
    try:
        f = h5py.File(path, "r")
    except (OSError, ValueError) as error:
        raise DatasetError([Problem(file, "file", f"cannot open HDF5 file ({error})")]) from error
    with f:
        try:
            out["attrs"] = {name: _python_scalar(value) for name, value in f.attrs.items()}
        except (OSError, ValueError, KeyError) as error:
            raise DatasetError([Problem(file, "attrs", f"cannot read attributes ({error})")]) from error
        problems = []
        for name in wanted:
            key = HDF5_PATHS[name]
            try:
                if key not in f:
                    if name in REQUIRED_ARRAYS:
                        problems.append(Problem(file, "/" + key, "missing dataset"))
                    continue
                out[name] = f[key][()]
            except (OSError, ValueError, KeyError, TypeError, RuntimeError) as error:
                problems.append(Problem(file, "/" + key, f"cannot read data ({error})"))
    if problems:
        raise DatasetError(problems)
    return out


# ----------------------------------------------------------------------------------- objects.csv


def _format_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    return str(value)


def object_columns(rows: list[dict]) -> list[str]:
    """Column order: required, then known optional (in canonical order), then extras by first use."""
    present = []
    for row in rows:
        for key in row:
            if key not in present:
                present.append(key)
    known = [c for c in (*OPTIONAL_FLOAT_COLUMNS, *OPTIONAL_STR_COLUMNS) if c in present]
    extra = [c for c in present if c not in REQUIRED_COLUMNS and c not in known]
    return [*REQUIRED_COLUMNS, *known, *extra]


def write_objects_table(dataset_dir: str | os.PathLike, rows: list[dict]) -> None:
    """Atomically write `dataset_dir/objects.csv` from one dict per object.

    Required columns come first in the order of docs/dataset.md; optional and extra columns follow
    and are kept. Floats are written with `repr` so they read back bit-identical; None is empty.
    Raises DatasetError if a row lacks a required column or an id is malformed or duplicated.
    """
    problems = []
    seen = set()
    for i, row in enumerate(rows):
        for column in REQUIRED_COLUMNS:
            if row.get(column) is None or row.get(column) == "":
                problems.append(Problem(OBJECTS_FILE, f"row {i + 1}.{column}", "missing value"))
        object_id = row.get("object_id")
        if object_id is not None:
            if not ID_PATTERN.match(str(object_id)):
                problems.append(
                    Problem(OBJECTS_FILE, f"row {i + 1}.object_id", f"{object_id!r} must match {ID_PATTERN.pattern}")
                )
            if object_id in seen:
                problems.append(Problem(OBJECTS_FILE, f"row {i + 1}.object_id", f"duplicate {object_id!r}"))
            seen.add(object_id)
    if problems:
        raise DatasetError(problems)
    columns = object_columns(rows)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_format_cell(row.get(column)) for column in columns])
    atomic_write_bytes(Path(dataset_dir) / OBJECTS_FILE, buffer.getvalue().encode("utf-8"))


def parse_objects_table(dataset_dir: str | os.PathLike) -> tuple[list[dict], list[Problem]]:
    """Read `dataset_dir/objects.csv` leniently: (typed rows, every problem found).

    Typing as in `read_objects_table`; a cell that cannot be parsed becomes None and is reported.
    Also reports malformed and duplicate object ids and rows with more cells than the header.
    """
    path = Path(dataset_dir) / OBJECTS_FILE
    if not path.is_file():
        return [], [Problem(OBJECTS_FILE, "file", "missing")]
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            columns = list(reader.fieldnames or [])
            raw_rows = list(reader)
    except (UnicodeDecodeError, csv.Error) as error:
        return [], [Problem(OBJECTS_FILE, "file", f"not a UTF-8 CSV ({error})")]
    problems = [Problem(OBJECTS_FILE, c, "missing column") for c in REQUIRED_COLUMNS if c not in columns]
    if problems:
        return [], problems
    known = REQUIRED_COLUMNS + OPTIONAL_FLOAT_COLUMNS + OPTIONAL_STR_COLUMNS
    extra_is_float = {}
    for column in (c for c in columns if c not in known):
        cells = [r[column].strip() for r in raw_rows if (r.get(column) or "").strip()]
        try:
            [float(c) for c in cells]
            extra_is_float[column] = bool(cells)
        except ValueError:
            extra_is_float[column] = False
    rows, seen = [], set()
    for i, raw in enumerate(raw_rows):
        row: dict[str, Any] = {}
        if None in raw:
            problems.append(Problem(OBJECTS_FILE, f"row {i + 1}", "more cells than header columns"))
        for column in columns:
            text = (raw.get(column) or "").strip()
            field = f"row {i + 1}.{column}"
            if column in REQUIRED_COLUMNS and text == "":
                problems.append(Problem(OBJECTS_FILE, field, "missing value"))
                row[column] = None
            elif text == "":
                row[column] = None
            elif column in REQUIRED_FLOAT_COLUMNS or column in OPTIONAL_FLOAT_COLUMNS or extra_is_float.get(column):
                try:
                    row[column] = float(text)
                except ValueError:
                    problems.append(Problem(OBJECTS_FILE, field, f"{text!r} is not a number"))
                    row[column] = None
            else:
                row[column] = text
        object_id = row.get("object_id")
        if object_id is not None:
            if not ID_PATTERN.match(object_id):
                problems.append(
                    Problem(OBJECTS_FILE, f"row {i + 1}.object_id", f"{object_id!r} must match {ID_PATTERN.pattern}")
                )
            if object_id in seen:
                problems.append(Problem(OBJECTS_FILE, f"row {i + 1}.object_id", f"duplicate {object_id!r}"))
            seen.add(object_id)
        rows.append(row)
    return rows, problems


def read_objects_table(dataset_dir: str | os.PathLike) -> list[dict]:
    """Read `dataset_dir/objects.csv` into typed dicts, one per object, in file order.

    Required and known float columns become floats; empty optional cells become None; `ood_pair`
    stays a string (None when empty). An extra column becomes float when every non-empty cell of it
    parses as a float, otherwise it stays a string.
    Raises DatasetError listing every missing column, empty required cell, unparsable number and
    bad or duplicate id.
    """
    rows, problems = parse_objects_table(dataset_dir)
    if problems:
        raise DatasetError(problems)
    return rows


# ----------------------------------------------------------------------------------- manifest


def manifest_files(dataset_dir: str | os.PathLike) -> list[str]:
    """Files a manifest covers, relative to the dataset folder: objects.csv and every episode."""
    files = [OBJECTS_FILE] if (Path(dataset_dir) / OBJECTS_FILE).is_file() else []
    files += [f"{EPISODES_DIR}/{e}{EPISODE_SUFFIX}" for e in list_episode_ids(dataset_dir)]
    return files


def write_manifest(dataset_dir: str | os.PathLike) -> dict:
    """Atomically write `dataset_dir/manifest.json` (format, counts, sha256 of objects.csv and episodes).

    ontology.json and cache/ are derived data and are not covered: ontology.json records the
    checksum of the objects.csv it was fitted on instead. Returns the manifest dict.
    """
    dataset_dir = Path(dataset_dir)
    files = manifest_files(dataset_dir)
    n_objects = len(read_objects_table(dataset_dir)) if OBJECTS_FILE in files else 0
    manifest = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "counts": {"objects": n_objects, "episodes": len(files) - (OBJECTS_FILE in files)},
        "files": {name: sha256_file(dataset_dir / name) for name in files},
    }
    atomic_write_bytes(dataset_dir / MANIFEST_FILE, (json.dumps(manifest, indent=1) + "\n").encode())
    return manifest


def read_manifest(dataset_dir: str | os.PathLike) -> dict:
    """Parse `dataset_dir/manifest.json`; DatasetError if it is missing or not valid JSON."""
    path = Path(dataset_dir) / MANIFEST_FILE
    if not path.is_file():
        raise DatasetError([Problem(MANIFEST_FILE, "file", "missing (run write_manifest)")])
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError([Problem(MANIFEST_FILE, "file", f"not valid JSON ({error})")]) from error
