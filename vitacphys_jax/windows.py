"""Device-resident dataset and the jitted window gather (paper: "Problem Formulation", Fig. 4C).

For an episode with T frames and contact index c, a window ends at t in [c, T-1]:
the 30-frame queue is q_k = max(t - 29 + k, c), the 15 sampled frames are s_j = q_{2j+1} =
max(t - 28 + 2j, c) and flow_j = Farneback(frame[s_j], frame[s_{j+1}]) for j = 0..13. The only
frame pairs any window needs are (i, i+2) for c <= i <= T-3 and (c, c+1); pairs that padding makes
identical have zero flow.

Layout of `WindowDataset` (all episodes concatenated, pure indexing in the gather):
- frames: only frames c..T-1 of each episode are kept (no window reads an earlier frame); frame
  i of episode e is row `frame_offset[e] + i - c`;
- flows: row 0 is an all-zero flow shared by every padded pair; pair (i, i+2) of episode e is row
  `flow_offset[e] + i - c`, and (c, c+1) is row `flow_offset[e] + n_stride_pairs[e]`
  (the order of `flow_pairs`).
The host-side helpers at the bottom enumerate windows with NumPy (evaluation: every window,
padded with weight 0; training: a seeded sample per episode).

Pass the dataset to jitted functions as an argument (never close over it: a closed-over array is
baked into the compiled program as a constant). With several devices, replicate it by passing a
replicated sharding as `device` to `make_window_dataset`.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

QUEUE_LEN = 30
STRIDE = 2
N_SAMPLED = QUEUE_LEN // STRIDE  # 15 frames
N_FLOWS = N_SAMPLED - 1  # 14 flows
TEXT_LEN = 257
RGB_HW3 = (90, 160, 3)
TACTILE_HW = (180, 40)


class WindowDataset(NamedTuple):
    """All episodes on the device. F frames, P flow rows (row 0 is zero), N episodes, D text width.

    rgb `(F, 90, 160, 3)` uint8; tactile `(F, 180, 40)` uint8; rgb_flow `(P, 90, 160, 2)` float16;
    tactile_flow `(P, 180, 40, 2)` float16; frame_offset, length, contact, flow_offset,
    n_stride_pairs, mass_class, friction_class `(N,)` int32; stiffness `(N,)` float32 (N/mm);
    text `(N, 257, D)` float16; text_mask `(N, 257)` bool.
    """

    rgb: jax.Array
    tactile: jax.Array
    rgb_flow: jax.Array
    tactile_flow: jax.Array
    frame_offset: jax.Array
    length: jax.Array
    contact: jax.Array
    flow_offset: jax.Array
    n_stride_pairs: jax.Array
    mass_class: jax.Array
    friction_class: jax.Array
    stiffness: jax.Array
    text: jax.Array
    text_mask: jax.Array


# ----------------------------------------------------------------------------------- layout (host)


def _check_tables(length, contact) -> tuple[np.ndarray, np.ndarray]:
    length_N = np.asarray(length, dtype=np.int64).reshape(-1)
    contact_N = np.asarray(contact, dtype=np.int64).reshape(-1)
    if length_N.shape != contact_N.shape:
        raise ValueError(f"length has {length_N.size} episodes, contact has {contact_N.size}")
    bad = np.flatnonzero((contact_N < 0) | (contact_N >= length_N))
    if bad.size:
        e = int(bad[0])
        raise ValueError(f"episode {e}: contact index {contact_N[e]} not in [0, T={length_N[e]})")
    return length_N, contact_N


def flow_pairs(length: int, contact: int) -> np.ndarray:
    """`(P, 2)` int64 frame pairs whose flow an episode's windows need, in storage order.

    (i, i+2) for c <= i <= T-3, then (c, c+1) when T-1 >= c+1.
    """
    length, contact = int(length), int(contact)
    _check_tables([length], [contact])
    pairs = [(i, i + STRIDE) for i in range(contact, length - STRIDE)]
    if length - 1 >= contact + 1:
        pairs.append((contact, contact + 1))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


class Layout(NamedTuple):
    """Row tables of a `WindowDataset` (host NumPy, `(N,)` int64 each) and its total sizes."""

    frame_offset: np.ndarray
    flow_offset: np.ndarray
    n_stride_pairs: np.ndarray
    n_frames: int  # F
    n_flow_rows: int  # P, including the zero row


def layout(length, contact) -> Layout:
    """Where each episode's frames and flows go in the concatenated arrays."""
    length_N, contact_N = _check_tables(length, contact)
    frames_N = length_N - contact_N
    n_stride_N = np.maximum(length_N - STRIDE - contact_N, 0)
    pairs_N = n_stride_N + (frames_N >= 2)
    frame_offset = np.concatenate([[0], np.cumsum(frames_N)[:-1]]).astype(np.int64)
    flow_offset = 1 + np.concatenate([[0], np.cumsum(pairs_N)[:-1]]).astype(np.int64)
    return Layout(
        frame_offset=frame_offset[: length_N.size],
        flow_offset=flow_offset[: length_N.size],
        n_stride_pairs=n_stride_N,
        n_frames=int(frames_N.sum()),
        n_flow_rows=int(1 + pairs_N.sum()),
    )


