"""Window gather against a slow, literal NumPy reference; window enumeration and sampling."""

from itertools import pairwise

import chex
import jax
import numpy as np
import pytest

from vitacphys_jax import windows as W

# (T, c): a long episode, contact at 0, one window only, two windows, T - c < 30, an odd gap.
TABLES = [(40, 7), (12, 0), (5, 4), (6, 4), (35, 5), (9, 2), (1, 0), (31, 0)]


def reference_window(frames_T, flows, t, c):
    """The paper's recipe written out: 30-frame queue, pad with frame c, every 2nd frame, flows."""
    queue = [max(t - 29 + k, c) for k in range(30)]
    sampled = queue[1::2]
    assert len(sampled) == 15 and sampled[-1] == t
    rgb = np.stack([frames_T["rgb"][s] for s in sampled])
    tactile = np.stack([frames_T["tactile"][s] for s in sampled])[..., None]
    rgb_flow, tactile_flow = [], []
    for a, b in pairwise(sampled):
        if a == b:
            rgb_flow.append(np.zeros((90, 160, 2), np.float16))
            tactile_flow.append(np.zeros((180, 40, 2), np.float16))
        else:
            rgb_flow.append(flows[(a, b)][0])
            tactile_flow.append(flows[(a, b)][1])
    return rgb, tactile, np.stack(rgb_flow), np.stack(tactile_flow)


@pytest.fixture(scope="module")
def world():
    """Random frames and a flow per pair (keyed by pair) per episode, packed in a WindowDataset."""
    rng = np.random.default_rng(0)
    length = np.array([t for t, _ in TABLES])
    contact = np.array([c for _, c in TABLES])
    episodes, rgb_rows, tac_rows, rgb_flow_rows, tac_flow_rows = [], [], [], [], []
    for T, c in TABLES:
        frames = {
            "rgb": rng.integers(0, 256, (T, 90, 160, 3), dtype=np.uint8),
            "tactile": rng.integers(0, 256, (T, 180, 40), dtype=np.uint8),
        }
        pairs = W.flow_pairs(T, c)
        flows = {
            (int(a), int(b)): (
                rng.normal(size=(90, 160, 2)).astype(np.float16),
                rng.normal(size=(180, 40, 2)).astype(np.float16),
            )
            for a, b in pairs
        }
        episodes.append((frames, flows))
        rgb_rows.append(frames["rgb"][c:])
        tac_rows.append(frames["tactile"][c:])
        rgb_flow_rows += [flows[(int(a), int(b))][0] for a, b in pairs]
        tac_flow_rows += [flows[(int(a), int(b))][1] for a, b in pairs]
    n = len(TABLES)
    text = rng.normal(size=(n, 257, 8)).astype(np.float16)
    text_mask = rng.random((n, 257)) < 0.5
    dataset = W.make_window_dataset(
        rgb=np.concatenate(rgb_rows),
        tactile=np.concatenate(tac_rows),
        rgb_flow=np.stack([np.zeros((90, 160, 2), np.float16), *rgb_flow_rows]),
        tactile_flow=np.stack([np.zeros((180, 40, 2), np.float16), *tac_flow_rows]),
        length=length,
        contact=contact,
        mass_class=np.arange(n) % 3,
        friction_class=(np.arange(n) + 1) % 3,
        stiffness=np.linspace(0.5, 9.0, n),
        text=text,
        text_mask=text_mask,
    )
    return dataset, episodes, text, text_mask


def test_flow_pairs_hand_worked():
    np.testing.assert_array_equal(W.flow_pairs(6, 1), [(1, 3), (2, 4), (3, 5), (1, 2)])
    np.testing.assert_array_equal(W.flow_pairs(2, 0), [(0, 1)])
    assert W.flow_pairs(3, 2).shape == (0, 2)
    with pytest.raises(ValueError, match="contact index 3"):
        W.flow_pairs(3, 3)


@pytest.mark.parametrize("T,c", TABLES)
def test_flow_pairs_are_exactly_the_pairs_windows_use(T, c):
    used = set()
    for t in range(c, T):
        queue = [max(t - 29 + k, c) for k in range(30)]
        sampled = queue[1::2]
        used |= {(a, b) for a, b in pairwise(sampled) if a != b}
    assert used == {tuple(map(int, p)) for p in W.flow_pairs(T, c)}


