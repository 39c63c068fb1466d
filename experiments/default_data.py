"""The embedded default dataset: where it lives, and generating it on first use.

With no `--data`, the experiments use the simulated lab's default dataset
(`python -m data_pipeline.generate --preset default`), kept in a cache folder outside the
repository: `$VITACPHYS_CACHE/datasets/sim-default-v1`, or `~/.cache/vitacphys-jax/datasets/...`
when VITACPHYS_CACHE is unset. It is generated into a sibling folder `.sim-default-v1.partial`
(the generator resumes there after an interruption) and renamed into place when complete, so a
half-generated dataset is never used. Later runs reuse it, and its flow and text caches.

Where the simulated lab is not installed, the fallback is the synthetic `small` dataset of
`data_pipeline.synthetic` (same format, simple label-correlated signals, no physics), in its own
folder `synthetic-small-v1`; the run's config.json and summary say which one was used.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from pathlib import Path

SIM_DEFAULT = "sim-default-v1"
SYNTHETIC_FALLBACK = "synthetic-small-v1"


def cache_root() -> Path:
    """`$VITACPHYS_CACHE` or `~/.cache/vitacphys-jax`."""
    env = os.environ.get("VITACPHYS_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "vitacphys-jax"


def enable_compilation_cache() -> Path:
    """Keep compiled XLA programs in `cache_root()/xla`, so that a rerun or a resumed run skips
    most compilation (JAX's persistent cache, keyed by program, backend and flags)."""
    import jax

    folder = cache_root() / "xla"
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


def simulator_available() -> bool:
    """True when the simulated lab's generator (`data_pipeline.generate`) is installed."""
    return importlib.util.find_spec("data_pipeline.generate") is not None


def default_dataset_kind() -> str:
    """ "sim-default" when the simulated lab is installed, else "synthetic-small"."""
    return "sim-default" if simulator_available() else "synthetic-small"


def default_dataset_dir() -> Path:
    name = SIM_DEFAULT if simulator_available() else SYNTHETIC_FALLBACK
    return cache_root() / "datasets" / name


def _generate(partial: Path, kind: str, progress: bool) -> None:
    if kind == "sim-default":
        from data_pipeline import generate

        # compile_cache=False: the generator would point JAX's compilation cache into the
        # folder about to be renamed; the runner's own cache (enable_compilation_cache) is used.
        generate.generate(partial, "default", progress=progress, compile_cache=False)
    else:
        from data_pipeline.synthetic import PRESETS, write_synthetic_dataset

        write_synthetic_dataset(partial, PRESETS["small"], progress=progress)


def ensure_default_dataset(progress: bool = True, log=print) -> tuple[Path, str, bool]:
    """(folder, kind, generated_now): the default dataset, generated first if it is missing."""
    target = default_dataset_dir()
    kind = default_dataset_kind()
    if (target / "manifest.json").exists():
        return target, kind, False
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.parent / f".{target.name}.partial"
    if kind == "synthetic-small":
        # The synthetic writer does not resume: start its folder afresh.
        shutil.rmtree(partial, ignore_errors=True)
        log(
            "the simulated lab (data_pipeline.generate) is not installed: "
            "using the synthetic 'small' dataset instead (no physics)"
        )
    log(f"generating the default dataset ({kind}) into {target} (once; reused afterwards)")
    _generate(partial, kind, progress)
    if not (partial / "ontology.json").exists():
        from data_pipeline.ontology import write_ontology

        write_ontology(partial)
    os.replace(partial, target)
    return target, kind, True
