"""The human-to-robot transfer dataset (paper Sec. III-F-1, Table V): Tele, H and Aug in one folder.

    python -m data_pipeline.transfer_data --robot ROBOT_DIR --human HUMAN_DIR --out DIR \\
        [--h-per-object N] [--aug-per-object N] [--seed 0]

- **Tele**: the robot teleoperation episodes of ROBOT_DIR (`generate --preset robot*`), clipped to
  what the predictor reads, the 5 pre-contact frames and 30 from the contact onset (as in the
  human episodes; the deployment loop's queue also starts at contact), `embodiment = robot`,
  with their outcome attributes (`outcome`, `dropped`, `over_force`, `held_s`, `gbar`, `gbar_n`).
- **H** (matched-action human demonstrations): for each in-distribution robot object, the
  simulated person (human embodiment) grasps it with the vertical protocol in the trials of the
  teleoperation demonstrations: each H trial draws from the key of the teleoperation trial it is
  matched to, so the object's placement and yaw, the approach (offset, duration, grasp height)
  and the hold and lift timing are that trial's; the grip is the person's own (the
  demonstrator's grip-load rule). Ids `<object>-vertical-matched-<k>`, `embodiment = human`.
- **Aug** (robot-style video): for each in-distribution robot object, its first human
  demonstrations of the vertical protocol (the keys of the human dataset's trials, so these are
  the human dataset's own trials simulated again), rendered twice from the same simulated joint
  states: with the human hand for the pre-contact frames (the describer sees the original
  scene, so the text prior is the original one, as the paper reuses the pre-contact VLM prior),
  and with the robot hand's looks for the post-contact video. The robot-looking hand is posed
  by the human joint state itself: both embodiments share one joint layout (wrist slides and
  yaw, six hand DOF and the coupled distal joints), so the human trial's qpos sets every robot
  link (the human's distal coupling, -0.85, is kept: re-coupling at the robot's -1.0 would move
  the rendered pads off the contact the tactile maps record). The tactile stream is the human
  trial's. `embodiment = human-robot-style`, attribute `source_episode_id` = the human episode.

objects.csv (the robot objects' rows) and ontology.json are the human dataset's, so that the
class boundaries and labels are the pretrained model's; ROBOT_DIR's objects must be the same
catalogue's (equal true values, checked). Its own measured labels, on which the teleoperator
acted, are not used: they differ from the human dataset's by the physics batching of the
stiffness pinches (up to about 15 % on one object of robot-default, under 1 % on most). Writes are
atomic and a rerun keeps finished episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from data_pipeline.dataset_format import (
    OBJECTS_FILE,
    DatasetError,
    Problem,
    atomic_write_bytes,
    default_episode_id,
    episode_path,
    list_episode_ids,
    read_objects_table,
    sha256_file,
    write_manifest,
    write_objects_table,
)
from data_pipeline.episode_file import read_episode
from data_pipeline.episode_writer import EpisodeWriter
from data_pipeline.generate import (
    KIND_EPISODE,
    MAX_ATTEMPTS,
    POST,
    PRE,
    Trial,
    on_gpu,
    render_trials,
)
from data_pipeline.ontology import ONTOLOGY_FILE, read_ontology
from vitacphys_jax.sim import catalogue, presets

# JAX, the MJX lab and the robot generator are imported by the functions that simulate: `--help`
# needs none of them.

HUMAN_FRAMES = presets.get("default").n_frames  # the human demonstrations' simulated span
# The simulator's true values: equal for every object of one catalogue seed. (The measured labels
# of the robot dataset differ a little: its stiffness pinches ran in other physics batches.)
LABEL_COLUMNS = ("sim_mass_g", "sim_stiffness_n_per_mm", "sim_friction")
KEPT_ATTRS = ("outcome", "dropped", "over_force", "held_s", "gbar", "gbar_n")


@dataclasses.dataclass(frozen=True)
class TransferConfig:
    """h_per_object / aug_per_object: H and Aug trials per in-distribution robot object (H trial
    k is matched to teleoperation demonstration k, so at most the robot dataset's per-object
    count is useful); seed: the catalogue seed of both datasets."""

    h_per_object: int = 2
    aug_per_object: int = 2
    seed: int = 0

    def __post_init__(self):
        for name in ("h_per_object", "aug_per_object"):
            if getattr(self, name) < 0:
                raise ValueError(f"TransferConfig: {name}={getattr(self, name)} must be >= 0")


def _check_labels(robot_dir: Path, human_dir: Path) -> list[dict]:
    """The human dataset's objects table, once the robot dataset's labels are found equal."""
    human = {r["object_id"]: r for r in read_objects_table(human_dir)}
    problems = []
    for r in read_objects_table(robot_dir):
        h = human.get(r["object_id"])
        if h is None:
            problems.append(Problem(f"{robot_dir}/{OBJECTS_FILE}", r["object_id"],
                                    f"not an object of {human_dir}"))
            continue
        for col in LABEL_COLUMNS:
            if not np.isclose(float(r[col]), float(h[col]), rtol=1e-9, atol=0.0):
                problems.append(Problem(
                    f"{robot_dir}/{OBJECTS_FILE}", f"{r['object_id']}.{col}",
                    f"{r[col]} but {h[col]} in {human_dir}: the datasets are not of one "
                    "catalogue seed",
                ))
    if problems:
        raise DatasetError(problems)
    return list(human.values())


def _write_inherited_ontology(human_dir: Path, out: Path) -> None:
    """The human dataset's class boundaries, recorded as belonging to this objects.csv (they were
    fitted on the human dataset's whole table, whose digest is kept as `inherited_from`)."""
    read_ontology(human_dir)  # current for its own table
    record = json.loads((human_dir / ONTOLOGY_FILE).read_text(encoding="utf-8"))
    record["inherited_from"] = {"objects_sha256": record["objects_sha256"],
                                "n_objects": record.get("n_objects")}
    record["objects_sha256"] = sha256_file(out / OBJECTS_FILE)
    record["method"] += "; fitted on the human dataset's objects (inherited_from), not on these"
    atomic_write_bytes(out / ONTOLOGY_FILE, (json.dumps(record, indent=1) + "\n").encode())


