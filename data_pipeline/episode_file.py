"""Checking, writing and reading one episode file (`episodes/<episode_id>.hdf5`).

Import these through `data_pipeline.dataset_format`, the format's public module.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from data_pipeline.dataset_layout import (
    ARRAY_FIELDS,
    EMBODIMENTS,
    EPISODE_SUFFIX,
    EPISODES_DIR,
    FORMAT_VERSION,
    HDF5_PATHS,
    ID_PATTERN,
    N_PRECONTACT,
    OPTIONAL_ATTRS,
    OUTCOMES,
    PROTOCOLS,
    QPOS_DIM,
    REQUIRED_ARRAYS,
    REQUIRED_ATTRS,
    RGB_HW3,
    TACTILE_HW,
    DatasetError,
    Problem,
    temporary_path,
)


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
            problems.append(
                Problem(file, field, f"expected a numpy array, got {type(value).__name__}")
            )
            continue
        want = tuple(n_frames if s == "T" else s for s in shape)
        shape_text = "(" + ", ".join(str(s) for s in shape) + ")"
        if value.shape != want:
            problems.append(
                Problem(
                    file, field, f"shape {value.shape}, expected {shape_text} with T={n_frames}"
                )
            )
        if value.dtype != dtype:
            problems.append(
                Problem(file, field, f"dtype {value.dtype}, expected {np.dtype(dtype)}")
            )
            continue
        if value.dtype.kind == "f" and value.size and not np.all(np.isfinite(value)):
            problems.append(
                Problem(file, field, f"{int(np.sum(~np.isfinite(value)))} non-finite values")
            )
    if n_frames is not None and n_frames < 1:
        problems.append(Problem(file, "/rgb", "episode has no frames (T=0)"))
    stamps = arrays.get("timestamps")
    if (
        isinstance(stamps, np.ndarray)
        and stamps.ndim == 1
        and stamps.size > 1
        and np.all(np.isfinite(stamps))
        and not np.all(np.diff(stamps) > 0)
    ):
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
            Problem(
                file, "@format_version", f"{attrs['format_version']!r}, expected {FORMAT_VERSION}"
            )
        )
    for name in ("episode_id", "object_id"):
        value = attrs.get(name)
        if isinstance(value, str) and not ID_PATTERN.match(value):
            problems.append(Problem(file, f"@{name}", f"{value!r} must match {ID_PATTERN.pattern}"))
    if isinstance(attrs.get("protocol"), str) and attrs["protocol"] not in PROTOCOLS:
        problems.append(
            Problem(file, "@protocol", f"{attrs['protocol']!r}, expected one of {PROTOCOLS}")
        )
    embodiment = attrs.get("embodiment")
    if isinstance(embodiment, str) and embodiment not in EMBODIMENTS:
        problems.append(
            Problem(file, "@embodiment", f"{embodiment!r}, expected one of {EMBODIMENTS}")
        )
    outcome = attrs.get("outcome")
    if isinstance(outcome, str):
        if outcome not in OUTCOMES:
            problems.append(Problem(file, "@outcome", f"{outcome!r}, expected one of {OUTCOMES}"))
        # The verdict and the flags are one judgement: a drop fails, a clean grasp crushed nothing.
        elif attrs.get("dropped") is True and outcome != "failure":
            problems.append(Problem(file, "@outcome", f"{outcome!r} but the object was dropped"))
        elif attrs.get("over_force") is True and outcome == "clean":
            problems.append(Problem(file, "@outcome", "'clean' but over_force is set"))
        elif attrs.get("over_force") is False and outcome == "over_force":
            problems.append(Problem(file, "@outcome", "'over_force' but over_force is not set"))
    held = attrs.get("held_s")
    if isinstance(held, (int, float, np.number)) and not (math.isfinite(held) and held >= 0):
        problems.append(Problem(file, "@held_s", f"{held!r}, expected a number >= 0"))
    judged = attrs.get("judged_index")
    if (
        isinstance(judged, (int, np.integer))
        and not isinstance(judged, (bool, np.bool_))
        and (judged < -1 or (n_frames is not None and judged >= n_frames))
    ):
        problems.append(Problem(file, "@judged_index", f"{judged}, expected -1 <= j < T"))
    trial = attrs.get("trial")
    if isinstance(trial, (int, np.integer)) and trial < 0:
        problems.append(Problem(file, "@trial", f"{trial} is negative"))
    fps = attrs.get("fps")
    if isinstance(fps, (int, float, np.number)) and not (math.isfinite(fps) and fps > 0):
        problems.append(Problem(file, "@fps", f"{fps!r}, expected a positive number"))
    contact = attrs.get("contact_index")
    if (
        isinstance(contact, (int, np.integer))
        and n_frames is not None
        and not 0 <= contact < n_frames
    ):
        expected = f"{contact} out of range, expected 0 <= c < T={n_frames}"
        problems.append(Problem(file, "@contact_index", expected))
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
    arrays = {
        "rgb": rgb,
        "tactile": tactile,
        "precontact_rgb": precontact_rgb,
        "timestamps": timestamps,
    }
    if qpos is not None:
        arrays["qpos"] = qpos
    if action is not None:
        arrays["action"] = action
    problems = check_episode_arrays(arrays, file)
    n_frames = rgb.shape[0] if isinstance(rgb, np.ndarray) and rgb.ndim >= 1 else None
    attrs = {k: _python_scalar(v) for k, v in attrs.items()}
    problems += check_episode_attrs(attrs, file, n_frames)
    if isinstance(attrs.get("episode_id"), str) and attrs["episode_id"] != path.stem:
        problems.append(
            Problem(file, "@episode_id", f"{attrs['episode_id']!r} differs from file stem")
        )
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
            raise DatasetError(
                [Problem(file, "attrs", f"cannot read attributes ({error})")]
            ) from error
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
