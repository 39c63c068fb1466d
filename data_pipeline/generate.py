"""Generate a simulated ViTacPhys dataset with the MJX lab.

    python -m data_pipeline.generate --out DIR
        [--preset default|paper|tiny|robot|robot-default|robot-tiny] [--seed 0]

Writes DIR in the format of docs/dataset.md: objects.csv with labels from the simulated
measurement protocols (and the simulator's true values), one HDF5 file per human demonstration
(or, for the `robot*` presets, per robot teleoperation trial: `data_pipeline.robot_episodes`),
ontology.json, manifest.json, and two figures (label distributions, contact sheet).

Deterministic for a seed: every trial draws its randomness from a key folded from the seed and
the trial's identity, and physics runs in fixed batches of trials, so an interrupted run resumes
(finished episode files are kept; writes are atomic) and produces the same files as an
uninterrupted one. Physics and rendering run batched under jit(vmap) on the default JAX device
(a GPU when there is one); on the CPU, `--sim-processes N` shares the physics batches out to N
processes, which write the same files.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from concurrent.futures import wait as futures_wait
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from data_pipeline import figures, validate
from data_pipeline.dataset_format import (
    OBJECTS_FILE,
    DatasetError,
    Problem,
    atomic_write_bytes,
    default_episode_id,
    episode_path,
    list_episode_ids,
    read_objects_table,
    write_manifest,
    write_objects_table,
)
from data_pipeline.episode_writer import EpisodeWriter
from data_pipeline.ontology import write_ontology
from data_pipeline.workers import default_processes, spawn_pool
from vitacphys_jax.sim import catalogue, presets

if TYPE_CHECKING:
    import jax

# JAX and the MJX lab are imported by the functions that simulate: `--help` (and the presets'
# names it lists) needs neither.

PRE, POST = 5, 30  # frames kept before the detected contact onset, and from it on
MAX_ATTEMPTS = 3  # a trial whose onset falls outside the simulated span is re-drawn
# A pinch whose fit fails (on stiff objects the compression nears the marker noise and the slope
# can come out non-positive) is repeated with a new draw, as a lab repeats such a trial.
PINCH_ATTEMPTS = 5
KIND_EPISODE, KIND_PINCH = 0, 1
CALIBRATION_FILE = "cache/sim/tactile_calibration.json"


@dataclasses.dataclass(frozen=True)
class Trial:
    kind: int  # KIND_EPISODE or KIND_PINCH
    object_index: int
    protocol: str  # vertical | shaking | pinch
    trial: int
    attempt: int = 0

    def key(self, seed: int) -> jax.Array:
        import jax

        from vitacphys_jax.sim import env as env_lib

        k = jax.random.key(seed)
        for v in (
            self.kind,
            self.object_index,
            env_lib.PROTOCOLS.index(self.protocol),
            self.trial,
            self.attempt,
        ):
            k = jax.random.fold_in(k, v)
        return k


def select_objects(preset: presets.GeneratorPreset, seed: int):
    if preset.embodiment == "robot":
        from vitacphys_jax.sim import robot_objects

        specs = robot_objects.robot_objects(seed)
    else:
        specs = catalogue.make_catalogue(seed)
    if preset.per_category is not None:
        specs = catalogue.subset(specs, preset.per_category)
    if preset.max_objects is not None:
        specs = specs[: preset.max_objects]
    return tuple(specs)


def on_gpu() -> bool:
    import jax

    return jax.default_backend() not in ("cpu",)


def _chunks(items, size):
    for i in range(0, len(items), size):
        yield i // size, items[i : i + size]


def shard_owns(batch_index: int, attempt: int, shard: int, n_shards: int) -> bool:
    """Whether shard `shard` of `n_shards` simulates the first attempt's physics batch
    `batch_index` (dealt round robin); re-draws (attempt > 0) stay with the shard that drew them."""
    return attempt > 0 or batch_index % n_shards == shard


def _run_batch(embodiment, specs, trials, seed, batch, n_frames):
    """Simulate trials (padded to `batch` with copies of the last one); numpy records."""
    import jax

    from vitacphys_jax.sim import rollout

    pad = batch - len(trials)
    full = list(trials) + [trials[-1]] * pad
    keys = jax.random.wrap_key_data(
        np.stack([np.asarray(jax.random.key_data(t.key(seed))) for t in full])
    )
    objs = [specs[t.object_index] for t in full]
    rec = rollout.simulate(embodiment, objs, [t.protocol for t in full], keys, n_frames)
    return {k: v[: len(trials)] for k, v in rec.items()}, objs[: len(trials)]


def choose_batch(counts: list[int], b_max: int) -> int:
    """The batch size <= b_max that wastes the fewest padded trials over phases of `counts`
    trials (one compiled physics program serves every phase, so all share one size)."""
    best = None
    for b in range(b_max, max(b_max // 2, 1) - 1, -1):
        waste = sum(-(-n // b) * b - n for n in counts if n)
        if best is None or waste < best[0]:
            best = (waste, b)
    return best[1]


def render_trials(embodiment, objs, qpos_BFq, group: int, chunk: int) -> np.ndarray:
    """Render trials in fixed groups of `group` (padding the last) so one program serves all."""
    from vitacphys_jax.sim import rollout

    out = []
    for i in range(0, len(objs), group):
        part_objs = list(objs[i : i + group])
        part_q = qpos_BFq[i : i + group]
        n = len(part_objs)
        if n < group:
            part_objs += [part_objs[-1]] * (group - n)
            part_q = np.concatenate([part_q, np.repeat(part_q[-1:], group - n, axis=0)])
        out.append(rollout.render(embodiment, part_objs, part_q, chunk)[:n])
    return np.concatenate(out)


def _outcome(rec: dict, b: int, c: int, spec) -> tuple[bool, bool]:
    """(dropped, over_force) of trial b over its stored clip [c - PRE, c + POST)."""
    end = c + POST - 1
    wrist = rec["wrist_pos"][b, :, :3]
    obj = rec["object_pos"][b]
    lift_w = wrist[end, 2] - wrist[c, 2]
    lift_o = obj[end, 2] - obj[c, 2]
    rel = (obj - wrist)
    moved = np.linalg.norm(rel[end] - rel[c]) > 0.03
    dropped = bool((lift_w > 0.02 and lift_o < 0.5 * lift_w) or (lift_w > 0.02 and moved))
    over = bool(
        spec.deformable and rec["compression_m"][b, c : end + 1].max() * 1000.0 > spec.crush_mm
    )
    return dropped, over


MEASURE_EMBODIMENT = "human"  # the labels come from the human rig's protocols, for every preset


def measure_objects(
    out: Path, specs, preset, seed, batch, progress, population=None
) -> tuple[list[dict], dict]:
    """objects.csv rows from the simulated protocols (reused when a complete table exists).

    population: the catalogue `specs` are drawn from (default: `specs` itself). Each object's
    pinch keys and scale readings follow from its index there, and the friction rig measures the
    whole population in one draw, so an object measured as part of a subset (the robot presets)
    gets the draws it gets when the whole population is measured (the `default` and `paper`
    presets, for the same number of trials).
    """
    if (out / OBJECTS_FILE).is_file():
        rows = read_objects_table(out)
        if [r["object_id"] for r in rows] == [s.object_id for s in specs]:
            _refuse_invalid_objects(rows, out)
            return rows, {"reused": True}
    from vitacphys_jax.sim import env as env_lib
    from vitacphys_jax.sim import measurement

    population = tuple(specs) if population is None else tuple(population)
    pos = {s.object_id: i for i, s in enumerate(population)}
    measured = [pos[s.object_id] for s in specs]
    cfg = measurement.MeasurementConfig(n_trials=preset.measurement_trials)
    tac_cfg = env_lib.EnvConfig().tactile
    rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
    a_3, b_3 = measurement.calibrate_pads(rng, tac_cfg, cfg)
    atomic_write_bytes(
        out / CALIBRATION_FILE,
        (
            json.dumps(
                {
                    "pads": ["thumb", "index", "middle"],
                    "a_newton": a_3.tolist(),
                    "b_newton": b_3.tolist(),
                    "true_a_newton": list(tac_cfg.calib_a),
                    "true_b_newton": list(tac_cfg.calib_b),
                },
                indent=1,
            )
            + "\n"
        ).encode(),
    )
    trials = [Trial(KIND_PINCH, i, "pinch", k) for i in measured for k in range(cfg.n_trials)]
    stiff = np.full((len(population), cfg.n_trials), np.nan)
    pending = trials
    for attempt in range(PINCH_ATTEMPTS):
        failed = []
        chunks = list(_chunks(pending, batch))
        for _, chunk in tqdm(
            chunks,
            desc=f"stiffness pinches{' (retry)' if attempt else ''}",
            disable=not progress,
            leave=False,
        ):
            rec, _ = _run_batch(MEASURE_EMBODIMENT, population, chunk, seed, batch, preset.n_frames)
            for b, t in enumerate(chunk):
                trial_rng = np.random.default_rng(
                    np.random.SeedSequence([seed, 13, t.object_index, t.trial, t.attempt])
                )
                try:
                    stiff[t.object_index, t.trial] = measurement.stiffness_from_pinch(
                        trial_rng, rec["tactile"][b], rec["separation_m"][b], a_3, b_3, cfg
                    )
                except ValueError:
                    failed.append(dataclasses.replace(t, attempt=t.attempt + 1))
        pending = failed
        if not pending:
            break
    if pending:
        bad = sorted({population[t.object_index].object_id for t in pending})
        raise RuntimeError(f"stiffness pinches failed {PINCH_ATTEMPTS} times for {bad}")
    true_friction = np.array([s.friction for s in population])
    fric = measurement.friction_trials(rng, true_friction, cfg)[measured]
    if not np.all(np.isfinite(fric)):
        bad = [specs[i].object_id for i in np.flatnonzero(~np.isfinite(fric).all(axis=1))]
        raise RuntimeError(f"friction rig: no sliding within the tilt range for {bad}")
    rows = []
    for j, (i, spec) in enumerate(zip(measured, specs)):
        obj_rng = np.random.default_rng(np.random.SeedSequence([seed, 17, i]))
        mass = measurement.scale_readings(obj_rng, spec.mass_kg, cfg)
        rows.append(measurement.object_row(spec, mass, stiff[i], fric[j]))
    write_objects_table(out, rows)
    rows = read_objects_table(out)
    _refuse_invalid_objects(rows, out)
    return rows, {
        "reused": False,
        "calibration_a": a_3.tolist(),
        "calibration_b": b_3.tolist(),
    }


def _refuse_invalid_objects(rows: list[dict], out: Path) -> None:
    """Stop before the episodes when the labels are ones the validator would refuse, rather than
    after hours of episodes that no loader accepts."""
    problems = validate.check_objects(rows)
    if problems:
        raise DatasetError(
            problems
            + [Problem(OBJECTS_FILE, "labels", f"delete {out / OBJECTS_FILE} to measure again")]
        )


def episode_trials(specs, preset) -> list[Trial]:
    return [
        Trial(KIND_EPISODE, i, protocol, k)
        for i in range(len(specs))
        for protocol in preset.protocols
        for k in range(preset.trials_per_protocol)
    ]


def _episode_phase(out: Path, preset, specs, seed: int, batch: int, write_processes: int,
                   shard: int = 0, n_shards: int = 1, on_episodes=lambda n: None) -> dict:
    """Simulate, render and write the episodes not on disk yet; counts and times.

    With `n_shards > 1` only the physics batches `shard`, `shard + n_shards`, ... of the first
    attempt are done here, and the re-draws of their trials. The first attempt's batches are those
    of an unsharded run; a shard's re-draws are batched among themselves, which changes only the
    other lanes of their vmapped batch, not their own key or computation.
    on_episodes(n): told of each batch's episodes as they are written or found on disk.
    """
    from vitacphys_jax import contact

    gpu = on_gpu()
    chunk = preset.render_chunk_gpu if gpu else preset.render_chunk_cpu
    trials = episode_trials(specs, preset)
    ids = {
        t: default_episode_id(
            specs[t.object_index].object_id, t.protocol, t.trial, preset.embodiment
        )
        for t in trials
    }
    counts = {"written": 0, "skipped": 0, "dropped": 0, "over_force": 0, "redrawn": 0}
    physics_s = render_s = write_s = 0.0
    pending = trials
    with EpisodeWriter(write_processes) as writer:
        for attempt in range(MAX_ATTEMPTS):
            redraw = []
            for index, chunk_trials in _chunks(pending, batch):
                if not shard_owns(index, attempt, shard, n_shards):
                    continue
                base = {t: dataclasses.replace(t, attempt=0) for t in chunk_trials}
                todo = [t for t in chunk_trials if not episode_path(out, ids[base[t]]).exists()]
                counts["skipped"] += len(chunk_trials) - len(todo)
                on_episodes(len(chunk_trials) - len(todo))
                if not todo:
                    continue
                ts = time.time()
                rec, objs = _run_batch(
                    preset.embodiment, specs, chunk_trials, seed, batch, preset.n_frames
                )
                onset = np.asarray(contact.detect_onset(rec["tactile"]))
                physics_s += time.time() - ts
                keep = [
                    b
                    for b, t in enumerate(chunk_trials)
                    if t in todo and PRE <= onset[b] <= preset.n_frames - POST
                ]
                for b, t in enumerate(chunk_trials):
                    if t in todo and b not in keep:
                        redraw.append(dataclasses.replace(t, attempt=t.attempt + 1))
                if not keep:
                    continue
                ts = time.time()
                frames = np.stack([np.arange(onset[b] - PRE, onset[b] + POST) for b in keep])
                qpos = np.stack([rec["qpos"][b, frames[i]] for i, b in enumerate(keep)])
                rgb = render_trials(
                    preset.embodiment, [objs[b] for b in keep], qpos, 8 if not gpu else 64, chunk
                )
                render_s += time.time() - ts
                ts = time.time()
                for i, b in enumerate(keep):
                    t = chunk_trials[b]
                    spec = objs[b]
                    c = int(onset[b])
                    dropped, over = _outcome(rec, b, c, spec)
                    eid = ids[base[t]]
                    writer.submit(
                        episode_path(out, eid),
                        rgb=rgb[i],
                        tactile=rec["tactile"][b, frames[i]],
                        precontact_rgb=rgb[i, :PRE],
                        timestamps=frames[i].astype(np.float64) / 30.0,
                        attrs={
                            "episode_id": eid,
                            "object_id": spec.object_id,
                            "protocol": t.protocol,
                            "embodiment": preset.embodiment,
                            "trial": t.trial,
                            "contact_index": PRE,
                            "fps": 30.0,
                            "dropped": dropped,
                            "over_force": over,
                        },
                        qpos=rec["hand_qpos"][b, frames[i]].astype(np.float32),
                        action=rec["action"][b, frames[i]].astype(np.float32),
                    )
                    counts["written"] += 1
                    counts["dropped"] += dropped
                    counts["over_force"] += over
                    on_episodes(1)
                write_s += time.time() - ts
            counts["redrawn"] += len(redraw)
            pending = redraw
            if not pending:
                break
        ts = time.time()
        writer.wait()  # the episodes handed to the workers are on disk
        write_s += time.time() - ts
    counts.update(unplaced=len(pending), physics_s=physics_s, render_s=render_s, write_s=write_s)
    return counts


def _episode_shard(out_dir: str, preset_name: str, seed: int, batch: int, write_processes: int,
                   compile_cache: bool, shard: int, n_shards: int) -> dict:
    """`_episode_phase` of one shard, in a worker process."""
    preset = presets.get(preset_name)
    out = Path(out_dir)
    if compile_cache:
        _use_compile_cache(out)
    return _episode_phase(
        out, preset, select_objects(preset, seed), seed, batch, write_processes, shard, n_shards
    )


def _start_shards(
    out: Path,
    preset,
    seed: int,
    batch: int,
    write_processes: int,
    compile_cache: bool,
    processes: int,
):
    """(pool, futures): `processes` spawned workers, each on one shard of the episode phase."""
    pool = spawn_pool(processes)
    futures = [
        pool.submit(
            _episode_shard,
            str(out),
            preset.name,
            seed,
            batch,
            write_processes,
            compile_cache,
            i,
            processes,
        )
        for i in range(processes)
    ]
    return pool, futures


def _wait_shards(out: Path, futures, total: int, progress: bool) -> dict:
    """The shards' counts and times, summed; a progress bar over the episode files on disk."""
    if not progress:  # nothing to show: no need to list the folder every 2 s
        futures_wait(futures)
    else:
        with tqdm(total=total, desc=f"episodes ({len(futures)} processes)") as bar:
            while futures_wait(futures, timeout=2.0).not_done:
                bar.update(len(list_episode_ids(out)) - bar.n)
            bar.update(len(list_episode_ids(out)) - bar.n)
    parts = [f.result() for f in futures]
    return {k: sum(p[k] for p in parts) for k in parts[0]}