def clip_teleoperation(robot_dir: Path, out: Path, writer: EpisodeWriter) -> int:
    """Write each robot episode's [c - 5, c + 30) frames to `out`; returns how many were new."""
    written = 0
    for eid in list_episode_ids(robot_dir):
        if episode_path(out, eid).exists():
            continue
        ep = read_episode(episode_path(robot_dir, eid))
        attrs = ep["attrs"]
        if attrs["embodiment"] != "robot":
            raise DatasetError(
                [
                    Problem(
                        f"episodes/{eid}.hdf5",
                        "@embodiment",
                        f"{attrs['embodiment']!r}, expected 'robot' in {robot_dir}",
                    )
                ]
            )
        c = int(attrs["contact_index"])
        if c < PRE or c + POST > ep["tactile"].shape[0]:
            raise DatasetError([Problem(f"episodes/{eid}.hdf5", "@contact_index",
                                        f"{c}: needs {PRE} frames before and {POST} from it")])
        frames = slice(c - PRE, c + POST)
        kept = {k: attrs[k] for k in KEPT_ATTRS if k in attrs}
        writer.submit(
            episode_path(out, eid),
            rgb=ep["rgb"][frames],
            tactile=ep["tactile"][frames],
            precontact_rgb=ep["rgb"][c - PRE : c],
            timestamps=ep["timestamps"][frames],
            attrs={**{k: attrs[k] for k in ("episode_id", "object_id", "protocol", "embodiment",
                                            "trial", "fps")},
                   "contact_index": PRE, "source_contact_index": c, **kept},
            qpos=ep["qpos"][frames] if "qpos" in ep else None,
            action=ep["action"][frames] if "action" in ep else None,
        )
        written += 1
    return written


def _human_trials(trials, specs, seed, batch):
    """Simulate human trials (Trial keys) in padded batches, re-drawing those whose onset falls
    outside [PRE, HUMAN_FRAMES - POST] (as the generator does); yields (trial, record, onset)."""
    import jax

    from vitacphys_jax import contact
    from vitacphys_jax.sim import rollout

    pending = list(trials)
    for _ in range(MAX_ATTEMPTS):
        redraw = []
        for i in range(0, len(pending), batch):
            part = pending[i : i + batch]
            full = part + [part[-1]] * (batch - len(part))
            keys = jax.random.wrap_key_data(
                np.stack([np.asarray(jax.random.key_data(t.key(seed))) for t in full])
            )
            rec = rollout.simulate("human", [specs[t.object_index] for t in full],
                                   [t.protocol for t in full], keys, HUMAN_FRAMES)
            onset = np.asarray(contact.detect_onset(rec["tactile"]))
            for b, t in enumerate(part):
                if PRE <= onset[b] <= HUMAN_FRAMES - POST:
                    yield t, {k: v[b] for k, v in rec.items()}, int(onset[b])
                else:
                    redraw.append(dataclasses.replace(t, attempt=t.attempt + 1))
        pending = redraw
        if not pending:
            return