def make_window_dataset(
    *,
    rgb,
    tactile,
    rgb_flow,
    tactile_flow,
    length,
    contact,
    mass_class,
    friction_class,
    stiffness,
    text,
    text_mask,
    device=None,
) -> WindowDataset:
    """Check host arrays against `layout(length, contact)` and put them on the device.

    Args:
      rgb `(F, 90, 160, 3)` uint8 and tactile `(F, 180, 40)` uint8: frames c..T-1 of every episode,
      concatenated; rgb_flow `(P, 90, 160, 2)` and tactile_flow `(P, 180, 40, 2)` float16: the zero
      row, then each episode's `flow_pairs` in order; length, contact, mass_class, friction_class
      `(N,)` int; stiffness `(N,)` float (N/mm); text `(N, 257, D)` float16;
      text_mask `(N, 257)` bool.
      device: a `jax.Device` or sharding for `jax.device_put` (default device when None).
    """
    length_N, contact_N = _check_tables(length, contact)
    lay = layout(length_N, contact_N)
    n = length_N.size
    expected = {
        "rgb": ((lay.n_frames, *RGB_HW3), np.uint8),
        "tactile": ((lay.n_frames, *TACTILE_HW), np.uint8),
        "rgb_flow": ((lay.n_flow_rows, *RGB_HW3[:2], 2), np.float16),
        "tactile_flow": ((lay.n_flow_rows, *TACTILE_HW, 2), np.float16),
        "mass_class": ((n,), None),
        "friction_class": ((n,), None),
        "stiffness": ((n,), None),
        "text": ((n, TEXT_LEN, None), np.float16),
        "text_mask": ((n, TEXT_LEN), np.bool_),
    }
    given = {
        "rgb": rgb,
        "tactile": tactile,
        "rgb_flow": rgb_flow,
        "tactile_flow": tactile_flow,
        "mass_class": mass_class,
        "friction_class": friction_class,
        "stiffness": stiffness,
        "text": text,
        "text_mask": text_mask,
    }
    for name, (shape, dtype) in expected.items():
        value = given[name]
        ok_shape = len(value.shape) == len(shape) and all(
            s is None or s == v for s, v in zip(shape, value.shape)
        )
        if not ok_shape:
            raise ValueError(f"{name}: shape {tuple(value.shape)}, expected {shape} (None = any)")
        if dtype is not None and np.dtype(value.dtype) != np.dtype(dtype):
            raise ValueError(f"{name}: dtype {value.dtype}, expected {np.dtype(dtype)}")
    if np.any(np.asarray(rgb_flow[:1]) != 0) or np.any(np.asarray(tactile_flow[:1]) != 0):
        raise ValueError("flow row 0 must be the all-zero flow of padded pairs")
    host = WindowDataset(
        rgb=rgb,
        tactile=tactile,
        rgb_flow=rgb_flow,
        tactile_flow=tactile_flow,
        frame_offset=lay.frame_offset.astype(np.int32),
        length=length_N.astype(np.int32),
        contact=contact_N.astype(np.int32),
        flow_offset=lay.flow_offset.astype(np.int32),
        n_stride_pairs=lay.n_stride_pairs.astype(np.int32),
        mass_class=np.asarray(mass_class, np.int32),
        friction_class=np.asarray(friction_class, np.int32),
        stiffness=np.asarray(stiffness, np.float32),
        text=text,
        text_mask=text_mask,
    )
    return WindowDataset(*(jax.device_put(x, device) for x in host))


