"""Where the training step's time goes: a profiler trace of the jitted step, summarised by kernel.

Traces --steps calls of the same step that `benchmarks/train_step.py` times, reads the trace that
JAX writes in the Chrome trace-event JSON format, and prints, per device stream, the busy time per
step and its share of the wall time (the rest is launch gaps and host work), time per kernel class
(convolution, matmul, XLA fusion, copy, ...) and the top kernels, each with the HLO instruction
that launched it and that instruction's source (the JAX op name, which carries the Flax module
path, from the compiled program's metadata: what a fusion like `input_reduce_select_fusion_16`
computes for).

    python benchmarks/profile_step.py --preset paper --seeds 1 --dtype bfloat16 --set text_dim=384
    python benchmarks/profile_step.py --preset tiny --steps 3   # CPU: host threads only
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_step import parse_overrides, setup

from experiments.run_record import write_json

# Substrings of kernel names, checked in order; the first match names the class.
KERNEL_CLASSES = (
    ("convolution", ("conv", "fprop", "dgrad", "wgrad", "implicit", "xmma_", "cudnn")),
    ("matmul", ("gemm", "cublas", "cutlass", "matmul", "dot")),
    ("copy/transpose", ("memcpy", "memset", "copy", "transpose")),
    ("reduction", ("reduce", "reduction")),
    ("fusion", ("fusion", "loop_", "input_", "wrapped_")),
)


def kernel_class(name: str) -> str:
    lowered = name.lower()
    for label, keys in KERNEL_CLASSES:
        if any(k in lowered for k in keys):
            return label
    return "other"


def load_trace(log_dir: str) -> list[dict]:
    paths = sorted(glob.glob(os.path.join(log_dir, "plugins", "profile", "*", "*.trace.json.gz")))
    if not paths:
        raise FileNotFoundError(f"no trace JSON under {log_dir}")
    with gzip.open(paths[-1], "rt") as f:
        data = json.load(f)
    return data["traceEvents"] if isinstance(data, dict) else data


_INSTRUCTION = re.compile(r'^\s*(?:ROOT\s+)?%([\w.\-]+) = .*metadata=\{[^}]*op_name="([^"]+)"')


def instruction_sources(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its JAX op name, from a compiled module's text (`as_text()`).

    Both spellings of a name are keys: the HLO text's (`fusion.16`, `cudnn-conv.98`) and the
    profiler's kernel names, which write `_` for `.` (`input_reduce_select_fusion_16`). The op
    name loses its `jit(...)/` prefix, which is the same for every instruction.
    """
    sources = {}
    for line in hlo_text.splitlines():
        m = _INSTRUCTION.match(line)
        if m:
            name, op = m.group(1), m.group(2).split("/", 1)[-1]
            sources.setdefault(name, op)
            sources.setdefault(name.replace(".", "_"), op)
    return sources