def _write_human(out, writer, specs, trials, seed, batch, kind: str, progress: bool) -> int:
    """Simulate and write the H ("h") or Aug ("aug") episodes not on disk yet."""
    group = 64 if on_gpu() else 8
    chunk = presets.get("default").render_chunk_gpu if on_gpu() else 1

    def eid(t):
        obj = specs[t.object_index].object_id
        if kind == "h":
            return f"{obj}-vertical-matched-{t.trial:02d}"
        return default_episode_id(obj, "vertical", t.trial, "human-robot-style")

    todo = [t for t in trials if not episode_path(out, eid(t)).exists()]
    done = 0
    simulated = list(_human_trials(todo, specs, seed, batch))
    # Rendered in groups of the generator's size: one compiled program serves every group.
    for i in tqdm(range(0, len(simulated), group), desc=kind, disable=not progress, leave=False):
        part = simulated[i : i + group]
        frames_BF = np.stack([np.arange(c - PRE, c + POST) for _, _, c in part])
        objs = [specs[t.object_index] for t, _, _ in part]
        qpos_BFq = np.stack([rec["qpos"][f] for (_, rec, _), f in zip(part, frames_BF)])
        human_rgb = render_trials("human", objs, qpos_BFq, group, chunk)
        rgb = human_rgb if kind == "h" else render_trials("robot", objs, qpos_BFq, group, chunk)
        for b, ((t, rec, _), frames) in enumerate(zip(part, frames_BF)):
            spec = objs[b]
            attrs = {"episode_id": eid(t), "object_id": spec.object_id, "protocol": "vertical",
                     "embodiment": "human" if kind == "h" else "human-robot-style",
                     "trial": t.trial, "contact_index": PRE, "fps": 30.0}
            if kind == "aug":
                attrs["source_episode_id"] = default_episode_id(spec.object_id, "vertical", t.trial)
            else:
                attrs["matched_teleoperation_trial"] = t.trial
            writer.submit(
                episode_path(out, eid(t)),
                rgb=rgb[b],
                tactile=rec["tactile"][frames],
                precontact_rgb=human_rgb[b, :PRE],
                timestamps=frames.astype(np.float64) / 30.0,
                attrs=attrs,
                qpos=rec["hand_qpos"][frames].astype(np.float32),
                action=rec["action"][frames].astype(np.float32),
            )
            done += 1
    return done


def build(robot_dir, human_dir, out_dir, config: TransferConfig = TransferConfig(),
          progress: bool = True, write_processes: int = 0) -> dict:
    """Write (or resume) the transfer dataset in `out_dir`; returns counts and times."""
    from data_pipeline.robot_episodes import KIND_TELEOP

    robot_dir, human_dir, out = Path(robot_dir), Path(human_dir), Path(out_dir)
    t0 = time.time()
    objects = _check_labels(robot_dir, human_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    robot_ids = [r["object_id"] for r in read_objects_table(robot_dir)]
    # The human dataset's rows of the robot objects (a dataset lists only objects it records),
    # and its ontology, whose class boundaries were fitted on all of its objects.
    write_objects_table(out, [r for r in objects if r["object_id"] in set(robot_ids)])
    _write_inherited_ontology(human_dir, out)
    ood = {r["object_id"] for r in objects if r.get("ood_pair")}
    specs = catalogue.make_catalogue(config.seed)
    index = {s.object_id: i for i, s in enumerate(specs)}
    missing = sorted(set(robot_ids) - set(index))
    if missing:
        raise DatasetError([Problem(f"{robot_dir}/{OBJECTS_FILE}", "object_id",
                                    f"{missing[:3]} not in the seed-{config.seed} catalogue")])
    id_objects = [o for o in robot_ids if o not in ood]
    h = [Trial(KIND_TELEOP, index[o], "vertical", k) for o in id_objects
         for k in range(config.h_per_object)]
    aug = [Trial(KIND_EPISODE, index[o], "vertical", k) for o in id_objects
           for k in range(config.aug_per_object)]
    batch = min(64 if not on_gpu() else 512, max(len(h), len(aug), 1))
    counts = {}
    with EpisodeWriter(write_processes) as writer:
        counts["tele"] = clip_teleoperation(robot_dir, out, writer)
        counts["h"] = _write_human(out, writer, specs, h, config.seed, batch, "h", progress)
        counts["aug"] = _write_human(out, writer, specs, aug, config.seed, batch, "aug", progress)
        writer.wait()
    write_manifest(out)
    counts["episodes"] = len(list_episode_ids(out))
    counts["total_s"] = time.time() - t0
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_pipeline.transfer_data",
        description="The human-to-robot transfer dataset: Tele, H and Aug episodes in one folder.",
    )
    parser.add_argument("--robot", required=True, type=Path, help="robot teleoperation dataset")
    parser.add_argument("--human", required=True, type=Path,
                        help="the human dataset the predictor was pretrained on (labels, ontology)")
    parser.add_argument("--out", required=True, type=Path, help="folder to write (resumed)")
    parser.add_argument("--h-per-object", type=int, default=TransferConfig.h_per_object)
    parser.add_argument("--aug-per-object", type=int, default=TransferConfig.aug_per_object)
    parser.add_argument("--seed", type=int, default=0, help="catalogue seed of both datasets")
    # --no-progress: the experiment scripts' spelling
    parser.add_argument("--quiet", "--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    try:
        config = TransferConfig(args.h_per_object, args.aug_per_object, args.seed)
        counts = build(args.robot, args.human, args.out, config, progress=not args.quiet)
    except (DatasetError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(
        " ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in counts.items())
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
