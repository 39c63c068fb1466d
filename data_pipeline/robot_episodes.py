"""Robot teleoperation episodes of the simulated lab (`data_pipeline.generate`'s `robot*` presets).

    python -m data_pipeline.generate --out DIR --preset robot|robot-default|robot-tiny [--seed 0]

The robot objects (`vitacphys_jax.sim.robot_objects`: 40 robot-graspable objects and the 12 OOD
look-alikes) are measured with the human rig's protocols first (objects.csv, ontology.json), and
the teleoperator (`vitacphys_jax.sim.teleop`) then acts on those measured labels. Each episode is
a whole trial from the start of the approach (`teleop.trial_frames(hold_s)` frames at 30 Hz:
240 for the 5-s hold), with `contact_index` the detected onset; a trial whose onset falls before
frame 5 or after frame 24 is re-drawn with a new key (up to 3 attempts). The evaluator
(`vitacphys_jax.sim.outcomes`) classifies every trial from its recorded frames; the episode's
attributes carry the verdict (`outcome`, `dropped`, `over_force`, `held_s`) and the steady grasp
signal (`gbar`, `gbar_n`). Flagged trials are kept.

Deterministic for a seed like the human presets: each trial's key is folded from the seed and
(teleoperation, catalogue index of the object, protocol, demonstration, attempt), physics runs in
fixed padded batches, and an interrupted run resumes.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import numpy as np
from tqdm import tqdm

from data_pipeline.dataset_format import default_episode_id, episode_path
from data_pipeline.episode_writer import EpisodeWriter
from data_pipeline.generate import (
    MAX_ATTEMPTS,
    PRE,
    Trial,
    _chunks,
    _use_compile_cache,
    choose_batch,
    finish_dataset,
    measure_objects,
    on_gpu,
    render_trials,
    select_objects,
)
from data_pipeline.ontology import write_ontology
from vitacphys_jax import contact
from vitacphys_jax.sim import catalogue, outcomes, teleop

KIND_TELEOP = 2  # key kind: the robot's demonstrations draw keys of their own
MAX_ONSET = 24  # latest accepted onset frame (teleop.LEAD_FRAMES assumes it)
RENDER_GROUP_CPU, RENDER_GROUP_GPU = 8, 64  # trials rendered (and held in memory) at once


@functools.cache
def _judge_batch(config: outcomes.OutcomeConfig):
    """jit(vmap) of the evaluator over a batch of recorded trials -> `outcomes.summary` arrays."""

    @jax.jit
    def run(object_pos, wrist_pos, compression, tactile, crush_mm):
        def one(*args):
            return outcomes.summary(outcomes.scan(*args, config=config), config)

        return jax.vmap(one)(object_pos, wrist_pos, compression, tactile, crush_mm)

    return run


def verdicts(rec: dict, objs, config: outcomes.OutcomeConfig) -> dict:
    """The evaluator's summary (numpy, `(B,)` per key) of recorded trials of objects `objs`."""
    crush = np.array([min(s.crush_mm, 1e6) for s in objs], np.float32)
    out = _judge_batch(config)(
        rec["object_pos"], rec["wrist_pos"], rec["compression_m"], rec["tactile"], crush
    )
    return jax.tree_util.tree_map(np.asarray, out)


def episode_trials(specs, index, preset) -> list[Trial]:
    return [
        Trial(KIND_TELEOP, index[s.object_id], teleop.PROTOCOL, k)
        for s in specs
        for k in range(preset.trials_per_protocol)
    ]