def _use_compile_cache(out: Path) -> None:
    import jax

    jax.config.update("jax_compilation_cache_dir", str(out / "cache" / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def generate(
    out_dir,
    preset_name: str = "default",
    seed: int = 0,
    batch: int | None = None,
    progress: bool = True,
    write_figs: bool = True,
    compile_cache: bool = True,
    write_processes: int | None = None,
    sim_processes: int = 1,
    measure_alongside: bool = False,
) -> dict:
    """Generate (or resume) a dataset in `out_dir`; returns a summary dict.

    write_processes: worker processes compressing and writing the episode files while the next
      batch simulates, for each simulating process (0: inline; default:
      `workers.default_processes()` with one simulating process, else 0).
    sim_processes: processes simulating the episodes' physics batches side by side, on XLA's CPU
      backend only (one XLA CPU process keeps about one core busy). The files are the same as with
      one process. The measurements run in this process, meanwhile if a core is left over.
    measure_alongside: with one simulating process too, simulate the episodes in a spawned worker
      while this process measures, if a core is left over (CPU backend only; same files).
    """
    import jax

    if sim_processes < 1:
        raise ValueError(f"sim_processes must be >= 1, got {sim_processes}")
    if sim_processes > 1 and on_gpu():
        raise ValueError(
            f"sim_processes={sim_processes} is for XLA's CPU backend; on a {jax.default_backend()} "
            "one process keeps the device busy (and each process would reserve its memory); "
            "JAX_PLATFORMS=cpu generates on the CPU cores"
        )
    if write_processes is None:
        write_processes = default_processes() if sim_processes == 1 else 0
    preset = presets.get(preset_name)
    if preset.embodiment == "robot":
        # The teleoperator acts on the measured labels: measure first, then simulate, here.
        if sim_processes > 1 or measure_alongside:
            raise ValueError(
                f"preset {preset.name}: robot presets run in one process "
                "(no --sim-processes or --measure-alongside)"
            )
        from data_pipeline import robot_episodes

        return robot_episodes.generate(
            out_dir,
            preset,
            seed,
            batch,
            progress=progress,
            write_figs=write_figs,
            compile_cache=compile_cache,
            write_processes=write_processes,
        )
    out = Path(out_dir)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    if compile_cache:
        _use_compile_cache(out)
    gpu = on_gpu()
    specs = select_objects(preset, seed)
    n_episodes = len(specs) * len(preset.protocols) * preset.trials_per_protocol
    batch = batch or choose_batch(
        [len(specs) * preset.measurement_trials, n_episodes],
        preset.batch_gpu if gpu else preset.batch_cpu,
    )
    summary = {
        "preset": preset.name,
        "seed": seed,
        "device": jax.devices()[0].device_kind,
        "objects": len(specs),
        "batch": batch,
        "sim_processes": sim_processes,
        "episodes": n_episodes,
    }
    t0 = time.time()
    pool = None
    try:
        # The episodes depend on the catalogue, not on the measured labels: with a core to spare
        # the workers start on them while this process measures. (Without one, three processes on
        # two cores took 595 s for the paper preset, measuring first 549 s.)
        workers = sim_processes > 1 or (measure_alongside and not gpu)
        overlap = workers and (os.cpu_count() or 1) > sim_processes
        start_shards = functools.partial(
            _start_shards, out, preset, seed, batch, write_processes, compile_cache, sim_processes
        )
        if overlap:
            pool, futures = start_shards()
        _, info = measure_objects(out, specs, preset, seed, batch, progress)
        summary["measure_s"] = time.time() - t0
        summary["measurements_reused"] = info["reused"]
        write_ontology(out)
        t_episodes = t0 if overlap else time.time()
        if sim_processes > 1 and not overlap:
            pool, futures = start_shards()
        if pool is not None:
            counts = _wait_shards(out, futures, summary["episodes"], progress)
        else:
            with tqdm(total=summary["episodes"], desc="episodes", disable=not progress) as bar:
                counts = _episode_phase(
                    out, preset, specs, seed, batch, write_processes, on_episodes=bar.update
                )
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    summary.update(counts, episodes_s=time.time() - t_episodes)
    return finish_dataset(out, summary, t0, write_figs)


def finish_dataset(out: Path, summary: dict, t0: float, write_figs: bool) -> dict:
    """Figures (optional) and manifest.json of a generated folder; `summary` with their times."""
    if write_figs:
        ts = time.time()
        figures.write_figures(out)
        summary["figures_s"] = time.time() - ts
    write_manifest(out)
    summary["total_s"] = time.time() - t0
    return summary


def print_summary(summary: dict, console: Console | None = None) -> None:
    console = console or Console()
    table = Table(
        title=f"simulated dataset ({summary['preset']}, seed {summary['seed']}, "
        f"{summary['device']})"
    )
    summed = " (summed over processes)" if summary.get("sim_processes", 1) > 1 else ""
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("objects", summary["objects"]),
        ("episodes planned", summary["episodes"]),
        ("written now", summary["written"]),
        ("kept from before", summary["skipped"]),
        ("dropped (failed grasps, kept)", summary["dropped"]),
        ("over-force", summary["over_force"]),
        ("re-drawn (onset outside span)", summary["redrawn"]),
        ("not placed", summary["unplaced"]),
        ("simulating processes", summary.get("sim_processes", 1)),
        (
            "measurement time (s)",
            f"{summary['measure_s']:.1f}" + (" (reused)" if summary["measurements_reused"] else ""),
        ),
        (f"physics time (s){summed}", f"{summary['physics_s']:.1f}"),
        (f"render time (s){summed}", f"{summary['render_s']:.1f}"),
        (f"write time (s){summed}", f"{summary['write_s']:.1f}"),
        ("episode phase wall time (s)", f"{summary['episodes_s']:.1f}"),
        ("total time (s)", f"{summary['total_s']:.1f}"),
    ]
    if "clean" in summary:  # robot teleoperation: the evaluator's verdicts
        g = summary.get("gbar_n_clean_range")
        rows[4:6] = [
            ("clean successes", summary["clean"]),
            ("over-force successes", summary["over_force"]),
            ("failures (dropped or not held)", summary["failure"]),
            ("of which dropped", summary["dropped"]),
            ("g-bar of clean successes (N)", f"{g[0]:.2f}-{g[1]:.2f}" if g else "-"),
        ]
    for k, v in rows:
        table.add_row(k, str(v))
    console.print(table)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Generate a simulated ViTacPhys dataset with the MJX lab."
    )
    parser.add_argument(
        "--out", required=True, help="dataset folder to write (resumed if it exists)"
    )
    parser.add_argument("--preset", default="default", choices=sorted(presets.PRESETS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--batch", type=int, default=None, help="trials per physics batch (default: preset)"
    )
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not keep compiled XLA programs in DIR/cache/xla",
    )
    # --no-progress: the experiment scripts' spelling
    parser.add_argument("--quiet", "--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--write-processes", type=int, default=None,
                        help="processes writing episode files while simulation goes on (0: inline; "
                        "default: half the cores up to 8, none below 6 cores)")
    parser.add_argument(
        "--sim-processes",
        type=int,
        default=1,
        help="processes simulating episodes side by side, CPU backend only (default 1); "
        "the files are the same as with one",
    )
    parser.add_argument(
        "--measure-alongside",
        action="store_true",
        help="with one simulating process too, simulate in a worker while this process "
        "measures, if a core is left over (CPU backend only; the same files)",
    )
    args = parser.parse_args(argv)
    if args.sim_processes < 1:
        parser.error(f"--sim-processes must be >= 1, got {args.sim_processes}")
    if args.write_processes is not None and args.write_processes < 0:
        parser.error(f"--write-processes must be >= 0, got {args.write_processes}")
    summary = generate(args.out, args.preset, args.seed, args.batch, progress=not args.quiet,
                       write_figs=not args.no_figures, compile_cache=not args.no_compile_cache,
                       write_processes=args.write_processes, sim_processes=args.sim_processes,
                       measure_alongside=args.measure_alongside)
    print_summary(summary)
    return 0 if summary["unplaced"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
