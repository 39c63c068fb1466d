"""Per-tick deployment latency: the streaming predictor and the policy network, batch 1.

The paper runs both networks as ONNX on a Jetson Orin: 9 ms per predictor inference and 10 ms
per policy inference. Measured here, per preset (random initialisations: latency does not depend
on the weights), each as the median and p99 of >= 200 ticks after a warm-up that compiles:

- stream: one `predictor_stream.update` in contact, jitted. "jax": the JAX model with the
  stream's feature cache (the new flow pair on the host, the encoders on the new frame and pair
  only, the rest of the network on the window's cached features, the vote); "onnx": the same
  cache with the two pieces exported to onnxruntime (`onnx_export.OnnxFeaturePredict`);
  "jax-uncached" and "onnx-uncached" (with --uncached-stream, for comparison): the model on the
  whole window, its 14 frames and 14 flows re-encoded every tick; "stream
  (no_flow)" (with --no-flow-stream): the cached JAX stream of the same preset without its two
  flow streams (`ablation=no_flow`), which computes no flow: a tick without the host flow; and
  likewise the stream of each `--stream-ablations` model (no_visual_flow: the pads' flow only);
  "jax-device-flow" (with --device-flow-stream): the cached JAX stream with its flow computed
  inside the step by `vitacphys_jax.farneback` (`StreamConfig.flow_backend="device"`), no host
  callback;
- model: the predictor alone on one window (jit(make_predict) / an onnxruntime session);
- flow: the host Farneback of one new pair (wrist image and three pads), the stream's host path;
- policy: `policy.objective.predict` on one frame (jit) / its onnxruntime session.

Each tick waits for its result (`block_until_ready`), as a control loop must. onnxruntime runs
with --ort-threads intra-op threads (default: all cores). Runs unchanged on CPU and GPU (JAX on the
default device; onnxruntime on the CPU). The results file is rewritten after each preset, with
"complete": false until the last, so a run cut short keeps what it measured.

  python benchmarks/latency.py [--presets tiny,cpu] [--policy-presets tiny,cpu,paper]
      [--ticks 200] [--warmup 10] [--no-onnx] [--uncached-stream] [--no-flow-stream]
      [--stream-ablations no_visual_flow] [--device-flow-stream]
      [--out latency.json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import numpy as np

from vitacphys_jax.config import model_preset
from vitacphys_jax.flow import DEFAULT_FLOW, rgb_pair_flow, tactile_pair_flow, to_gray

# JAX, the model and onnxruntime are imported by the functions that run: `--help` needs none.

EDGES = tuple(float(x) for x in np.geomspace(0.2, 5.0, 9))
TEXT_DIMS = {"tiny": 12, "cpu": 384, "paper": 768}


def stats(seconds) -> dict:
    ms = 1e3 * np.asarray(seconds)
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "ticks": int(ms.size)}


def timed(fn, ticks: int, warmup: int) -> dict:
    import jax

    for _ in range(warmup):
        jax.block_until_ready(fn())
    times = []
    for _ in range(ticks):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return stats(times)


def moving_episode(n: int, seed: int = 0):
    """n frames of a drifting texture and tactile pads in contact from frame 0."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (90, 160 + n, 3), dtype=np.uint8)
    rgb = np.stack([base[:, t : t + 160] for t in range(n)])
    tactile = rng.integers(40, 120, (n, 180, 40), dtype=np.uint8)
    tactile[0] = 0  # the onset fires at frame 1
    return rgb, tactile


def stream_timing(
    predict_fn, variables, cfg, ticks: int, warmup: int, cache: bool = True, flow="host"
):
    """Median and p99 of the jitted stream step in contact on a moving episode. The state picks
    the path: make_predict's predict gets the feature cache, onnx_predict (or `cache=False`) the
    frame and flow rings and the whole window per tick. flow: the stream's flow backend (host
    OpenCV or the JAX Farneback in the step)."""
    from vitacphys_jax.deploy import predictor_stream as ps

    n = ticks + warmup + 2
    rgb, tactile = moving_episode(n)
    config = ps.StreamConfig(stiffness_edges=EDGES, flow_backend=flow)
    text, mask = ps.no_text(cfg.text_dim)
    step = ps.make_step(predict_fn, config)
    state = ps.init(text, mask, config, predict_fn if cache else None)
    frame_no = iter(range(n))

    def tick():
        nonlocal state
        t = next(frame_no)
        state, out = step(variables, state, ps.Frame(rgb[t], tactile[t], np.float32(t / 30)))
        return out

    tick()  # before contact
    return timed(tick, ticks, warmup)