@functools.partial(jax.jit, static_argnames=("factor", "scale"))
def _pool_rows(rows: jax.Array, factor: int, scale: str | None) -> jax.Array:
    """(R, H, W, C) rows pooled as a content (`scale` given) or motion (`scale` None) stream
    pools them; module-level, so that every run of one process reuses its compiled programs."""
    from vitacphys_jax.encoders import pool_content, pool_motion

    if scale is None:
        return pool_motion(rows[None], factor)[0]
    return pool_content(rows[None], factor, scale)[0]


def pool_window_dataset(
    dataset: WindowDataset, visual_factor: int, tactile_factor: int, tactile_scale: str = "linear",
    rows_per_call: int = 512,
) -> WindowDataset:
    """The dataset as the streams see it, once: frames scaled and pooled by
    `encoders.pool_content` (rgb `(F, 90/fv, 160/fv, 3)`, tactile `(F, 180/ft, 40/ft)`) and flows
    by `pool_motion` (`(P, ..., 2)`), all float32; the tables and text unchanged. A model built
    with `ModelConfig.pooled_inputs` reads its gathered windows as the same model without it reads
    the full-size ones (up to rounding), so a training loop pays the pooling once per frame
    instead of once per frame, window and step. Pooled `rows_per_call` rows at a time, so that no
    full-size float32 copy of the dataset is made, and a dataset of any length reuses the same
    compiled programs.
    """

    def pooled(x, factor, scale):
        parts = []
        for i in range(0, x.shape[0], rows_per_call):
            block = x[i : i + rows_per_call]
            n = block.shape[0]
            # the last block padded to full size (not the whole array: no copy of the dataset),
            # so that one compiled program per array kind serves a dataset of any length
            if n < rows_per_call:
                pad = jnp.zeros((rows_per_call - n, *x.shape[1:]), x.dtype)
                block = jnp.concatenate([block, pad])
            parts.append(_pool_rows(block, factor, scale)[:n])
        return jnp.concatenate(parts) if len(parts) > 1 else parts[0]

    return dataset._replace(
        rgb=pooled(dataset.rgb, visual_factor, "linear"),
        tactile=pooled(dataset.tactile[..., None], tactile_factor, tactile_scale)[..., 0],
        rgb_flow=pooled(dataset.rgb_flow, visual_factor, None),
        tactile_flow=pooled(dataset.tactile_flow, tactile_factor, None),
    )


def nbytes(dataset: WindowDataset) -> int:
    """Total bytes of the dataset's arrays (works on arrays or `jax.ShapeDtypeStruct`s)."""
    return int(sum(np.prod(x.shape) * np.dtype(x.dtype).itemsize for x in dataset))


# ------------------------------------------------------------------------------ gather (device)


def sampled_frames(contact, t):
    """`(B, 15)` int32 sampled frame indices s_j = max(t - 28 + 2j, c) for `(B,)` contact and t."""
    j_1J = jnp.arange(N_SAMPLED, dtype=jnp.int32)[None, :]
    a_BJ = t[:, None] - (QUEUE_LEN - STRIDE) + STRIDE * j_1J
    return jnp.maximum(a_BJ, contact[:, None])