def test_gather_matches_reference_window_by_window(world):
    dataset, episodes, text, text_mask = world
    windows = W.all_windows(dataset, np.arange(len(TABLES)), batch_size=16)
    batch = jax.jit(W.gather)(dataset, windows["episode"], windows["t"], windows["weight"])
    m = windows["episode"].size
    chex.assert_shape(batch["rgb"], (m, 15, 90, 160, 3))
    chex.assert_shape(batch["tactile"], (m, 15, 180, 40, 1))
    chex.assert_shape(batch["rgb_flow"], (m, 14, 90, 160, 2))
    chex.assert_shape(batch["tactile_flow"], (m, 14, 180, 40, 2))
    chex.assert_shape(batch["text"], (m, 257, 8))
    expected_dtypes = {
        "rgb": np.uint8,
        "tactile": np.uint8,
        "rgb_flow": np.float16,
        "tactile_flow": np.float16,
        "text": np.float16,
        "text_mask": np.bool_,
        "mass_class": np.int32,
        "friction_class": np.int32,
        "stiffness": np.float32,
        "episode": np.int32,
        "t": np.int32,
        "weight": np.float32,
    }
    assert {k: np.dtype(v.dtype) for k, v in batch.items()} == {
        k: np.dtype(v) for k, v in expected_dtypes.items()
    }
    host = jax.tree.map(np.asarray, batch)
    for i in range(m):
        e, t = int(windows["episode"][i]), int(windows["t"][i])
        frames, flows = episodes[e]
        rgb, tactile, rgb_flow, tactile_flow = reference_window(frames, flows, t, TABLES[e][1])
        np.testing.assert_array_equal(host["rgb"][i], rgb)
        np.testing.assert_array_equal(host["tactile"][i], tactile)
        np.testing.assert_array_equal(host["rgb_flow"][i], rgb_flow)
        np.testing.assert_array_equal(host["tactile_flow"][i], tactile_flow)
        np.testing.assert_array_equal(host["text"][i], text[e])
        np.testing.assert_array_equal(host["text_mask"][i], text_mask[e])
        assert host["mass_class"][i] == e % 3 and host["friction_class"][i] == (e + 1) % 3
        assert host["stiffness"][i] == np.float32(np.linspace(0.5, 9.0, len(TABLES))[e])
        assert host["episode"][i] == e and host["t"][i] == t


def test_gather_vmaps_over_a_seed_axis(world):
    dataset = world[0]
    rng = np.random.default_rng(1)
    picks = [W.sample_windows(rng, dataset, np.arange(len(TABLES)), 2) for _ in range(3)]
    episode_S = np.stack([p["episode"][:6] for p in picks])
    t_S = np.stack([p["t"][:6] for p in picks])
    batched = jax.jit(jax.vmap(W.gather, in_axes=(None, 0, 0)))(dataset, episode_S, t_S)
    chex.assert_shape(batched["rgb_flow"], (3, 6, 14, 90, 160, 2))
    for s in range(3):
        single = W.gather(dataset, episode_S[s], t_S[s])
        for key in single:
            np.testing.assert_array_equal(np.asarray(batched[key][s]), np.asarray(single[key]))


def test_all_windows_covers_each_window_once_with_episode_weights():
    length, contact = np.array([10, 4, 33]), np.array([3, 3, 0])
    out = W.all_windows((length, contact), [2, 0, 1], batch_size=8)
    m = (10 - 3) + 1 + 33
    assert out["episode"].size % 8 == 0 and out["episode"].size >= m
    real = out["weight"] > 0
    pairs = list(zip(out["episode"][real].tolist(), out["t"][real].tolist()))
    expected = [(e, t) for e in (2, 0, 1) for t in range(contact[e], length[e])]
    assert pairs == expected
    for e in range(3):
        np.testing.assert_allclose(
            out["weight"][real & (out["episode"] == e)].sum(), 1.0, rtol=1e-6
        )
    assert np.all(out["weight"][~real] == 0) and (~real).sum() == out["episode"].size - m
    batches = W.as_batches(out, 8, drop_remainder=False)
    assert batches["t"].shape == (out["t"].size // 8, 8)


def test_sample_windows_seeded_and_in_range():
    length, contact = np.array([10, 4, 33, 2]), np.array([3, 3, 0, 1])
    a = W.sample_windows(np.random.default_rng(5), (length, contact), [0, 1, 2, 3], per_episode=3)
    b = W.sample_windows(np.random.default_rng(5), (length, contact), [0, 1, 2, 3], per_episode=3)
    c = W.sample_windows(np.random.default_rng(6), (length, contact), [0, 1, 2, 3], per_episode=3)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["t"], c["t"]) or not np.array_equal(a["episode"], c["episode"])
    assert np.bincount(a["episode"], minlength=4).tolist() == [3, 3, 3, 3]
    assert np.all(a["t"] >= contact[a["episode"]]) and np.all(a["t"] < length[a["episode"]])
    for e in (0, 2):  # enough windows: drawn without replacement
        assert len(set(a["t"][a["episode"] == e].tolist())) == 3