def _episode_phase(out: Path, preset, specs, beliefs, index, seed, batch, write_processes,
                   on_episodes=lambda n: None) -> dict:
    """Simulate, judge, render and write the robot episodes not on disk yet; counts and times."""
    gpu = on_gpu()
    chunk = preset.render_chunk_gpu if gpu else preset.render_chunk_cpu
    group = min(RENDER_GROUP_GPU if gpu else RENDER_GROUP_CPU, batch)
    cfg = teleop.TeleopConfig(hold_s=preset.hold_s)
    by_index = {index[s.object_id]: (s, b) for s, b in zip(specs, beliefs)}
    trials = episode_trials(specs, index, preset)
    ids = {
        t: default_episode_id(by_index[t.object_index][0].object_id, t.protocol, t.trial, "robot")
        for t in trials
    }
    counts = {"written": 0, "skipped": 0, "dropped": 0, "over_force": 0, "redrawn": 0,
              "clean": 0, "failure": 0, "gbar_clean": []}
    physics_s = render_s = write_s = 0.0
    pending = trials
    with EpisodeWriter(write_processes) as writer:
        for _attempt in range(MAX_ATTEMPTS):
            redraw = []
            for _, chunk_trials in _chunks(pending, batch):
                base = {t: dataclasses.replace(t, attempt=0) for t in chunk_trials}
                todo = [t for t in chunk_trials if not episode_path(out, ids[base[t]]).exists()]
                counts["skipped"] += len(chunk_trials) - len(todo)
                on_episodes(len(chunk_trials) - len(todo))
                if not todo:
                    continue
                ts = time.time()
                full = list(chunk_trials) + [chunk_trials[-1]] * (batch - len(chunk_trials))
                keys = jax.random.wrap_key_data(
                    np.stack([np.asarray(jax.random.key_data(t.key(seed))) for t in full])
                )
                objs = [by_index[t.object_index][0] for t in full]
                believed = [by_index[t.object_index][1] for t in full]
                rec = teleop.simulate(objs, believed, keys, cfg)
                rec = {k: v[: len(chunk_trials)] for k, v in rec.items()}
                objs = objs[: len(chunk_trials)]
                onset = np.asarray(contact.detect_onset(rec["tactile"]))
                verdict = verdicts(rec, objs, cfg.env_config.outcome)
                physics_s += time.time() - ts
                keep = [
                    b
                    for b, t in enumerate(chunk_trials)
                    if t in todo and PRE <= onset[b] <= MAX_ONSET
                ]
                redraw += [dataclasses.replace(t, attempt=t.attempt + 1)
                           for b, t in enumerate(chunk_trials) if t in todo and b not in keep]
                for g in range(0, len(keep), group):
                    part = keep[g : g + group]
                    ts = time.time()
                    rgb = render_trials(
                        "robot", [objs[b] for b in part], rec["qpos"][part], group, chunk
                    )
                    render_s += time.time() - ts
                    ts = time.time()
                    for i, b in enumerate(part):
                        t = chunk_trials[b]
                        eid = ids[base[t]]
                        code = int(verdict["outcome"][b])
                        attrs = {
                            "episode_id": eid,
                            "object_id": objs[b].object_id,
                            "protocol": t.protocol,
                            "embodiment": "robot",
                            "trial": t.trial,
                            "contact_index": int(onset[b]),
                            "fps": 30.0,
                            "dropped": bool(verdict["dropped"][b]),
                            "over_force": bool(verdict["over_force"][b]),
                            "outcome": outcomes.OUTCOMES[code],
                            "held_s": float(verdict["held_s"][b]),
                            "judged_index": int(verdict["judged_frame"][b]),
                            "gbar": float(verdict["gbar"][b]),
                            "gbar_n": float(verdict["gbar_n"][b]),
                        }
                        writer.submit(
                            episode_path(out, eid),
                            rgb=rgb[i],
                            tactile=rec["tactile"][b],
                            precontact_rgb=rgb[i, onset[b] - PRE : onset[b]],
                            timestamps=np.arange(cfg.n_frames, dtype=np.float64) / 30.0,
                            attrs=attrs,
                            qpos=rec["hand_qpos"][b].astype(np.float32),
                            action=rec["action"][b].astype(np.float32),
                        )
                        counts["written"] += 1
                        counts["dropped"] += attrs["dropped"]
                        counts["over_force"] += code == outcomes.OVER_FORCE
                        counts["clean"] += code == outcomes.CLEAN
                        counts["failure"] += code == outcomes.FAILURE
                        if code == outcomes.CLEAN:
                            counts["gbar_clean"].append(attrs["gbar_n"])
                        on_episodes(1)
                    write_s += time.time() - ts
            counts["redrawn"] += len(redraw)
            pending = redraw
            if not pending:
                break
        ts = time.time()
        writer.wait()
        write_s += time.time() - ts
    gbar = counts.pop("gbar_clean")
    counts.update(unplaced=len(pending), physics_s=physics_s, render_s=render_s, write_s=write_s,
                  gbar_n_clean_range=[min(gbar), max(gbar)] if gbar else None)
    return counts


def generate(out_dir, preset, seed: int = 0, batch: int | None = None, progress: bool = True,
             write_figs: bool = True, compile_cache: bool = True, write_processes: int = 0) -> dict:
    """Generate (or resume) a robot teleoperation dataset in `out_dir`; a summary dict as
    `data_pipeline.generate.generate`'s, with the outcome counts (`clean`, `over_force`,
    `failure`) and the range of g-bar in newtons over clean successes."""
    out = Path(out_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    if compile_cache:
        _use_compile_cache(out)
    gpu = on_gpu()
    specs = select_objects(preset, seed)
    population = catalogue.make_catalogue(seed)
    index = {s.object_id: i for i, s in enumerate(population)}
    n_episodes = len(specs) * preset.trials_per_protocol
    b_max = preset.batch_gpu if gpu else preset.batch_cpu
    batch = batch or choose_batch([n_episodes], b_max)
    measure_batch = choose_batch([len(specs) * preset.measurement_trials], b_max)
    summary = {"preset": preset.name, "seed": seed, "device": jax.devices()[0].device_kind,
               "objects": len(specs), "batch": batch, "sim_processes": 1, "episodes": n_episodes,
               "hold_s": preset.hold_s, "frames_per_episode": teleop.trial_frames(preset.hold_s)}
    t0 = time.time()
    rows, info = measure_objects(
        out, specs, preset, seed, measure_batch, progress, population=population
    )
    summary["measure_s"] = time.time() - t0
    summary["measurements_reused"] = info["reused"]
    write_ontology(out)
    beliefs = teleop.measured_beliefs(specs, rows)
    t_episodes = time.time()
    with tqdm(total=n_episodes, desc="robot episodes", disable=not progress) as bar:
        counts = _episode_phase(out, preset, specs, beliefs, index, seed, batch, write_processes,
                                on_episodes=bar.update)
    summary.update(counts, episodes_s=time.time() - t_episodes)
    return finish_dataset(out, summary, t0, write_figs)
