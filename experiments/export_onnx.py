"""Export the predictor and the grasping policy's network to ONNX, and check each against JAX.

    python -m experiments.export_onnx --out DIR [--run RUN_DIR [--seed 0] [--row ROW]]
        [--preset tiny|cpu|paper] [--policy-preset tiny|cpu|paper] [--text-dim D]

--run exports a trained predictor (`load_predictor`: the seed's reported variables); without it,
--preset exports an initialised one of that preset (for latency and structure; its outputs mean
nothing). --policy-preset exports an initialised policy network of that preset (a trained
policy's parameters go through `vitacphys_jax.deploy.onnx_export.export_policy` directly).
Both take a batch of one. After each export, onnxruntime runs the model on random inputs beside
JAX and the largest differences are printed and recorded.

Writes DIR/predictor.onnx, DIR/policy.onnx and DIR/export.json (inputs, outputs, parity).
Needs the deploy extra and jax2onnx (docs/deployment.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

# JAX, the exporter and onnxruntime are imported by the exports: `--help` needs none of them.


def _max_diffs(got: dict, want: dict) -> dict:
    return {
        k: float(np.max(np.abs(np.asarray(got[k], np.float64) - np.asarray(want[k], np.float64))))
        for k in want
    }


def export_predictor(args, out: Path) -> dict:
    import jax
    import jax.numpy as jnp

    from vitacphys_jax.batch_spec import random_batch
    from vitacphys_jax.config import model_preset
    from vitacphys_jax.deploy import onnx_export as ox
    from vitacphys_jax.inference import load_predictor, make_predict
    from vitacphys_jax.normalization import StiffnessNormalizer
    from vitacphys_jax.predictor import ViTacPhys

    if args.run is not None:
        predictor = load_predictor(args.run, args.seed, row=args.row)
        predict, variables, cfg = predictor.predict, predictor.variables, predictor.model_cfg
        source = {"run": str(args.run), "seed": args.seed, **predictor.info}
    else:
        overrides = {} if args.text_dim is None else {"text_dim": args.text_dim}
        cfg = model_preset(args.preset, **overrides)
        batch = random_batch(0, cfg, 1)
        v = ViTacPhys(cfg).init(jax.random.key(0), batch, train=False)
        variables = {"params": v["params"], "batch_stats": v["batch_stats"],
                     "normalizer": StiffnessNormalizer(jnp.float32(0.0), jnp.float32(1.0))}
        predict = make_predict(cfg)
        source = {"preset": args.preset, "initialised": True}
    start = time.perf_counter()
    model = ox.export_predictor(predict, variables, cfg)
    seconds = time.perf_counter() - start
    path = ox.save(model, out / "predictor.onnx")
    sess = ox.session(path)
    batch = random_batch(1, cfg, 1)
    got = ox.run_session(sess, batch)
    want = jax.device_get(jax.jit(predict)(variables, batch))
    diffs = _max_diffs(got, {k: want[k] for k in ox.PREDICTOR_OUTPUTS})
    return {"file": path.name, "source": source, "export_s": seconds,
            "inputs": list(ox.predictor_input_names(cfg)), "outputs": list(ox.PREDICTOR_OUTPUTS),
            "max_abs_diff": diffs}


def export_policy(args, out: Path) -> dict:
    import jax
    import jax.numpy as jnp

    from vitacphys_jax.deploy import onnx_export as ox
    from vitacphys_jax.policy import objective
    from vitacphys_jax.policy.config import policy_preset, policy_train_preset

    cfg = policy_preset(args.policy_preset)
    example = ox.policy_example_batch(cfg, 1, seed=0)
    state = objective.create_state(
        jax.random.key(0), cfg, policy_train_preset("tiny"),
        {k: jnp.asarray(v) for k, v in example.items()},
    )
    start = time.perf_counter()
    model = ox.export_policy(state.params, state.batch_stats, cfg, example)
    seconds = time.perf_counter() - start
    path = ox.save(model, out / "policy.onnx")
    batch = ox.policy_example_batch(cfg, 1, seed=1)
    got = ox.run_session(ox.session(path), batch)
    want = {"actions": np.asarray(objective.predict(state.params, state.batch_stats, batch, cfg))}
    return {"file": path.name, "source": {"preset": args.policy_preset, "initialised": True},
            "export_s": seconds, "inputs": list(ox.policy_input_names(cfg)),
            "outputs": list(ox.POLICY_OUTPUTS), "max_abs_diff": _max_diffs(got, want)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--run", type=Path, default=None)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--row", default=None)
    parser.add_argument("--preset", default=None, help="an initialised predictor (no --run)")
    parser.add_argument("--text-dim", type=int, default=None, help="with --preset")
    parser.add_argument("--policy-preset", default=None)
    args = parser.parse_args(argv)
    if args.run is None and args.preset is None and args.policy_preset is None:
        parser.error("nothing to export: give --run, --preset or --policy-preset")
    if args.run is not None and args.preset is not None:
        parser.error("--run and --preset are alternatives")
    args.out.mkdir(parents=True, exist_ok=True)
    record = {}
    if args.run is not None or args.preset is not None:
        record["predictor"] = export_predictor(args, args.out)
    if args.policy_preset is not None:
        record["policy"] = export_policy(args, args.out)
    (args.out / "export.json").write_text(json.dumps(record, indent=1) + "\n")
    for name, entry in record.items():
        worst = max(entry["max_abs_diff"].values())
        print(f"{name}: {args.out / entry['file']} ({entry['export_s']:.1f} s), inputs "
              f"{entry['inputs']}; largest |onnxruntime - JAX| {worst:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