def test_layout_and_validation_errors(world):
    dataset = world[0]
    lay = W.layout(np.asarray(dataset.length), np.asarray(dataset.contact))
    assert lay.n_frames == sum(T - c for T, c in TABLES) == dataset.rgb.shape[0]
    assert (
        lay.n_flow_rows
        == 1 + sum(len(W.flow_pairs(T, c)) for T, c in TABLES)
        == dataset.rgb_flow.shape[0]
    )
    assert W.nbytes(dataset) == sum(x.nbytes for x in dataset)
    with pytest.raises(ValueError, match="rgb: shape"):
        W.make_window_dataset(
            rgb=np.zeros((3, 90, 160, 3), np.uint8),
            tactile=np.zeros((4, 180, 40), np.uint8),
            rgb_flow=np.zeros((4, 90, 160, 2), np.float16),
            tactile_flow=np.zeros((4, 180, 40, 2), np.float16),
            length=[4],
            contact=[0],
            mass_class=[0],
            friction_class=[0],
            stiffness=[1.0],
            text=np.zeros((1, 257, 2), np.float16),
            text_mask=np.zeros((1, 257), bool),
        )
    with pytest.raises(ValueError, match="contact index"):
        W.all_windows(([4], [4]), [0], 2)


def _np_pool(x, f):
    """(N, T, H, W, C) -> non-overlapping f x f means, written out in NumPy."""
    n, t, h, w, c = x.shape
    return x.reshape(n, t, h // f, f, w // f, f, c).mean(axis=(3, 5))


def test_pooled_dataset_gathers_the_windows_pooled(world):
    """Pooling the dataset once, in chunks (rows_per_call below the frame count), then
    gathering gives what pooling each gathered full-size window gives, as the streams pool it:
    frames / 255 (or log(1 + x) / log 256) averaged over f x f blocks, flows averaged and / f."""
    dataset = world[0]
    windows = W.all_windows(dataset, np.arange(len(TABLES)), batch_size=16)
    args = windows["episode"], windows["t"], windows["weight"]
    full = jax.tree.map(np.asarray, jax.jit(W.gather)(dataset, *args))
    pooled_ds = W.pool_window_dataset(dataset, 5, 4, "log", rows_per_call=7)
    assert pooled_ds.rgb.shape == (dataset.rgb.shape[0], 18, 32, 3)
    assert pooled_ds.tactile.shape == (dataset.tactile.shape[0], 45, 10)
    pooled = jax.tree.map(np.asarray, jax.jit(W.gather)(pooled_ds, *args))
    np.testing.assert_allclose(pooled["rgb"], _np_pool(full["rgb"] / 255.0, 5), rtol=1e-6)
    log_tactile = np.log1p(full["tactile"].astype(np.float64)) / np.log(256.0)
    np.testing.assert_allclose(pooled["tactile"], _np_pool(log_tactile, 4), rtol=1e-6)
    flow = full["rgb_flow"].astype(np.float64)
    np.testing.assert_allclose(pooled["rgb_flow"], _np_pool(flow, 5) / 5, rtol=1e-5, atol=1e-6)
    flow = full["tactile_flow"].astype(np.float64)
    np.testing.assert_allclose(pooled["tactile_flow"], _np_pool(flow, 4) / 4, rtol=1e-5, atol=1e-6)
    for k in ("rgb", "tactile", "rgb_flow", "tactile_flow"):
        assert pooled[k].dtype == np.float32
    for k in ("text", "text_mask", "mass_class", "stiffness", "episode", "t", "weight"):
        np.testing.assert_array_equal(pooled[k], full[k])


def test_step_inputs_pool_once_per_setting_and_not_with_frame_augmentation(world):
    """The runner's rows read the dataset pooled once per pooling setting, with the model told
    so; frame augmentation (on full-size 8-bit frames) and unpooled models read it as stored."""
    import dataclasses

    from experiments.training import StepInputs
    from vitacphys_jax.config import model_preset, train_preset

    dataset = world[0]
    inputs = StepInputs(dataset, 1)
    tiny, train = model_preset("tiny"), train_preset("tiny")
    cfg, pooled = inputs(tiny, train)
    assert cfg == dataclasses.replace(tiny, pooled_inputs=True)
    assert pooled.rgb.shape[1:] == (18, 32, 3) and pooled.rgb.dtype == np.float32
    assert inputs(dataclasses.replace(tiny, ablation="no_text"), train)[1] is pooled
    colour = dataclasses.replace(train, rgb_augment="colour")
    assert inputs(tiny, colour)[0] == tiny and inputs(tiny, colour)[1].rgb.dtype == np.uint8
    full_size = dataclasses.replace(tiny, input_downscale=1)
    assert inputs(full_size, train)[0] == full_size
