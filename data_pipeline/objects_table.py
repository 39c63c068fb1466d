"""Writing and reading `objects.csv`, the one-row-per-object table of identities and labels.

Import these through `data_pipeline.dataset_format`, the format's public module.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from data_pipeline.dataset_layout import (
    ID_PATTERN,
    OBJECTS_FILE,
    OPTIONAL_FLOAT_COLUMNS,
    OPTIONAL_STR_COLUMNS,
    REQUIRED_COLUMNS,
    REQUIRED_FLOAT_COLUMNS,
    DatasetError,
    Problem,
    atomic_write_bytes,
)


def _format_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    return str(value)


def _object_id_problems(object_id: Any, i: int, seen: set) -> list[Problem]:
    """Problems of row i's object_id (pattern, uniqueness); adds it to `seen`."""
    if object_id is None:
        return []
    problems = []
    field = f"row {i + 1}.object_id"
    if not ID_PATTERN.match(str(object_id)):
        problems.append(
            Problem(OBJECTS_FILE, field, f"{object_id!r} must match {ID_PATTERN.pattern}")
        )
    if object_id in seen:
        problems.append(Problem(OBJECTS_FILE, field, f"duplicate {object_id!r}"))
    seen.add(object_id)
    return problems


def object_columns(rows: list[dict]) -> list[str]:
    """Column order: required, known optional (canonical order), then extras by first use."""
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
        problems += _object_id_problems(row.get("object_id"), i, seen)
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
    problems = [
        Problem(OBJECTS_FILE, c, "missing column") for c in REQUIRED_COLUMNS if c not in columns
    ]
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
            elif (
                column in REQUIRED_FLOAT_COLUMNS
                or column in OPTIONAL_FLOAT_COLUMNS
                or extra_is_float.get(column)
            ):
                try:
                    row[column] = float(text)
                except ValueError:
                    problems.append(Problem(OBJECTS_FILE, field, f"{text!r} is not a number"))
                    row[column] = None
            else:
                row[column] = text
        problems += _object_id_problems(row.get("object_id"), i, seen)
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