def gather(dataset: WindowDataset, episode, t, weight=None) -> dict:
    """Build a batch of windows by pure indexing (jittable; vmap over a seed axis of indices).

    Args:
      dataset: the device-resident `WindowDataset`.
      episode: `(B,)` int episode indices. t: `(B,)` int window end frames, c <= t <= T-1 (not
        checked on the device: out-of-range indices are clipped; the host enumerators below only
        produce valid ones).
      weight: optional `(B,)` float window weights; ones when None.
    Returns:
      the batch dict of docs/architecture.md: rgb `(B, 15, 90, 160, 3)` uint8, tactile
      `(B, 15, 180, 40, 1)` uint8, rgb_flow `(B, 14, 90, 160, 2)` float16, tactile_flow
      `(B, 14, 180, 40, 2)` float16, text `(B, 257, D)` float16, text_mask `(B, 257)` bool,
      mass_class / friction_class `(B,)` int32, stiffness `(B,)` float32, episode / t `(B,)` int32,
      weight `(B,)` float32.
    """
    episode_B = jnp.asarray(episode, dtype=jnp.int32)
    t_B = jnp.asarray(t, dtype=jnp.int32)

    def take(x, idx):
        return jnp.take(x, idx, axis=0, mode="clip")

    c_B = take(dataset.contact, episode_B)
    frame_BJ = (
        take(dataset.frame_offset, episode_B)[:, None] + sampled_frames(c_B, t_B) - c_B[:, None]
    )
    # Flow j joins max(a, c) and max(a + 2, c) with a = t - 28 + 2j: pair (a, a+2) when a >= c,
    # (c, c+1) when a = c - 1, and identical frames (the zero row) when a <= c - 2.
    a_BK = (
        t_B[:, None] - (QUEUE_LEN - STRIDE) + STRIDE * jnp.arange(N_FLOWS, dtype=jnp.int32)[None, :]
    )
    c_B1 = c_B[:, None]
    flow_offset_B1 = take(dataset.flow_offset, episode_B)[:, None]
    flow_BK = jnp.where(
        a_BK >= c_B1,
        flow_offset_B1 + a_BK - c_B1,
        jnp.where(
            a_BK == c_B1 - 1, flow_offset_B1 + take(dataset.n_stride_pairs, episode_B)[:, None], 0
        ),
    )
    if weight is None:
        weight_B = jnp.ones(episode_B.shape, jnp.float32)
    else:
        weight_B = jnp.asarray(weight, dtype=jnp.float32)
    return {
        "rgb": take(dataset.rgb, frame_BJ),
        "tactile": take(dataset.tactile, frame_BJ)[..., None],
        "rgb_flow": take(dataset.rgb_flow, flow_BK),
        "tactile_flow": take(dataset.tactile_flow, flow_BK),
        "text": take(dataset.text, episode_B),
        "text_mask": take(dataset.text_mask, episode_B),
        "mass_class": take(dataset.mass_class, episode_B),
        "friction_class": take(dataset.friction_class, episode_B),
        "stiffness": take(dataset.stiffness, episode_B),
        "episode": episode_B,
        "t": t_B,
        "weight": weight_B,
    }


# -------------------------------------------------------------------------- enumeration (host)


def _host_tables(dataset_or_tables) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(dataset_or_tables, WindowDataset):
        return _check_tables(
            np.asarray(dataset_or_tables.length), np.asarray(dataset_or_tables.contact)
        )
    length, contact = dataset_or_tables
    return _check_tables(length, contact)


def _episode_list(episodes, n_episodes: int) -> np.ndarray:
    episodes_E = np.asarray(episodes, dtype=np.int64).reshape(-1)
    bad = episodes_E[(episodes_E < 0) | (episodes_E >= n_episodes)]
    if bad.size:
        raise ValueError(f"episode index {int(bad[0])} out of range for {n_episodes} episodes")
    return episodes_E


