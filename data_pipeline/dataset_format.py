"""Reading and writing the on-disk dataset format (version 1, specified in docs/dataset.md).

A dataset is a folder with `objects.csv`, one HDF5 file per episode under `episodes/`, a
`manifest.json` with checksums and, once fitted, `ontology.json`. Every write goes to a temporary
file in the destination folder and is moved into place with `os.replace`, so a reader never sees
a half-written file. Writers check shapes, dtypes and attributes first and refuse bad input with a
`DatasetError` that lists every problem with the file and the field.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from data_pipeline.dataset_layout import (  # noqa: F401  (re-exported: the format's public names)
    ARRAY_FIELDS,
    EMBODIMENTS,
    EPISODE_SUFFIX,
    EPISODES_DIR,
    FINGERS,
    FORMAT_NAME,
    FORMAT_VERSION,
    HDF5_PATHS,
    ID_PATTERN,
    MANIFEST_FILE,
    N_PRECONTACT,
    OBJECTS_FILE,
    ONTOLOGY_FILE,
    OPTIONAL_ATTRS,
    OPTIONAL_FLOAT_COLUMNS,
    OPTIONAL_STR_COLUMNS,
    PAD_HW,
    PROTOCOLS,
    QPOS_DIM,
    REQUIRED_ARRAYS,
    REQUIRED_ATTRS,
    REQUIRED_COLUMNS,
    REQUIRED_FLOAT_COLUMNS,
    RGB_HW3,
    TACTILE_HW,
    DatasetError,
    Problem,
    atomic_write_bytes,
    default_episode_id,
    episode_path,
    list_episode_ids,
    sha256_file,
    temporary_path,
)
from data_pipeline.episode_file import (  # noqa: F401
    check_episode_arrays,
    check_episode_attrs,
    read_episode,
    write_episode,
)
from data_pipeline.objects_table import (  # noqa: F401
    object_columns,
    parse_objects_table,
    read_objects_table,
    write_objects_table,
)


def manifest_files(dataset_dir: str | os.PathLike) -> list[str]:
    """Files a manifest covers, relative to the dataset folder: objects.csv and every episode."""
    files = [OBJECTS_FILE] if (Path(dataset_dir) / OBJECTS_FILE).is_file() else []
    files += [f"{EPISODES_DIR}/{e}{EPISODE_SUFFIX}" for e in list_episode_ids(dataset_dir)]
    return files


def write_manifest(dataset_dir: str | os.PathLike) -> dict:
    """Atomically write `dataset_dir/manifest.json`: format, counts, sha256 of every covered file.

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
    atomic_write_bytes(
        dataset_dir / MANIFEST_FILE, (json.dumps(manifest, indent=1) + "\n").encode()
    )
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
