"""What a run records about itself: software versions, device, source revision, phase times.

Written into config.json and results.json so that a table can always be traced back to the code,
the machine and the data that produced it. Also the small JSON helpers every output goes through
(atomic writes: a temporary file in the same folder, then os.replace).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


FILE_MODE = 0o666 & ~_umask()  # what open() would give; mkstemp alone gives 0600
PACKAGES = (
    "jax",
    "jaxlib",
    "flax",
    "optax",
    "orbax-checkpoint",
    "numpy",
    "opencv-python-headless",
    "h5py",
    "mujoco",
    "mujoco-mjx",
    "tokenizers",
    "safetensors",
    "vitacphys-jax",
)


def versions() -> dict[str, str | None]:
    """Installed version of each package that shapes the results (None if absent), and Python."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one), or platform's guess."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device_info() -> dict[str, Any]:
    """The JAX devices the run used, described plainly (card name, or CPU model and cores)."""
    import jax

    devices = jax.devices()
    kind = devices[0].device_kind
    backend = jax.default_backend()
    if backend == "cpu":
        label = f"CPU: {cpu_model()}, {os.cpu_count()} cores"
    else:
        label = f"{len(devices)} x {kind}" if len(devices) > 1 else kind
    return {
        "backend": backend,
        "device_kind": kind,
        "device_count": len(devices),
        "cpu_model": cpu_model(),
        "cpu_cores": os.cpu_count(),
        "label": label,
    }


def source_revision() -> dict[str, Any]:
    """The git commit of this checkout and whether it had local changes (None outside git)."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    if commit.returncode != 0:
        return {"commit": None, "dirty": None}
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def utc_now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def sha256_file(path: str | os.PathLike) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def fingerprint(payload: Any) -> str:
    """sha256 of a JSON-serialisable value (keys sorted), to tell runs apart."""
    text = json.dumps(to_jsonable(payload), sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def flatten(tree: dict, prefix: str = "") -> dict:
    """Nested dicts as one dict with dotted keys ({"model": {"head": x}} -> {"model.head": x})."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def payload_differences(before: dict, after: dict, limit: int = 8) -> str:
    """The fields in which two row payloads differ, as "field: old -> new, ..." (at most
    `limit` of them), for errors that refuse mixing rows trained with other settings."""
    a, b = flatten(to_jsonable(before)), flatten(to_jsonable(after))
    diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    return ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff[:limit])


def to_jsonable(value: Any) -> Any:
    """Dataclasses, tuples, paths and NumPy scalars/arrays as plain JSON values."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_jsonable(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):  # NumPy arrays and scalars
        return value.tolist()
    return value


def write_json(path: str | os.PathLike, value: Any) -> None:
    """Write JSON atomically (NaN is written as NaN, which Python's json reads back)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(to_jsonable(value), indent=1) + "\n")


def write_text(path: str | os.PathLike, text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, FILE_MODE)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def read_json(path: str | os.PathLike) -> Any:
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def row_folders(run: Path) -> list[Path]:
    """The row folders of a run folder: itself (one-row scripts) and its subfolders (tables)."""
    return [run, *sorted(d for d in run.iterdir() if d.is_dir())] if run.is_dir() else []


class PhaseTimer:
    """Wall time per named phase (a phase entered twice accumulates)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.start = time.monotonic()

    @contextlib.contextmanager
    def __call__(self, name: str):
        t0 = time.monotonic()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.monotonic() - t0

    def total(self) -> float:
        return time.monotonic() - self.start