def all_windows(dataset_or_tables, episodes, batch_size: int) -> dict[str, np.ndarray]:
    """Every window of the given episodes, for evaluation.

    Args:
      dataset_or_tables: a `WindowDataset` or a pair `(length, contact)` of `(N,)` arrays.
      episodes: `(E,)` episode indices. batch_size: the result is padded to a multiple of it.
    Returns:
      dict of `(M,)` arrays `episode` (int32), `t` (int32), `weight` (float32): weight is
      1 / (number of windows of its episode), so every episode weighs 1 in total; padding repeats
      a valid window with weight 0. M is a multiple of batch_size.
    """
    if batch_size < 1:
        raise ValueError(f"batch_size={batch_size} must be >= 1")
    length_N, contact_N = _host_tables(dataset_or_tables)
    episodes_E = _episode_list(episodes, length_N.size)
    counts_E = length_N[episodes_E] - contact_N[episodes_E]
    episode_M = np.repeat(episodes_E, counts_E)
    starts_M = np.repeat(np.cumsum(counts_E) - counts_E, counts_E)
    t_M = contact_N[episode_M] + (np.arange(episode_M.size) - starts_M)
    weight_M = 1.0 / np.repeat(counts_E, counts_E).astype(np.float64)
    pad = (-episode_M.size) % batch_size
    if episode_M.size == 0:
        return {
            k: np.zeros(0, d)
            for k, d in (("episode", np.int32), ("t", np.int32), ("weight", np.float32))
        }
    episode_M = np.concatenate([episode_M, np.full(pad, episode_M[0])])
    t_M = np.concatenate([t_M, np.full(pad, t_M[0])])
    weight_M = np.concatenate([weight_M, np.zeros(pad)])
    return {
        "episode": episode_M.astype(np.int32),
        "t": t_M.astype(np.int32),
        "weight": weight_M.astype(np.float32),
    }


def sample_windows(
    rng: np.random.Generator, dataset_or_tables, episodes, per_episode: int
) -> dict[str, np.ndarray]:
    """A seeded epoch of training windows: `per_episode` random windows of every listed episode.

    End frames are drawn without replacement within an episode while it has enough windows
    (with replacement beyond that), and the whole epoch is shuffled.

    Returns:
      dict of `(E * per_episode,)` arrays `episode` (int32), `t` (int32), `weight` (float32 ones).
    """
    if per_episode < 1:
        raise ValueError(f"per_episode={per_episode} must be >= 1")
    length_N, contact_N = _host_tables(dataset_or_tables)
    episodes_E = _episode_list(episodes, length_N.size)
    episode_parts, t_parts = [], []
    for e in episodes_E:
        n = int(length_N[e] - contact_N[e])
        if per_episode <= n:
            offsets = rng.permutation(n)[:per_episode]
        else:
            offsets = rng.integers(0, n, size=per_episode)
        episode_parts.append(np.full(per_episode, e))
        t_parts.append(contact_N[e] + offsets)
    episode_M = np.concatenate(episode_parts) if episode_parts else np.zeros(0, np.int64)
    t_M = np.concatenate(t_parts) if t_parts else np.zeros(0, np.int64)
    order = rng.permutation(episode_M.size)
    return {
        "episode": episode_M[order].astype(np.int32),
        "t": t_M[order].astype(np.int32),
        "weight": np.ones(episode_M.size, np.float32),
    }


def as_batches(
    windows: dict[str, np.ndarray], batch_size: int, drop_remainder: bool = True
) -> dict[str, np.ndarray]:
    """Reshape `(M,)` window arrays to `(M // batch_size, batch_size)` (a scan-ready epoch).

    With drop_remainder the last partial batch is dropped; otherwise M must be a multiple of
    batch_size (as `all_windows` guarantees).
    """
    m = next(iter(windows.values())).shape[0]
    if not drop_remainder and m % batch_size:
        raise ValueError(f"{m} windows are not a multiple of batch_size={batch_size}")
    n = m // batch_size
    return {k: v[: n * batch_size].reshape(n, batch_size, *v.shape[1:]) for k, v in windows.items()}
