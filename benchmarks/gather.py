"""Window gather throughput (windows/s) and the device-memory footprint of the paper-scale dataset.

    python benchmarks/gather.py                      # CPU-sized dataset (200 episodes)
    python benchmarks/gather.py --episodes 1800      # the paper's dataset size (GPU)

Builds a device-resident WindowDataset of episodes with T frames and contact index c
(frames, flows and text of the right shapes and dtypes, filled with a pattern), jits
`vitacphys_jax.windows.gather`
and times batches of random windows, single seed and vmapped over seeds. The paper-scale
footprint is computed from shapes (1,800 episodes), whatever size was timed.
"""

from __future__ import annotations

import argparse
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from vitacphys_jax import windows as W

# JAX and the window layout (which imports it) are imported by the functions that use them:
# `--help` needs neither.

PAPER_EPISODES = 1800


def footprint(n_episodes: int, length: int, contact: int, text_dim: int) -> dict[str, int]:
    """Bytes per array of a WindowDataset with identical episodes, from shapes alone."""
    from vitacphys_jax import windows as W

    lay = W.layout(np.full(n_episodes, length), np.full(n_episodes, contact))
    sizes = {
        "rgb (uint8)": lay.n_frames * int(np.prod(W.RGB_HW3)),
        "tactile (uint8)": lay.n_frames * int(np.prod(W.TACTILE_HW)),
        "rgb_flow (float16)": lay.n_flow_rows * W.RGB_HW3[0] * W.RGB_HW3[1] * 2 * 2,
        "tactile_flow (float16)": lay.n_flow_rows * int(np.prod(W.TACTILE_HW)) * 2 * 2,
        "text (float16) + mask": n_episodes * W.TEXT_LEN * (text_dim * 2 + 1),
        "tables and labels": n_episodes * (8 * 4 + 4),
    }
    sizes["total"] = sum(sizes.values())
    return sizes


def _pattern(shape, dtype, salt: int):
    """Cheap non-constant content (gather speed does not depend on the values)."""
    import jax.numpy as jnp

    n = int(np.prod(shape))
    return (
        ((jnp.arange(n, dtype=jnp.uint32) * jnp.uint32(2654435761) + jnp.uint32(salt)) % 251)
        .astype(dtype)
        .reshape(shape)
    )


def filled_dataset(n_episodes: int, length: int, contact: int, text_dim: int) -> W.WindowDataset:
    """A WindowDataset of the right shapes and dtypes, filled on the device."""
    import jax
    import jax.numpy as jnp

    from vitacphys_jax import windows as W

    lay = W.layout(np.full(n_episodes, length), np.full(n_episodes, contact))
    n = n_episodes
    fill = jax.jit(_pattern, static_argnums=(0, 1, 2))
    return W.WindowDataset(
        rgb=fill((lay.n_frames, *W.RGB_HW3), jnp.uint8, 1),
        tactile=fill((lay.n_frames, *W.TACTILE_HW), jnp.uint8, 2),
        rgb_flow=fill((lay.n_flow_rows, *W.RGB_HW3[:2], 2), jnp.float16, 3).at[0].set(0),
        tactile_flow=fill((lay.n_flow_rows, *W.TACTILE_HW, 2), jnp.float16, 4).at[0].set(0),
        frame_offset=jnp.asarray(lay.frame_offset, jnp.int32),
        length=jnp.full(n, length, jnp.int32),
        contact=jnp.full(n, contact, jnp.int32),
        flow_offset=jnp.asarray(lay.flow_offset, jnp.int32),
        n_stride_pairs=jnp.asarray(lay.n_stride_pairs, jnp.int32),
        mass_class=jnp.zeros(n, jnp.int32),
        friction_class=jnp.zeros(n, jnp.int32),
        stiffness=jnp.ones(n, jnp.float32),
        text=fill((n, W.TEXT_LEN, text_dim), jnp.float16, 5),
        text_mask=jnp.ones((n, W.TEXT_LEN), bool),
    )


def time_gather(fn, dataset, episode_IxB, t_IxB, repeats: int) -> float:
    """Seconds per call, best of `repeats` passes over the precomputed index batches."""
    import jax

    jax.block_until_ready(fn(dataset, episode_IxB[0], t_IxB[0]))  # compile
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for i in range(episode_IxB.shape[0]):
            out = fn(dataset, episode_IxB[i], t_IxB[i])
        jax.block_until_ready(out)
        best = min(best, (time.perf_counter() - start) / episode_IxB.shape[0])
    return best


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--length", type=int, default=35, help="frames per episode (T)")
    parser.add_argument("--contact", type=int, default=5, help="contact index (c)")
    parser.add_argument("--text-dim", type=int, default=384)
    parser.add_argument("--batches", type=int, nargs="+", default=[32, 128])
    parser.add_argument("--seeds", type=int, default=3, help="seed axis of the vmapped gather")
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    import jax
    import jax.numpy as jnp

    from vitacphys_jax import windows as W

    device = jax.devices()[0]
    print(f"device: {device.platform} ({device.device_kind}), jax {jax.__version__}")
    dataset = filled_dataset(args.episodes, args.length, args.contact, args.text_dim)
    jax.block_until_ready(dataset)
    print(
        f"timed dataset: {args.episodes} episodes x T={args.length}, c={args.contact}: "
        f"{W.nbytes(dataset) / 2**30:.2f} GiB on the device"
    )

    rng = np.random.default_rng(0)
    gather = jax.jit(W.gather)
    seeded = jax.jit(jax.vmap(W.gather, in_axes=(None, 0, 0)))
    rows = []
    for batch in args.batches:
        episode = rng.integers(0, args.episodes, (args.iters, batch))
        t = rng.integers(args.contact, args.length, (args.iters, batch))
        seconds = time_gather(
            gather,
            dataset,
            jnp.asarray(episode, jnp.int32),
            jnp.asarray(t, jnp.int32),
            args.repeats,
        )
        rows.append((f"B={batch}", batch / seconds, seconds * 1e3))
        episode_s = rng.integers(0, args.episodes, (args.iters, args.seeds, batch))
        t_s = rng.integers(args.contact, args.length, (args.iters, args.seeds, batch))
        seconds = time_gather(
            seeded,
            dataset,
            jnp.asarray(episode_s, jnp.int32),
            jnp.asarray(t_s, jnp.int32),
            args.repeats,
        )
        rows.append(
            (f"S={args.seeds} x B={batch} (vmap)", args.seeds * batch / seconds, seconds * 1e3)
        )
    window_mb = (
        15 * (np.prod(W.RGB_HW3) + np.prod(W.TACTILE_HW))
        + 14 * (90 * 160 + 180 * 40) * 4
        + W.TEXT_LEN * args.text_dim * 2
    ) / 1e6
    print(f"\n{'gather':<28}{'windows/s':>12}{'ms/call':>10}   ({window_mb:.2f} MB per window)")
    for name, rate, ms in rows:
        print(f"{name:<28}{rate:>12,.0f}{ms:>10.2f}")

    sizes = footprint(PAPER_EPISODES, args.length, args.contact, args.text_dim)
    print(
        f"\npaper-scale footprint ({PAPER_EPISODES} episodes x T={args.length}, "
        f"c={args.contact}, D={args.text_dim}):"
    )
    for name, size in sizes.items():
        print(f"  {name:<24}{size / 2**30:>8.2f} GiB")


if __name__ == "__main__":
    main()