def summarise(
    events: list[dict], num_steps: int, wall_s: float, top: int, sources: dict | None = None
) -> dict:
    """Per (process, thread): busy time per step, by kernel class and by kernel (top N).

    sources: `instruction_sources` of the traced program; a kernel is looked up by its own name,
    then by the HLO instruction the trace names for it."""
    sources = sources or {}
    procs, threads = {}, {}
    for e in events:
        if e.get("ph") != "M":
            continue
        if e.get("name") == "process_name":
            procs[e["pid"]] = e["args"]["name"]
        elif e.get("name") == "thread_name":
            threads[(e["pid"], e["tid"])] = e["args"]["name"]
    per_thread: dict = collections.defaultdict(lambda: collections.defaultdict(float))
    hlo_of: dict = {}
    for e in events:
        if e.get("ph") != "X":
            continue
        key = (procs.get(e["pid"], str(e["pid"])), threads.get((e["pid"], e.get("tid")), "?"))
        per_thread[key][e["name"]] += e.get("dur", 0.0)
        args = e.get("args") or {}
        for field in ("hlo_op", "long_name", "tf_op"):
            if field in args:
                hlo_of.setdefault(e["name"], str(args[field])[:90])
                break
    out = {"wall_ms_per_step": 1e3 * wall_s / num_steps, "threads": []}
    for (proc, thread), kernels in per_thread.items():
        busy_us = sum(kernels.values())
        classes = collections.Counter()
        for name, us in kernels.items():
            classes[kernel_class(name)] += us
        ranked = sorted(kernels.items(), key=lambda kv: -kv[1])[:top]
        out["threads"].append(
            {
                "process": proc,
                "thread": thread,
                "busy_ms_per_step": busy_us / 1e3 / num_steps,
                "classes_ms_per_step": {k: v / 1e3 / num_steps for k, v in classes.most_common()},
                "top": [
                    {
                        "name": name[:110],
                        "ms_per_step": us / 1e3 / num_steps,
                        "hlo": hlo_of.get(name, ""),
                        "source": sources.get(name) or sources.get(hlo_of.get(name, ""), ""),
                    }
                    for name, us in ranked
                ],
            }
        )
    out["threads"].sort(key=lambda t: -t["busy_ms_per_step"])
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="paper", choices=("paper", "cpu", "tiny"))
    # --batch-size: the experiment scripts' spelling
    parser.add_argument("--batch", "--batch-size", type=int, default=32)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--dtype", default="bfloat16", choices=("float32", "bfloat16"))
    parser.add_argument("--steps", type=int, default=5, help="traced steps")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--top", type=int, default=25, help="kernels listed per stream")
    parser.add_argument("--threads", type=int, default=4, help="busiest streams/threads listed")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--seed-loop", default="auto")
    parser.add_argument("--trace-dir", default=None, help="keep the raw trace here")
    parser.add_argument("--json", default=None, help="also write the summary to this JSON file")
    args = parser.parse_args(argv)
    # JAX loads once the options parse: `--help` needs none of it
    import jax

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (jax {jax.__version__})", flush=True)
    step, states, batch = setup(
        args.preset, args.seeds, args.dtype, args.batch, parse_overrides(args.set), args.seed_loop
    )
    if hasattr(step, "lower"):
        # The compiled program itself (calling the jitted `step` would compile it a second
        # time), whose text maps the trace's kernels back to the model's code.
        compiled = step.lower(states, batch).compile()
        step = compiled
        sources = instruction_sources(compiled.as_text())
    else:
        # The serial seed loop is a Python loop over two jitted programs (the warm-up compiles
        # them); its kernels are named by their HLO instruction only, and the wall time per
        # step includes the host's S + 1 dispatches, which is what this loop is profiled for.
        sources = {}
        print("seed loop serial: kernels named by HLO instruction, without model source")
    for _ in range(args.warmup):
        states, metrics = step(states, batch)
    jax.block_until_ready((states, metrics))
    log_dir = args.trace_dir or tempfile.mkdtemp(prefix="vitacphys-trace-")
    with jax.profiler.trace(log_dir):
        t0 = time.perf_counter()
        for _ in range(args.steps):
            states, metrics = step(states, batch)
        jax.block_until_ready((states, metrics))
        wall = time.perf_counter() - t0
    summary = summarise(load_trace(log_dir), args.steps, wall, args.top, sources)
    summary.update(device=f"{device.platform} {device.device_kind}", config=vars(args))
    print(f"wall {summary['wall_ms_per_step']:.2f} ms/step over {args.steps} traced steps")
    for t in summary["threads"][: args.threads]:
        share = 100 * t["busy_ms_per_step"] / summary["wall_ms_per_step"]
        print(
            f"\n{t['process']} | {t['thread']}: busy {t['busy_ms_per_step']:.2f} ms/step "
            f"({share:.0f}% of wall)"
        )
        print("  " + ", ".join(f"{k} {v:.2f}" for k, v in t["classes_ms_per_step"].items()))
        for k in t["top"]:
            print(f"  {k['ms_per_step']:8.3f} ms  {k['name']:<110} {k['hlo']}")
            if k["source"]:
                print(f"{'':14}<- {k['source'][-160:]}")
    if args.json:
        write_json(args.json, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
