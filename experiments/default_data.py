"""The embedded default dataset: where it lives, and generating it on first use.

With no `--data`, the experiments use the simulated lab's default dataset
(`python -m data_pipeline.generate --preset default`), kept in a cache folder outside the
repository: `$VITACPHYS_CACHE/datasets/sim-default-v2`, or `~/.cache/vitacphys-jax/datasets/...`
when VITACPHYS_CACHE is unset. It is generated into a sibling folder `.sim-default-v2.partial`
(the generator resumes there after an interruption) and renamed into place when complete, so a
half-generated dataset is never used. Later runs reuse it, and its flow and text caches.
"""

from __future__ import annotations

import os
from pathlib import Path

# The version names the generated data: it goes up whenever the generator would write other
# episodes or labels for the same preset and seed, so that a cache of the old data is not reused
# (v2: the 72-object catalogue and the posture's own PRNG keys in `env.Lab.sample_script`).
SIM_DEFAULT = "sim-default-v2"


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


def _generate(partial: Path, preset: str, progress: bool) -> None:
    from data_pipeline import generate

    # compile_cache=False: the generator would point JAX's compilation cache into the folder
    # about to be renamed; the runner's own cache (enable_compilation_cache) is used instead.
    # One simulating process, in a worker while this process measures the labels (the episodes do
    # not depend on them): same files, about 90 s less on 2 cores. Two simulating processes cost
    # more in their own compilation than this preset's few physics batches gain (BENCHMARKS.md,
    # "The CPU generator in several processes"). Robot presets measure first (the teleoperator
    # acts on the measured labels), so they run in one process.
    generate.generate(
        partial,
        preset,
        progress=progress,
        compile_cache=False,
        measure_alongside=not preset.startswith("robot"),
    )


def ensure_dataset(
    name: str, preset: str, progress: bool = True, log=print
) -> tuple[Path, str, bool]:
    """(folder, kind, generated_now): `cache_root()/datasets/<name>`, generated with the
    simulated lab's `preset` first if it is missing (into a hidden partial folder, renamed when
    complete)."""
    target = cache_root() / "datasets" / name
    kind = f"sim-{preset}"
    if (target / "manifest.json").exists():
        return target, kind, False
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.parent / f".{target.name}.partial"
    log(f"generating the {preset} dataset into {target} (once; reused afterwards)")
    _generate(partial, preset, progress)
    if not (partial / "ontology.json").exists():
        from data_pipeline.ontology import write_ontology

        write_ontology(partial)
    os.replace(partial, target)
    return target, kind, True


def ensure_default_dataset(progress: bool = True, log=print) -> tuple[Path, str, bool]:
    """(folder, kind, generated_now): the default dataset, generated first if it is missing."""
    folder, _, generated = ensure_dataset(SIM_DEFAULT, "default", progress, log)
    return folder, "sim-default", generated
