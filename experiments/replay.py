"""Replay a recorded episode through the streaming predictor, as a rig would feed it.

    python -m experiments.replay EPISODE.hdf5 --run RUN_DIR [--seed 0] [--row ROW] [--realtime]
        [--out DIR] [--backend jax|onnx] [--no-text]

The episode (data_pipeline's format, DIR/episodes/<id>.hdf5) is read with data_pipeline's
reader; its frames go one by one through `vitacphys_jax.deploy.predictor_stream` (checked,
jitted), at 30 Hz pacing with --realtime or as fast as possible. The jax backend runs the stream
with its feature cache (each frame and flow pair encoded once); the onnx one does the same with
the model's two pieces exported to ONNX (`onnx_export.OnnxFeaturePredict`).
Contact comes from the stream's own detector, not from the file's contact_index (both are
reported). Labels come from the dataset folder's objects.csv and ontology.json (the stiffness
bins too).

Text prior: by default the episode's text features from the dataset's text cache
(`data_pipeline.text_cache.ensure_text_features`, with the describer the run was trained with);
--no-text gives zero features and an all-False mask (a model trained without text, or a test).

Prints one line per frame and the voted result against the labels; writes to --out (default:
RUN_DIR/replay/<episode_id>): replay.json (labels, per-frame outputs, voted result, per-tick
latency) and replay.png (per-frame class probabilities and stiffness with the labels).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from data_pipeline.dataset_format import read_objects_table
from data_pipeline.episode_file import read_episode
from data_pipeline.ontology import read_ontology
from vitacphys_jax.ontology import CLASS_NAMES

# JAX and the streaming predictor are imported where they run: `--help` needs neither.

FPS = 30.0


def parse_args(argv):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("episode", type=Path, help="an episode file DIR/episodes/<id>.hdf5")
    parser.add_argument("--run", type=Path, required=True, help="a finished run folder")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--row", default=None, help="the row of a multi-row run")
    parser.add_argument("--realtime", action="store_true", help="pace the frames at 30 Hz")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--backend", choices=("jax", "onnx"), default="jax")
    parser.add_argument("--no-text", action="store_true", help="zero text features")
    parser.add_argument("--quiet", action="store_true", help="no per-frame lines")
    return parser.parse_args(argv)


def episode_labels(dataset_dir: Path, attrs: dict, ontology) -> dict:
    objects = {r["object_id"]: r for r in read_objects_table(dataset_dir)}
    row = objects[attrs["object_id"]]
    stiffness = float(row["stiffness_n_per_mm_mean"])
    return {
        "object_id": attrs["object_id"],
        "mass_class": int(ontology.mass_class(np.float64(row["mass_g_mean"]))),
        "friction_class": int(ontology.friction_class(np.float64(row["friction_mean"]))),
        "stiffness": stiffness,
        "stiffness_bin": int(ontology.stiffness_bin(np.float64(stiffness))),
    }


def text_prior(args, dataset_dir: Path, episode_id: str, model_cfg, run_dir: Path):
    if args.no_text or not model_cfg.uses_text:
        from vitacphys_jax.deploy import predictor_stream as ps

        return ps.no_text(model_cfg.text_dim)
    from data_pipeline.text_cache import ensure_text_features

    config = json.loads((run_dir / "config.json").read_text())
    describer = config.get("dataset", {}).get("text", {}).get("describer", "scene")
    features, mask = ensure_text_features(dataset_dir, [episode_id], describer=describer)
    if features.shape[-1] != model_cfg.text_dim:
        raise SystemExit(
            f"the dataset's text features are {features.shape[-1]} wide, the model reads "
            f"{model_cfg.text_dim}: pass the run's encoder's features or --no-text"
        )
    return features[0].astype(np.float16), mask[0]


def make_predict_backend(backend: str, predictor):
    if backend == "jax":
        return predictor.predict
    from vitacphys_jax.deploy import onnx_export

    models = onnx_export.export_feature_predictor(
        predictor.predict, predictor.variables, predictor.model_cfg
    )
    return onnx_export.OnnxFeaturePredict(models, predictor.model_cfg)


def plot(path: Path, frames: list[dict], labels: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([f["frame_index"] for f in frames])
    valid = np.array([f["valid"] for f in frames])
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    contact = next((f["contact_index"] for f in frames if f["valid"]), None)
    for ax in axes:
        ax.set_xlim(0, max(len(frames) - 1, 1))
        if contact is not None:
            ax.axvline(contact, color="0.6", lw=1, ls=":")
    for ax, task in zip(axes[:2], ("mass", "friction")):
        probs = np.array([f[f"{task}_probs"] for f in frames], float)
        voted = np.array([f[f"voted_{task}_probs"] for f in frames], float)
        probs[~valid], voted[~valid] = np.nan, np.nan
        for k, name in enumerate(CLASS_NAMES):
            (line,) = ax.plot(t, probs[:, k], lw=1, alpha=0.6, label=f"{name} (frame)")
            ax.plot(t, voted[:, k], lw=2, color=line.get_color(), label=f"{name} (voted mean)")
        ax.set_ylabel(f"{task} probability")
        ax.set_title(f"{task}: label {CLASS_NAMES[labels[f'{task}_class']]}")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7, ncol=3)
    stiff = np.array([f["stiffness"] if f["valid"] else np.nan for f in frames], float)
    voted = np.array([f["voted_stiffness"] for f in frames], float)
    axes[2].plot(t, stiff, lw=1, label="per frame")
    axes[2].plot(t, voted, lw=2, label="voted (geometric mean)")
    axes[2].axhline(labels["stiffness"], color="k", ls="--", label="label")
    axes[2].set_yscale("log")
    axes[2].set_ylabel("stiffness (N/mm)")
    axes[2].set_xlabel("frame (dotted: detected contact)")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    import jax

    from vitacphys_jax.deploy import predictor_stream as ps
    from vitacphys_jax.inference import load_predictor

    dataset_dir = args.episode.resolve().parent.parent
    episode = read_episode(args.episode, fields=("rgb", "tactile", "timestamps"))
    attrs = episode["attrs"]
    episode_id = args.episode.stem
    ontology = read_ontology(dataset_dir)
    labels = episode_labels(dataset_dir, attrs, ontology)
    predictor = load_predictor(args.run, args.seed, row=args.row)
    config = ps.StreamConfig.from_ontology(ontology)
    text, text_mask = text_prior(args, dataset_dir, episode_id, predictor.model_cfg, args.run)
    backend = make_predict_backend(args.backend, predictor)
    step = ps.make_checked_step(ps.make_step(backend, config))
    state = ps.init(text, text_mask, config, backend)  # the feature cache, on either backend

    rgb, tactile = episode["rgb"], episode["tactile"]
    T = rgb.shape[0]
    stamps = episode.get("timestamps")
    stamps = np.arange(T) / FPS if stamps is None else np.asarray(stamps, np.float64)
    stamps = stamps - stamps[0]  # relative seconds: float32 keeps their resolution
    frames, latency_ms = [], []
    start = time.perf_counter()
    for t in range(T):
        if args.realtime:
            time.sleep(max(0.0, start + t / FPS - time.perf_counter()))
        tick = time.perf_counter()
        state, out = step(predictor.variables, state, ps.Frame(rgb[t], tactile[t], stamps[t]))
        out = jax.block_until_ready(out)
        latency_ms.append(1e3 * (time.perf_counter() - tick))
        frame = ps.outputs_to_host(out)
        frames.append(frame)
        if not args.quiet:
            if frame["valid"]:
                print(
                    f"frame {t:4d}  contact  mass {CLASS_NAMES[frame['mass_class']]:>6} "
                    f"(voted {CLASS_NAMES[frame['voted_mass_class']]:>6})  stiffness "
                    f"{frame['stiffness']:7.3f} N/mm (voted {frame['voted_stiffness']:7.3f}, bin "
                    f"{frame['voted_stiffness_bin']})  friction "
                    f"{CLASS_NAMES[frame['friction_class']]:>6} "
                    f"(voted {CLASS_NAMES[frame['voted_friction_class']]:>6})  "
                    f"{latency_ms[-1]:6.1f} ms"
                )
            else:
                print(f"frame {t:4d}  no contact  {latency_ms[-1]:6.1f} ms")
    last = frames[-1]
    voted = {
        "mass_class": last["voted_mass_class"],
        "friction_class": last["voted_friction_class"],
        "stiffness": last["voted_stiffness"],
        "stiffness_bin": last["voted_stiffness_bin"],
        "mass_probs": last["voted_mass_probs"],
        "friction_probs": last["voted_friction_probs"],
        "props": last["props"],
        "n_votes": last["n_votes"],
    }
    in_contact = bool(last["in_contact"])
    correct = {
        k: (voted[k] == labels[k]) if in_contact else None
        for k in ("mass_class", "friction_class", "stiffness_bin")
    }
    # the first call compiles: the steady-state figures leave it out
    steady = np.asarray(latency_ms[1:] if T > 1 else latency_ms)
    summary = {
        "episode": str(args.episode),
        "episode_id": episode_id,
        "run": str(args.run),
        "seed": args.seed,
        "backend": args.backend,
        "realtime": args.realtime,
        "text": "none" if args.no_text or not predictor.model_cfg.uses_text else "cache",
        "frames": T,
        "contact_index_file": int(attrs["contact_index"]),
        "contact_index_detected": int(last["contact_index"]),
        "labels": labels,
        "voted": voted,
        "correct": correct,
        "stiffness_abs_rel_error": (
            abs(voted["stiffness"] - labels["stiffness"]) / labels["stiffness"]
            if in_contact else None
        ),
        "latency_ms": {
            "first": latency_ms[0],
            "median": float(np.median(steady)),
            "p99": float(np.percentile(steady, 99)),
        },
        "per_frame": frames,
    }
    out_dir = args.out or args.run / "replay" / episode_id
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "replay.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot(out_dir / "replay.png", frames, labels)
    print(
        f"{episode_id}: contact at frame {summary['contact_index_detected']} (file: "
        f"{summary['contact_index_file']}), {voted['n_votes']} votes"
    )
    for k in ("mass_class", "friction_class"):
        shown = CLASS_NAMES[voted[k]] if in_contact else "-"
        print(f"  {k:<15} voted {shown:>6}  label {CLASS_NAMES[labels[k]]:>6}  {correct[k]}")
    print(
        f"  stiffness       voted {voted['stiffness']:.3f} N/mm (bin {voted['stiffness_bin']})"
        f"  label {labels['stiffness']:.3f} N/mm (bin {labels['stiffness_bin']})"
    )
    print(
        f"  latency per tick: median {summary['latency_ms']['median']:.1f} ms, "
        f"p99 {summary['latency_ms']['p99']:.1f} ms (first, compiling: {latency_ms[0]:.0f} ms)"
    )
    print(f"wrote {out_dir / 'replay.json'} and {out_dir / 'replay.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
