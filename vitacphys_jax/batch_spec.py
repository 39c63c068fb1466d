"""The batch contract of docs/architecture.md ("The batch"): shapes, dtypes, checks, examples.

A batch of B windows is a dict of arrays; with several seeds every array gains a leading (S,) axis.
`validate_batch` is called by the model at trace time, so a wrong shape fails with the key, the
shape it has and the shape expected, before any compilation.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax.config import ModelConfig

NUM_FRAMES = 15
NUM_FLOWS = NUM_FRAMES - 1
NUM_TEXT_TOKENS = 257
RGB_HW = (90, 160)
TACTILE_HW = (180, 40)


def pooled_hw(cfg: ModelConfig) -> tuple[tuple[int, int], tuple[int, int]]:
    """(visual, tactile) frame sizes after the streams' average pooling."""
    fv, ft = cfg.visual_downscale, cfg.input_downscale
    return (RGB_HW[0] // fv, RGB_HW[1] // fv), (TACTILE_HW[0] // ft, TACTILE_HW[1] // ft)


def batch_spec(cfg: ModelConfig, batch_size: int) -> dict[str, jax.ShapeDtypeStruct]:
    """ShapeDtypeStructs of every batch key for `batch_size` windows (with `cfg.pooled_inputs`,
    frames and flows float32 at `pooled_hw`)."""
    b = batch_size
    if cfg.pooled_inputs:
        (rgb_hw, tactile_hw), frames, flows = pooled_hw(cfg), jnp.float32, jnp.float32
    else:
        rgb_hw, tactile_hw, frames, flows = RGB_HW, TACTILE_HW, jnp.uint8, jnp.float16
    return {
        "rgb": jax.ShapeDtypeStruct((b, NUM_FRAMES, *rgb_hw, 3), frames),
        "tactile": jax.ShapeDtypeStruct((b, NUM_FRAMES, *tactile_hw, 1), frames),
        "rgb_flow": jax.ShapeDtypeStruct((b, NUM_FLOWS, *rgb_hw, 2), flows),
        "tactile_flow": jax.ShapeDtypeStruct((b, NUM_FLOWS, *tactile_hw, 2), flows),
        "text": jax.ShapeDtypeStruct((b, NUM_TEXT_TOKENS, cfg.text_dim), jnp.float16),
        "text_mask": jax.ShapeDtypeStruct((b, NUM_TEXT_TOKENS), jnp.bool_),
        "mass_class": jax.ShapeDtypeStruct((b,), jnp.int32),
        "friction_class": jax.ShapeDtypeStruct((b,), jnp.int32),
        "stiffness": jax.ShapeDtypeStruct((b,), jnp.float32),
        "episode": jax.ShapeDtypeStruct((b,), jnp.int32),
        "t": jax.ShapeDtypeStruct((b,), jnp.int32),
        "weight": jax.ShapeDtypeStruct((b,), jnp.float32),
    }


def random_batch(
    rng: np.random.Generator | int, cfg: ModelConfig, batch_size: int
) -> dict[str, jax.Array]:
    """A batch of random inputs and labels with the contract's shapes and dtypes.

    For initialisation, tests and benchmarks. Drawn on the host from a NumPy generator (or seed):
    nothing to compile. Stiffness labels are log-uniform in [0.1, 10] N/mm, text masks keep a
    random-length prefix (the sentence token is always real), weights are 1.
    """
    rng = np.random.default_rng(rng)
    spec = batch_spec(cfg, batch_size)
    batch = {}
    for name in ("rgb", "tactile"):
        frames = rng.integers(0, 256, spec[name].shape, dtype=np.uint8)
        batch[name] = frames / np.float32(255) if cfg.pooled_inputs else frames
    for name in ("rgb_flow", "tactile_flow", "text"):
        batch[name] = rng.standard_normal(spec[name].shape, np.float32).astype(spec[name].dtype)
    lengths_B = rng.integers(1, NUM_TEXT_TOKENS + 1, batch_size)
    batch["text_mask"] = np.arange(NUM_TEXT_TOKENS)[None, :] < lengths_B[:, None]
    for name in ("mass_class", "friction_class"):
        batch[name] = rng.integers(0, 3, batch_size).astype(np.int32)
    batch["stiffness"] = (10.0 ** rng.uniform(-1.0, 1.0, batch_size)).astype(np.float32)
    batch["episode"] = np.arange(batch_size, dtype=np.int32)
    batch["t"] = np.full((batch_size,), 29, np.int32)
    batch["weight"] = np.ones((batch_size,), np.float32)
    return {k: jnp.asarray(v) for k, v in batch.items()}


def required_input_keys(cfg: ModelConfig) -> tuple[str, ...]:
    """Input keys the model reads under `cfg.ablation` (removed streams need no data)."""
    keys = []
    streams = cfg.streams
    if "visual_content" in streams:
        keys.append("rgb")
    if "visual_motion" in streams:
        keys.append("rgb_flow")
    if "tactile_content" in streams:
        keys.append("tactile")
    if "tactile_motion" in streams:
        keys.append("tactile_flow")
    if cfg.uses_text:
        keys += ["text", "text_mask"]
    return tuple(keys)


def validate_batch(batch: Mapping[str, jax.Array], cfg: ModelConfig) -> int:
    """Check the input keys the model reads; return B.

    Raises:
      KeyError: a required key is missing (the message names it and the ablation).
      ValueError: a key has the wrong rank, sizes or dtype kind (the message names the key,
        what it has and what is expected).
    """
    required = required_input_keys(cfg)
    missing = [k for k in required if k not in batch]
    if missing:
        raise KeyError(
            f"batch lacks {missing}; the model with ablation={cfg.ablation!r} reads {required}"
        )
    spec = batch_spec(cfg, 1)
    sizes = {}
    for name in required:
        x = batch[name]
        want = spec[name].shape[1:]
        if x.ndim != len(want) + 1 or tuple(x.shape[1:]) != want:
            raise ValueError(
                f"batch[{name!r}] has shape {tuple(x.shape)}; "
                f"expected (B, {', '.join(map(str, want))})"
            )
        want_kind = np.dtype(spec[name].dtype).kind
        have_kind = np.dtype(x.dtype).kind
        if want_kind != have_kind and not (want_kind == "f" and have_kind == "f"):
            raise ValueError(
                f"batch[{name!r}] has dtype {x.dtype}; expected {np.dtype(spec[name].dtype)}"
            )
        sizes[name] = x.shape[0]
    if len(set(sizes.values())) > 1:
        raise ValueError(f"batch keys disagree on the batch size B: {sizes}")
    return next(iter(sizes.values()))
