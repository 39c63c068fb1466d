"""Pre-contact describers: what a camera saw before contact in, a text description out.

The paper's semantic prior is written by a VLM from "the first five frames in the pre-contact
buffer" and nothing else: no tactile frame, no contact deformation, no post-contact motion, no
label. That boundary is enforced here, not left to each describer: a describer receives only a
`PreContactView`, built by `read_precontact_view` from the episode's ``/precontact_rgb`` array and
an allow-list of metadata (episode id, protocol, embodiment, trial, the object's category and its
``appearance_*`` columns). The view cannot hold anything else: its fields are fixed, its frames are
checked to be exactly five (5, 90, 160, 3) uint8 frames and made read-only, and appearance keys that
name a physical property are refused.

Two describers implement the `Describer` protocol: `SceneDescriber` (templated, from appearance
only, the default for simulated datasets; in `data_pipeline.scene_describer`) and
`OpenAICompatibleDescriber` (any OpenAI-compatible chat endpoint with image input; in
`data_pipeline.vlm_describer`). `make_describer` builds either by name.
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np

from data_pipeline import dataset_format as fmt

PRECONTACT_SHAPE = (fmt.N_PRECONTACT, *fmt.RGB_HW3)  # (5, 90, 160, 3)
# Root attributes a describer may see. contact_index, object_id, dropped and over_force are left
# out: none is visible before contact, and object_id would tell apart look-alike OOD pairs.
ALLOWED_ATTRS = ("episode_id", "protocol", "embodiment", "trial")
APPEARANCE_PREFIX = "appearance_"
# Any column naming a property, a label or simulator truth is refused even under the prefix.
_FORBIDDEN = re.compile(
    r"mass|stiff|friction|weight|sim_|label|contact|tactile|force", re.IGNORECASE
)


@dataclasses.dataclass(frozen=True)
class PreContactView:
    """Everything a describer may know about one episode.

    Attributes:
      episode_id: the episode's id (seeds templated variation).
      category: the object's coarse category (visible evidence a VLM would infer anyway).
      protocol, embodiment, trial: how the episode was recorded.
      frames: (5, 90, 160, 3) uint8, read-only: the pre-contact buffer, oldest first.
      appearance: the object's ``appearance_*`` columns (values as read from objects.csv).
    """

    episode_id: str
    category: str
    protocol: str
    embodiment: str
    trial: int
    frames: np.ndarray
    appearance: Mapping[str, object] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        frames = np.asarray(self.frames)
        if frames.shape != PRECONTACT_SHAPE or frames.dtype != np.uint8:
            raise ValueError(
                f"episode {self.episode_id}: precontact frames must be {PRECONTACT_SHAPE} uint8, "
                f"got {frames.shape} {frames.dtype}"
            )
        frames = frames.copy()
        frames.flags.writeable = False
        object.__setattr__(self, "frames", frames)
        for key in self.appearance:
            if not key.startswith(APPEARANCE_PREFIX) or _FORBIDDEN.search(key):
                raise ValueError(
                    f"episode {self.episode_id}: appearance field {key!r} is not allowed in a "
                    f"pre-contact view (only {APPEARANCE_PREFIX}* columns naming no property)"
                )
        object.__setattr__(self, "appearance", types.MappingProxyType(dict(self.appearance)))


def appearance_of(row: Mapping[str, object]) -> dict[str, object]:
    """The allowed appearance columns of one objects.csv row (empty cells dropped)."""
    return {
        k: v
        for k, v in row.items()
        if k.startswith(APPEARANCE_PREFIX) and not _FORBIDDEN.search(k) and v not in (None, "")
    }


def objects_by_id(dataset_dir: str | os.PathLike) -> dict[str, dict]:
    """objects.csv rows keyed by object_id (read once, passed to `read_precontact_view`)."""
    return {row["object_id"]: row for row in fmt.read_objects_table(dataset_dir)}


def read_precontact_view(
    dataset_dir: str | os.PathLike,
    episode_id: str,
    objects: Mapping[str, Mapping[str, object]] | None = None,
) -> PreContactView:
    """Build the view of one episode, reading only ``/precontact_rgb`` and root attributes.

    Args:
      dataset_dir: the dataset folder (docs/dataset.md).
      episode_id: an episode of it.
      objects: `objects_by_id(dataset_dir)`, to avoid re-reading objects.csv per episode.

    Raises:
      DatasetError / ValueError naming the file and field when the episode, its object row or its
      pre-contact frames are missing or malformed.
    """
    path = fmt.episode_path(dataset_dir, episode_id)
    file = f"{fmt.EPISODES_DIR}/{path.name}"
    if not path.is_file():
        raise fmt.DatasetError([fmt.Problem(file, "file", "missing")])
    episode = fmt.read_episode(path, fields=["precontact_rgb"])
    attrs = episode["attrs"]
    missing = [k for k in (*ALLOWED_ATTRS, "object_id") if k not in attrs]
    if missing:
        raise fmt.DatasetError([fmt.Problem(file, f"@{k}", "missing attribute") for k in missing])
    if attrs["episode_id"] != episode_id:
        raise fmt.DatasetError(
            [
                fmt.Problem(
                    file, "@episode_id", f"{attrs['episode_id']!r} differs from {episode_id!r}"
                )
            ]
        )
    frames = episode["precontact_rgb"]
    if frames.shape != PRECONTACT_SHAPE or frames.dtype != np.uint8:
        raise fmt.DatasetError(
            [
                fmt.Problem(
                    file,
                    "/precontact_rgb",
                    f"expected {PRECONTACT_SHAPE} uint8, got {frames.shape} {frames.dtype}",
                )
            ]
        )
    objects = objects_by_id(dataset_dir) if objects is None else objects
    row = objects.get(attrs["object_id"])
    if row is None:
        raise fmt.DatasetError(
            [
                fmt.Problem(
                    fmt.OBJECTS_FILE, "object_id", f"no row for {attrs['object_id']!r} ({file})"
                )
            ]
        )
    return PreContactView(
        episode_id=episode_id,
        category=str(row["category"]),
        protocol=str(attrs["protocol"]),
        embodiment=str(attrs["embodiment"]),
        trial=int(attrs["trial"]),
        frames=frames,
        appearance=appearance_of(row),
    )


@runtime_checkable
class Describer(Protocol):
    """Pre-contact view in, description out. ``name`` keys the description cache file."""

    name: str

    def describe(self, view: PreContactView) -> str: ...


_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def check_describer_name(name: str) -> str:
    """Describer names become file names: ``[A-Za-z0-9_.-]+``."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"describer name {name!r} must match {_NAME.pattern}")
    return name


def make_describer(name: str, **kwargs) -> Describer:
    """Build a describer by name.

    ``"scene"``: SceneDescriber(**kwargs); ``"vlm"``: OpenAICompatibleDescriber.from_env(**kwargs).
    """
    if name == "scene":
        from data_pipeline.scene_describer import SceneDescriber

        return SceneDescriber(**kwargs)
    if name == "vlm":
        from data_pipeline.vlm_describer import OpenAICompatibleDescriber

        return OpenAICompatibleDescriber.from_env(**kwargs)
    raise ValueError(f"unknown describer {name!r}; expected 'scene' or 'vlm'")


def __getattr__(name: str):
    # `from data_pipeline.describers import SceneDescriber` works too; resolved lazily because the
    # two describer modules import PreContactView from here.
    if name == "SceneDescriber":
        from data_pipeline.scene_describer import SceneDescriber

        return SceneDescriber
    if name in ("OpenAICompatibleDescriber", "VLMConfig", "VLMEndpointError"):
        from data_pipeline import vlm_describer

        return getattr(vlm_describer, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
