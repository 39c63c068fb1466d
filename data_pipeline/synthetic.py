"""A small, format-valid synthetic dataset with simple label-correlated signals (seeded).

For tests of the pipeline and smoke runs of the experiments, where compiling the MJX lab would
take too long. Nothing here is physics: each object gets a mass, stiffness and friction; labels are
"measured" with the real annotation protocols from simulated noisy readings (five scale readings,
five pinch force-displacement traces, five tilt angles); frames show a coloured block that a dark
"hand" reaches, squeezes (more for soft objects) and lifts (slower for heavy ones; shaken sideways
in the shaking protocol); tactile pads show blobs whose pressure grows with mass / friction and
whose area grows with softness. Visually identical OOD pairs differ only in mass.

    python -m data_pipeline.synthetic DIR [--preset tiny|small|paper] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_pipeline.dataset_format import (
    N_PRECONTACT,
    PAD_HW,
    PROTOCOLS,
    RGB_HW3,
    default_episode_id,
    episode_path,
    write_episode,
    write_manifest,
    write_objects_table,
)
from data_pipeline.ontology import write_ontology
from vitacphys_jax.annotation import friction_from_angle, measure_stiffness, trial_stats

N_TRIALS = 5


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
    n_categories: int = 3
    objects_per_category: int = 4
    n_ood_pairs: int = 1
    trials_per_protocol: int = 1
    n_frames: int = 12
    contact_min: int = 1
    contact_max: int = 3
    seed: int = 0

    def __post_init__(self):
        if self.n_categories < 1:
            raise ValueError(f"n_categories={self.n_categories} must be >= 1")
        if self.objects_per_category < 1:
            raise ValueError(f"objects_per_category={self.objects_per_category} must be >= 1")
        if not 0 <= self.n_ood_pairs <= self.n_categories:
            raise ValueError(f"n_ood_pairs={self.n_ood_pairs} must lie in [0, n_categories]")
        if self.n_objects < 3:
            raise ValueError(f"{self.n_objects} objects: the 3-class ontology needs at least 3")
        if self.trials_per_protocol < 1:
            raise ValueError(f"trials_per_protocol={self.trials_per_protocol} must be >= 1")
        if not 0 <= self.contact_min <= self.contact_max < self.n_frames:
            raise ValueError(
                f"need 0 <= contact_min={self.contact_min} <= contact_max={self.contact_max} "
                f"< n_frames={self.n_frames}"
            )

    @property
    def n_objects(self) -> int:
        return self.n_categories * self.objects_per_category + 2 * self.n_ood_pairs


PRESETS = {
    "tiny": SyntheticConfig(),
    "small": SyntheticConfig(
        n_categories=7,
        objects_per_category=5,
        trials_per_protocol=3,
        n_frames=35,
        contact_min=3,
        contact_max=6,
    ),
    "paper": SyntheticConfig(
        n_categories=7,
        objects_per_category=8,
        n_ood_pairs=2,
        trials_per_protocol=15,
        n_frames=35,
        contact_min=3,
        contact_max=6,
    ),
}


def _sample_objects(config: SyntheticConfig, rng: np.random.Generator) -> list[dict]:
    """True properties and appearance of every object (OOD pairs appended at the end)."""
    objects = []
    for c in range(config.n_categories):
        log_mass_centre = math.log(30.0) + c * math.log(600.0 / 30.0) / max(
            config.n_categories - 1, 1
        )
        colour = rng.uniform(40, 220, 3)
        for k in range(config.objects_per_category):
            objects.append(
                {
                    "category": f"cat{c}",
                    "sim_mass_g": float(np.exp(log_mass_centre + rng.normal(0, 0.6))),
                    "sim_stiffness_n_per_mm": float(np.exp(rng.uniform(np.log(0.2), np.log(20.0)))),
                    "sim_friction": float(rng.uniform(0.25, 1.4)),
                    "colour": np.clip(colour + rng.normal(0, 25, 3), 0, 255),
                    "size": float(rng.uniform(0.6, 1.0)),
                }
            )
    for p in range(config.n_ood_pairs):
        twin = dict(objects[p * config.objects_per_category])
        base = dict(twin, colour=twin["colour"].copy())
        heavy = dict(base, sim_mass_g=base["sim_mass_g"] * 4.0)
        for obj, tag in ((base, "a"), (heavy, "b")):
            objects.append(dict(obj, ood_pair=f"pair{p}", ood_member=tag))
    for i, obj in enumerate(objects):
        obj["object_id"] = f"obj{i:03d}"
        obj["name"] = f"{obj['category']} object {i}" + (
            f" (OOD {obj['ood_pair']})" if obj.get("ood_pair") else ""
        )
    return objects


def _measure(obj: dict, rng: np.random.Generator) -> dict:
    """Labels from the annotation protocols applied to simulated noisy measurements."""
    mass = obj["sim_mass_g"] + rng.normal(0, 0.05 + 0.002 * obj["sim_mass_g"], N_TRIALS)
    mass = np.round(mass, 1)  # 0.1 g scale resolution
    fs = 300.0
    time = np.arange(0, 1.5, 1 / fs)
    stiffness = []
    for _ in range(N_TRIALS):
        k = obj["sim_stiffness_n_per_mm"] * rng.uniform(0.9, 1.1)
        depth = 4.0 / (1.0 + 0.3 * k)  # stiffer objects are pinched less deeply
        x = depth * np.clip(np.sin(np.pi * time / time[-1]), 0, None) ** 1.5
        force = k * x + rng.normal(0, 0.01 * k * depth, time.size)
        stiffness.append(measure_stiffness(force, x, fs))
    angles = np.arctan(obj["sim_friction"]) + rng.normal(0, np.deg2rad(0.5), N_TRIALS)
    friction = friction_from_angle(np.clip(angles, 0.01, 1.5))
    row = {}
    for name, values in (
        ("mass_g", mass),
        ("stiffness_n_per_mm", np.array(stiffness)),
        ("friction", friction),
    ):
        row[f"{name}_mean"], row[f"{name}_std"] = trial_stats(values)
        for i, v in enumerate(values):
            row[f"{name}_{i + 1}"] = float(v)
    return row


def _episode_arrays(obj: dict, protocol: str, config: SyntheticConfig, rng: np.random.Generator):
    """rgb (T, 90, 160, 3), tactile (T, 180, 40), precontact (5, 90, 160, 3), contact index."""
    n_frames, (h, w, _) = config.n_frames, RGB_HW3
    contact = int(rng.integers(config.contact_min, config.contact_max + 1))
    mass, k, mu = obj["sim_mass_g"], obj["sim_stiffness_n_per_mm"], obj["sim_friction"]
    grip = 0.6 + (mass / 100.0) / mu  # firmer for heavier or slipperier objects
    squeeze = min(grip / (1.0 + k), 0.45)  # softer objects compress more
    frames = np.arange(-N_PRECONTACT, n_frames, dtype=np.float64)
    after = np.clip(frames - contact, 0, None)
    lift = 1.5 * after * (1.0 + 60.0 / (mass + 20.0))  # light objects rise faster
    sway = 12.0 * np.sin(after * 0.9) if protocol == "shaking" else np.zeros_like(after)
    approach = np.clip(contact - frames, 0, None)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    half_w = 22.0 * obj["size"] * (1.0 - squeeze * (after > 0))
    half_h = 18.0 * obj["size"]
    cx = w / 2 + rng.normal(0, 3) + sway
    cy = h * 0.62 - lift
    base = np.stack([60 + 0.3 * yy, 70 + 0.2 * xx, 80 + 0.1 * yy + 0.1 * xx], axis=-1)
    video = np.empty((frames.size, h, w, 3), np.float64)
    for i in range(frames.size):
        block = (np.abs(xx - cx[i]) < half_w[i]) & (np.abs(yy - cy[i]) < half_h)
        hand = (np.abs(xx - (cx[i] + half_w[i] + 6 + 4 * approach[i])) < 5) & (
            np.abs(yy - cy[i]) < 12
        )
        frame = np.where(block[..., None], obj["colour"], base)
        video[i] = np.where(hand[..., None], 25.0, frame)
    video += rng.normal(0, 3, video.shape)
    video_u8 = np.clip(np.round(video), 0, 255).astype(np.uint8)

    pad_h, pad_w = PAD_HW
    py, px = np.mgrid[0:pad_h, 0:pad_w].astype(np.float64)
    tactile = np.zeros((n_frames, 3 * pad_h, pad_w), np.float64)
    radius = 4.0 + 10.0 * squeeze + 2.0 * obj["size"]
    for t in range(contact, n_frames):
        ramp = min(1.0, (t - contact + 1) / 4.0)
        drift = 0.4 * (t - contact) / mu  # slipperier objects slide across the pad
        for finger, share in enumerate((1.0, 1.0, 0.5)):
            blob = np.exp(
                -((py - pad_h / 2 - drift) ** 2 + (px - pad_w / 2) ** 2) / (2 * radius**2)
            )
            tactile[t, finger * pad_h : (finger + 1) * pad_h] = (
                200.0 * min(grip / 6.0, 1.0) * share * ramp * blob
            )
    tactile += np.abs(rng.normal(0, 1.5, tactile.shape)) * (tactile > 1)
    tactile_u8 = np.clip(np.round(tactile), 0, 255).astype(np.uint8)
    return video_u8[N_PRECONTACT:], tactile_u8, video_u8[:N_PRECONTACT], contact


def write_synthetic_dataset(
    dataset_dir, config: SyntheticConfig = PRESETS["tiny"], *, progress: bool = False
) -> dict:
    """Write objects.csv, every episode, manifest.json and ontology.json into `dataset_dir`.

    Returns a summary dict (objects, episodes, dataset_dir).
    """
    dataset_dir = Path(dataset_dir)
    rng = np.random.default_rng(config.seed)
    objects = _sample_objects(config, rng)
    rows = []
    for obj in objects:
        row = {key: obj[key] for key in ("object_id", "name", "category")}
        row.update(_measure(obj, rng))
        row.update(
            {key: obj[key] for key in ("sim_mass_g", "sim_stiffness_n_per_mm", "sim_friction")}
        )
        row["ood_pair"] = obj.get("ood_pair")
        row.update({f"colour_{c}": float(v) for c, v in zip("rgb", obj["colour"])})
        rows.append(row)
    write_objects_table(dataset_dir, rows)
    jobs = [
        (obj, protocol, trial)
        for obj in objects
        for protocol in PROTOCOLS
        for trial in range(config.trials_per_protocol)
    ]
    for i, (obj, protocol, trial) in enumerate(
        tqdm(jobs, desc="synthetic", unit="episode", disable=not progress)
    ):
        episode_rng = np.random.default_rng([config.seed, i])
        rgb, tactile, precontact, contact = _episode_arrays(obj, protocol, config, episode_rng)
        episode_id = default_episode_id(obj["object_id"], protocol, trial)
        write_episode(
            episode_path(dataset_dir, episode_id),
            rgb=rgb,
            tactile=tactile,
            precontact_rgb=precontact,
            timestamps=np.arange(config.n_frames, dtype=np.float64) / 30.0,
            attrs={
                "episode_id": episode_id,
                "object_id": obj["object_id"],
                "protocol": protocol,
                "embodiment": "human",
                "trial": trial,
                "contact_index": contact,
                "fps": 30.0,
            },
        )
    write_manifest(dataset_dir)
    write_ontology(dataset_dir, refit=True)
    return {"objects": len(objects), "episodes": len(jobs), "dataset_dir": str(dataset_dir)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset_dir", type=Path)
    parser.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    config = dataclasses.replace(PRESETS[args.preset], seed=args.seed)
    summary = write_synthetic_dataset(args.dataset_dir, config, progress=True)
    print(
        f"wrote {summary['episodes']} episodes of {summary['objects']} objects "
        f"to {summary['dataset_dir']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
