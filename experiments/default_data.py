"""The embedded default dataset: where it lives, and generating it on first use.

With no `--data`, the experiments use the simulated lab's default dataset
(`python -m data_pipeline.generate --preset default`), kept in a cache folder outside the
repository: `$VITACPHYS_CACHE/datasets/sim-default-v1`, or `~/.cache/vitacphys-jax/datasets/...`
when VITACPHYS_CACHE is unset. It is generated into a sibling folder `.sim-default-v1.partial`
(the generator resumes there after an interruption) and renamed into place when complete, so a
half-generated dataset is never used. Later runs reuse it, and its flow and text caches.
"""

from __future__ import annotations

import os
from pathlib import Path

SIM_DEFAULT = "sim-default-v1"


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


def default_dataset_dir() -> Path:
    return cache_root() / "datasets" / SIM_DEFAULT


def _generate(partial: Path, progress: bool) -> None:
    from data_pipeline import generate

    # compile_cache=False: the generator would point JAX's compilation cache into the folder
    # about to be renamed; the runner's own cache (enable_compilation_cache) is used instead.
    generate.generate(partial, "default", progress=progress, compile_cache=False)


def ensure_default_dataset(progress: bool = True, log=print) -> tuple[Path, str, bool]:
    """(folder, kind, generated_now): the default dataset, generated first if it is missing."""
    target = default_dataset_dir()
    kind = "sim-default"
    if (target / "manifest.json").exists():
        return target, kind, False
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.parent / f".{target.name}.partial"
    log(f"generating the default dataset ({kind}) into {target} (once; reused afterwards)")
    _generate(partial, progress)
    if not (partial / "ontology.json").exists():
        from data_pipeline.ontology import write_ontology

        write_ontology(partial)
    os.replace(partial, target)
    return target, kind, True