def predictor_rows(
    preset: str,
    ticks: int,
    warmup: int,
    onnx: bool,
    ort_threads,
    uncached: bool = False,
    ablation: str = "none",
    device_flow: bool = False,
) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from vitacphys_jax.batch_spec import random_batch, required_input_keys
    from vitacphys_jax.inference import make_predict
    from vitacphys_jax.normalization import StiffnessNormalizer
    from vitacphys_jax.predictor import ViTacPhys

    cfg = model_preset(preset, text_dim=TEXT_DIMS[preset], ablation=ablation)
    batch = random_batch(0, cfg, 1)
    inputs = {k: batch[k] for k in required_input_keys(cfg)}
    v = jax.jit(lambda k: ViTacPhys(cfg).init(k, inputs, train=False))(jax.random.key(0))
    variables = {"params": v["params"], "batch_stats": v["batch_stats"],
                 "normalizer": StiffnessNormalizer(jnp.float32(0.0), jnp.float32(1.0))}
    predict = make_predict(cfg)
    what = "stream" if ablation == "none" else f"stream ({ablation})"

    def stream_row(backend, predict_fn, cache=True, flow="host"):
        row = stream_timing(predict_fn, variables, cfg, ticks, warmup, cache, flow)
        return {"what": what, "preset": preset, "backend": backend, **row}

    device_rows = [stream_row("jax-device-flow", predict, flow="device")] * device_flow
    if ablation != "none":  # another model's stream only (no_flow: the tick without the flow)
        return [stream_row("jax", predict), *(device_rows if ablation != "no_flow" else [])]
    jitted = jax.jit(predict)
    rows = [{"what": "model", "preset": preset, "backend": "jax",
             **timed(lambda: jitted(variables, inputs), ticks, warmup)}]
    rows.append(stream_row("jax", predict))
    rows += device_rows
    if uncached:
        rows.append(stream_row("jax-uncached", predict, cache=False))
    if onnx:
        from vitacphys_jax.deploy import onnx_export as ox

        start = time.perf_counter()
        model = ox.export_predictor(predict, variables, cfg)
        export_s = time.perf_counter() - start
        sess = ox.session(model, ort_threads)
        feed = {k: np.asarray(inputs[k]) for k in required_input_keys(cfg)}
        rows.append({"what": "model", "preset": preset, "backend": "onnx",
                     "export_s": export_s, **timed(lambda: ox.run_session(sess, feed), ticks,
                                                   warmup)})
        cached = ox.OnnxFeaturePredict(
            ox.export_feature_predictor(predict, variables, cfg), cfg, ort_threads
        )
        rows.append(stream_row("onnx", cached))
        if uncached:
            rows.append(stream_row("onnx-uncached", ox.onnx_predict(model, ort_threads)))
    return rows


def flow_row(ticks: int, warmup: int) -> dict:
    rgb, tactile = moving_episode(3)

    def pair():
        return (
            rgb_pair_flow(to_gray(rgb[0]), to_gray(rgb[2]), DEFAULT_FLOW),
            tactile_pair_flow(tactile[0], tactile[2], DEFAULT_FLOW),
        )

    return {"what": "flow (host, one pair)", "preset": "-", "backend": "opencv",
            **timed(pair, ticks, warmup)}


