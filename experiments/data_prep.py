"""From a dataset folder to a device-resident dataset with flow and text features.

Order, so that a bad folder fails with the validator's messages before any derived work:
1. validation (only when flow work is pending; otherwise the loader's own validation pass
   suffices, and paper-scale runs that resume across invocations do not read the data twice);
2. the optical-flow cache (`data_pipeline.flow_cache`, skipped where complete);
3. loading (`data_pipeline.loader.load_dataset`: validates, without recomputing the checksums
   when step 1 ran, and puts frames and flows on the device);
4. the text prior (`data_pipeline.text_cache.ensure_text_features`, cached under cache/text),
   placed into the device dataset; the model's text_dim is taken from these features.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import h5py
import jax
import numpy as np

from data_pipeline.dataset_format import DatasetError, list_episode_ids, read_manifest
from data_pipeline.flow_cache import DEFAULT_FLOW, build_flow_cache, cache_file
from data_pipeline.loader import LoadedDataset, load_dataset
from data_pipeline.text_cache import encoder_fingerprint, ensure_text_features
from data_pipeline.validate import validate_dataset
from experiments.default_data import ensure_default_dataset
from experiments.run_record import PhaseTimer, sha256_file

TEXT_LENGTH_BUCKETS = (64, 128, 256)


@dataclasses.dataclass(frozen=True)
class HostTables:
    """Per-episode host copies (NumPy, (N,)) of what evaluation and splitting need."""

    length: np.ndarray
    contact: np.ndarray
    mass_class: np.ndarray
    friction_class: np.ndarray
    stiffness: np.ndarray
    object_id: np.ndarray


@dataclasses.dataclass(frozen=True)
class DataIdentity:
    """What a row's training takes from its dataset, as it enters the row's fingerprint."""

    manifest_sha256: str
    flow_key: str
    text_source: dict  # describe_text_source()
    text_dim: int

    @classmethod
    def from_record(cls, dataset: dict) -> DataIdentity:
        """From a run's record of its dataset (config.json's "dataset": PreparedData.describe()),
        so that rows can be planned again without the data (experiments.combine_runs)."""
        return cls(
            dataset["manifest_sha256"], dataset["flow_key"], dataset["text"], dataset["text_dim"]
        )


@dataclasses.dataclass(frozen=True)
class PreparedData:
    loaded: LoadedDataset  # .windows carries the text features
    host: HostTables
    dataset_dir: Path
    kind: str  # "sim-default" or "user"
    manifest_sha256: str
    text_dim: int
    text_source: dict  # describe_text_source(): describer, encoder name, what fixes the features
    generated_now: bool

    def identity(self) -> DataIdentity:
        return DataIdentity(
            self.manifest_sha256, self.loaded.flow_key, self.text_source, self.text_dim
        )

    def describe(self) -> dict:
        episodes = self.loaded.episodes
        return {
            "dir": str(self.dataset_dir),
            "kind": self.kind,
            "manifest_sha256": self.manifest_sha256,
            "episodes": len(episodes),
            "objects": len(self.loaded.objects),
            "ood_objects": sum(1 for r in self.loaded.objects if r.get("ood_pair")),
            "categories": len({r["category"] for r in self.loaded.objects}),
            "windows": int(np.sum(self.host.length - self.host.contact)),
            "flow_key": self.loaded.flow_key,
            "text": self.text_source,
            "text_dim": self.text_dim,
        }


def _flow_pending(dataset_dir: Path) -> bool:
    """True when some episode lacks a flow-cache file of the default key for its current content
    (the cache attributes of docs/dataset.md, "Flow cache")."""
    try:
        checksums = read_manifest(dataset_dir)["files"]
    except (DatasetError, KeyError, OSError):
        return True
    key = DEFAULT_FLOW.key()
    for episode_id in list_episode_ids(dataset_dir):
        path = cache_file(dataset_dir, episode_id)
        want = checksums.get(f"episodes/{episode_id}.hdf5")
        try:
            with h5py.File(path, "r") as f:
                if f.attrs.get("cache_key") != key or str(f.attrs.get("source_sha256")) != want:
                    return True
        except (OSError, ValueError):
            return True
    return False


def describe_text_source(describer: str, encoder: Path | None) -> dict:
    """Where the text features come from: the describer, the encoder's name for display, and
    what determines the features (weights checksum, pooling, lengths; no path), so that a
    run's fingerprint follows the encoder's content, not the folder it was given as."""
    features = encoder_fingerprint(encoder)
    return {
        "describer": describer,
        "encoder": features.pop("encoder"),
        "encoder_fingerprint": features,
    }


def prepare_data(
    data: Path | None,
    timer: PhaseTimer,
    *,
    describer: str = "scene",
    encoder: Path | None = None,
    flow_processes: int | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> PreparedData:
    """Resolve, validate, cache and load a dataset (see the module docstring for the order).

    Raises:
      DatasetError: the folder is not a valid dataset (every problem, with file and field).
    """
    generated_now = False
    if data is None:
        with timer("generate dataset"):
            dataset_dir, kind, generated_now = ensure_default_dataset(progress, log)
    else:
        dataset_dir, kind = Path(data), "user"
    validated_now = _flow_pending(dataset_dir)
    if validated_now:
        with timer("validate"):
            problems = validate_dataset(dataset_dir, progress=progress)
        if problems:
            raise DatasetError(problems)
        with timer("flow"):
            summary = build_flow_cache(dataset_dir, processes=flow_processes, progress=progress)
        log(
            f"flow: {summary['computed']} episodes computed, {summary['skipped']} cached "
            f"({summary['seconds']:.1f} s)"
        )
    with timer("load"):
        # Text features are added below; the loader's placeholder is one zero channel wide.
        # The load reads and checks every episode again; the checksums of files just verified
        # above are not computed twice.
        loaded = load_dataset(
            dataset_dir,
            text_dim=1,
            build_flow=False,
            checksums=not validated_now,
            progress=progress,
        )
    with timer("text features"):
        features, mask = ensure_text_features(
            dataset_dir,
            list(loaded.episodes.episode_id),
            describer=describer,
            encoder_dir=encoder,
            length_buckets=TEXT_LENGTH_BUCKETS,
            progress=progress,
        )
    windows = loaded.windows
    device = next(iter(windows.mass_class.devices()))
    windows = windows._replace(
        text=jax.device_put(np.asarray(features, np.float16), device),
        text_mask=jax.device_put(np.asarray(mask, bool), device),
    )
    loaded = dataclasses.replace(loaded, windows=windows)
    host = HostTables(
        length=np.asarray(loaded.episodes.length, np.int64),
        contact=np.asarray(loaded.episodes.contact, np.int64),
        mass_class=np.asarray(windows.mass_class),
        friction_class=np.asarray(windows.friction_class),
        stiffness=np.asarray(windows.stiffness),
        object_id=np.asarray(loaded.episodes.object_id, dtype=object),
    )
    return PreparedData(
        loaded=loaded,
        host=host,
        dataset_dir=dataset_dir,
        kind=kind,
        manifest_sha256=sha256_file(dataset_dir / "manifest.json"),
        text_dim=int(features.shape[-1]),
        text_source=describe_text_source(describer, encoder),
        generated_now=generated_now,
    )
