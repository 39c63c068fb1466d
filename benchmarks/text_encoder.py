"""Throughput of the frozen text encoder: descriptions per second, end to end.

Encodes N scene-describer descriptions (typical length ~100 tokens) and N long VLM-like
descriptions (~200 tokens) with `vitacphys_jax.text.encode_texts`, for several batch sizes, compute
dtypes and padding schemes (fixed 256 tokens, which compiles once, or length buckets 64/128/256).
Times are wall-clock after a warm-up call that compiles every shape; that first call (compilation
plus one pass) is reported as "first s". Runs unchanged on CPU and GPU; prints the device and a
results table.

  python benchmarks/text_encoder.py [--n 128] [--batch-sizes 32,128] [--dtypes float32,bfloat16]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from rich.console import Console
from rich.table import Table

from data_pipeline.describers import PreContactView
from data_pipeline.scene_describer import SceneDescriber

# JAX and the text encoder are imported by the functions that run: `--help` needs neither.

SHAPES = ("cylinder", "box", "sphere", "capsule", "ellipsoid")
MATERIALS = ("plastic", "metal", "glass", "cardboard", "foam", "rubber", "ceramic", "fruit")
FINISHES = ("glossy", "matte", "textured", "satin")


def scene_texts(n: int, seed: int = 0) -> list[str]:
    rng = np.random.default_rng(seed)
    frames = np.zeros((5, 90, 160, 3), np.uint8)
    texts = []
    for i in range(n):
        dims = rng.integers(30, 250, 3)
        view = PreContactView(
            episode_id=f"bench-{i:05d}",
            category=str(rng.choice(["cups", "bottles", "boxes", "cans", "fruit", "sponges"])),
            protocol="vertical",
            embodiment="human",
            trial=0,
            frames=frames,
            appearance={
                "appearance_shape": str(rng.choice(SHAPES)),
                "appearance_size_mm": "x".join(str(d) for d in dims),
                "appearance_color": ",".join(f"{c:.2f}" for c in rng.random(3)),
                "appearance_material": str(rng.choice(MATERIALS)),
                "appearance_finish": str(rng.choice(FINISHES)),
                "appearance_fill": f"{rng.random():.2f}",
            },
        )
        texts.append(SceneDescriber().describe(view))
    return texts


def long_texts(short: list[str]) -> list[str]:
    # A VLM answer near the 120-word limit of the prompt: two scene descriptions back to back.
    return [a + " " + b for a, b in zip(short, short[1:] + short[:1])]


def run(encoder, texts, batch_size, buckets) -> tuple[float, float]:
    from vitacphys_jax.text import encode_texts

    t0 = time.perf_counter()
    encode_texts(encoder, texts, batch_size=batch_size, length_buckets=buckets)  # compiles
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    encode_texts(encoder, texts, batch_size=batch_size, length_buckets=buckets)
    return compile_s, time.perf_counter() - t0


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=128, help="descriptions per measurement")
    parser.add_argument("--batch-sizes", default="32,128")
    parser.add_argument("--dtypes", default="float32,bfloat16")
    parser.add_argument("--encoder", default=None, help="sentence-transformers folder")
    args = parser.parse_args()
    import jax

    from vitacphys_jax.text import load_text_encoder
    from vitacphys_jax.text.tokenizer import tokenize

    device = jax.devices()[0]
    console = Console(width=110)
    console.print(
        f"device: {device.platform} {device.device_kind} ({jax.device_count()} visible); "
        f"host CPU: {cpu_model()}; jax {jax.__version__}"
    )
    short = scene_texts(args.n)
    sets = {"scene": short, "long": long_texts(short)}
    table = Table(
        title=f"text encoder throughput ({args.encoder or 'all-MiniLM-L6-v2'}), "
        f"{args.n} descriptions per row, {device.platform}"
    )
    for col in (
        "D",
        "dtype",
        "texts",
        "tokens",
        "batch",
        "padding",
        "first s",
        "texts/s",
        "ms/text",
    ):
        table.add_column(col, justify="right")
    for dtype in args.dtypes.split(","):
        encoder = load_text_encoder(args.encoder, dtype=dtype)
        for name, texts in sets.items():
            _, tmask, _ = tokenize(
                encoder.tokenizer, texts, seq_len=256, max_tokens=encoder.max_tokens
            )
            mean_tokens = float(tmask.sum(1).mean())
            for batch_size in (int(b) for b in args.batch_sizes.split(",")):
                for padding, buckets in (("fixed 256", None), ("buckets", (64, 128, 256))):
                    compile_s, run_s = run(encoder, texts, batch_size, buckets)
                    table.add_row(
                        str(encoder.dim),
                        dtype,
                        name,
                        f"{mean_tokens:.0f}",
                        str(batch_size),
                        padding,
                        f"{compile_s:.1f}",
                        f"{len(texts) / run_s:.1f}",
                        f"{1000 * run_s / len(texts):.2f}",
                    )
                    console.print(
                        f"  {dtype} {name} batch {batch_size} {padding}: "
                        f"{len(texts) / run_s:.1f} texts/s"
                    )
    console.print(table)


if __name__ == "__main__":
    main()