def policy_rows(preset: str, ticks: int, warmup: int, onnx: bool, ort_threads) -> list[dict]:
    import jax
    import jax.numpy as jnp

    from vitacphys_jax.deploy import onnx_export as ox
    from vitacphys_jax.policy import objective
    from vitacphys_jax.policy.config import policy_preset, policy_train_preset

    cfg = policy_preset(preset)
    example = ox.policy_example_batch(cfg, 1)
    batch = {k: jnp.asarray(x) for k, x in example.items()}
    state = jax.jit(
        lambda k: objective.create_state(k, cfg, policy_train_preset("tiny"), batch)
    )(jax.random.key(0))
    jitted = jax.jit(lambda p, s, b: objective.predict(p, s, b, cfg))
    rows = [{"what": "policy", "preset": preset, "backend": "jax",
             **timed(lambda: jitted(state.params, state.batch_stats, batch), ticks, warmup)}]
    if onnx:
        start = time.perf_counter()
        model = ox.export_policy(state.params, state.batch_stats, cfg, example)
        export_s = time.perf_counter() - start
        sess = ox.session(model, ort_threads)
        rows.append({"what": "policy", "preset": preset, "backend": "onnx", "export_s": export_s,
                     **timed(lambda: ox.run_session(sess, example), ticks, warmup)})
    return rows


def write_record(path: str, record: dict) -> None:
    """Replace the results file atomically: a reader never sees half a file."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(record, f, indent=1)
    os.replace(tmp, path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--presets", default="tiny,cpu", help="predictor presets")
    parser.add_argument("--policy-presets", default="tiny,cpu,paper")
    parser.add_argument("--ticks", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--no-onnx", action="store_true")
    parser.add_argument(
        "--uncached-stream",
        action="store_true",
        help="also time the JAX stream without its feature cache (the whole window per tick)",
    )
    parser.add_argument(
        "--no-flow-stream",
        action="store_true",
        help="also time the JAX stream of each preset's model without its flow streams "
        "(ablation no_flow): the tick without the host flow",
    )
    parser.add_argument(
        "--stream-ablations",
        default="",
        help="comma-separated ablations whose cached JAX stream is timed too (e.g. "
        "no_visual_flow: the tick with the pads' flow only)",
    )
    parser.add_argument(
        "--device-flow-stream",
        action="store_true",
        help="also time each cached JAX stream with its flow computed in the step "
        "(StreamConfig.flow_backend='device', vitacphys_jax.farneback) instead of on the host",
    )
    parser.add_argument("--ort-threads", type=int, default=None)
    # --json: the other benchmarks' spelling of the results file
    parser.add_argument("--out", "--json", default="latency.json")
    args = parser.parse_args(argv)
    import jax

    if args.ticks < 200:
        print(f"note: {args.ticks} ticks (< 200): p99 rests on few samples")
    onnx = not args.no_onnx
    device = jax.devices()[0]
    record = {
        "date": datetime.date.today().isoformat(),
        "device": f"{device.platform}: {device.device_kind}",
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "jax": jax.__version__,
        "ort_threads": args.ort_threads,
        "complete": False,
        "rows": [flow_row(args.ticks, args.warmup)],
    }
    rows = record["rows"]
    for preset in filter(None, args.presets.split(",")):
        rows += predictor_rows(
            preset, args.ticks, args.warmup, onnx, args.ort_threads, args.uncached_stream,
            device_flow=args.device_flow_stream,
        )  # fmt: skip
        ablations = ["no_flow"] * args.no_flow_stream + args.stream_ablations.split(",")
        for ablation in filter(None, ablations):
            rows += predictor_rows(
                preset, args.ticks, args.warmup, False, None, ablation=ablation,
                device_flow=args.device_flow_stream,
            )  # fmt: skip
        write_record(args.out, record)  # a run cut short keeps the presets it finished
        print(f"predictor {preset} done", flush=True)
    for preset in filter(None, args.policy_presets.split(",")):
        rows += policy_rows(preset, args.ticks, args.warmup, onnx, args.ort_threads)
        write_record(args.out, record)
        print(f"policy {preset} done", flush=True)
    record["complete"] = True
    print(f"\ndevice {record['device']}, {record['cpu_count']} CPU cores, JAX {jax.__version__}")
    print(f"{'what':<24} {'preset':<7} {'backend':<12} {'median ms':>10} {'p99 ms':>9}")
    for r in rows:
        print(f"{r['what']:<24} {r['preset']:<7} {r['backend']:<12} {r['median_ms']:>10.2f} "
              f"{r['p99_ms']:>9.2f}")
    write_record(args.out, record)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
