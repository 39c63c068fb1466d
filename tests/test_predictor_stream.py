"""The streaming predictor: its window equals the offline gather's at every frame, its flows equal
the flow cache's, voting against a NumPy count, vmapped trials against single ones, the checks of
bad frames, on states without the feature cache. (The tiny model in the stream against
`make_predict` on the offline windows: tests/test_replay.py, which compiles that stream anyway,
and tests/test_stream_feature_cache.py for the cached path against the whole window.)"""

import collections
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from data_pipeline.flow_cache import compute_episode_flow
from vitacphys_jax import contact, windows
from vitacphys_jax.deploy import predictor_stream as ps

EDGES = tuple(float(x) for x in np.geomspace(0.2, 5.0, 9))
CONFIG = ps.StreamConfig(stiffness_edges=EDGES)
TEXT_DIM = 12
BASE = (0.2, 0.12, 0.18)


def episode(seed=0, T=40, c=6):
    """Frames of a textured scene drifting right, and tactile pads that light up from frame c
    (the detector fires there: a rise of thousands of counts against a threshold of 24)."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (90, 200, 3)).astype(np.float32)
    base = (base + np.roll(base, 1, 0) + np.roll(base, 1, 1) + np.roll(base, (1, 1), (0, 1))) / 4
    rgb = np.stack([base[:, t : t + 160] for t in range(T)]).astype(np.uint8)
    tactile = np.zeros((T, 180, 40), np.uint8)
    yy, xx = np.mgrid[:60, :40]
    for t in range(c, T):
        for pad in range(3):
            cy, cx = 20 + (t - c) * 0.5 + 5 * pad, 15 + pad * 3
            blob = 120 * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 40.0)
            tactile[t, pad * 60 : (pad + 1) * 60] = blob.astype(np.uint8)
    return rgb, tactile


def offline_batches(rgb, tactile, c):
    """Every window of the episode by windows.gather over the flow cache's flows."""
    T = rgb.shape[0]
    _, rf, tf = compute_episode_flow(rgb, tactile, c)
    zero_r = np.zeros((1, *rf.shape[1:]), np.float16)
    zero_t = np.zeros((1, *tf.shape[1:]), np.float16)
    dataset = windows.make_window_dataset(
        rgb=rgb[c:],
        tactile=tactile[c:],
        rgb_flow=np.concatenate([zero_r, rf]),
        tactile_flow=np.concatenate([zero_t, tf]),
        length=[T],
        contact=[c],
        mass_class=np.zeros(1, np.int32),
        friction_class=np.zeros(1, np.int32),
        stiffness=np.ones(1, np.float32),
        text=np.zeros((1, 257, TEXT_DIM), np.float16),
        text_mask=np.zeros((1, 257), bool),
    )
    return jax.device_get(windows.gather(dataset, np.zeros(T - c, np.int32), np.arange(c, T)))


def frames_of(rgb, tactile):
    return [
        ps.Frame(rgb[t], tactile[t], np.float32(t / 30.0)) for t in range(rgb.shape[0])
    ]


def test_window_and_flows_equal_the_offline_gather_at_every_frame():
    rgb, tactile = episode()
    c = int(contact.detect_onset(tactile))
    assert c == 6
    offline = offline_batches(rgb, tactile, c)
    advance = jax.jit(lambda s, f: ps.advance(s, f, CONFIG))
    build = jax.jit(ps.window)
    state = ps.init(*ps.no_text(TEXT_DIM), CONFIG)
    for t, frame in enumerate(frames_of(rgb, tactile)):
        state = advance(state, frame)
        assert int(state.onset.onset) == (c if t >= c else -1)
        if t < c:
            continue
        got = jax.device_get(build(state))
        for key in ("rgb", "tactile", "rgb_flow", "tactile_flow"):
            np.testing.assert_array_equal(got[key][0], offline[key][t - c], err_msg=f"{key} t={t}")
    # the last window reaches back past the (c, c+1) pair: real flow in every slot
    assert np.all(np.abs(got["rgb_flow"][0].astype(np.float32)).sum(axis=(1, 2, 3)) > 0)


def test_vmapped_pair_flow_gives_the_host_the_batch_and_skips_rows():
    rgb, tactile = episode(T=5)
    calls = []

    def counting(*args, **kw):
        calls.append(np.shape(args[-1]))
        return ps._host_pair_flow(*args, **kw)

    def one_pair(a, b, x, y, n):
        return ps.pair_flow(a, b, x, y, n, CONFIG.flow, host=counting)

    needed = np.array([True, False, True])
    # Compiled afresh, so that the count is of this compilation's calls whatever the JAX release
    # does with programs that hold host callbacks in the suite's shared persistent cache (0.10
    # writes none; tests/test_compile_cache_callbacks.py checks that a process never runs
    # another's callback).
    cached = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        # Dispatch is asynchronous: without the block the host may not have run yet when the
        # count is read (seen on a loaded 2-core machine).
        rf, tf = jax.block_until_ready(
            jax.jit(jax.vmap(one_pair))(rgb[:3], rgb[2:5], tactile[:3], tactile[2:5], needed)
        )
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)
    assert calls == [(3,)]
    _, want_r, want_t = compute_episode_flow(rgb, tactile, 0)  # pairs (0,2), (1,3), (2,4), (0,1)
    np.testing.assert_array_equal(np.asarray(rf)[[0, 2]], want_r[[0, 2]])
    np.testing.assert_array_equal(np.asarray(tf)[[0, 2]], want_t[[0, 2]])
    assert not np.any(np.asarray(rf)[1]) and not np.any(np.asarray(tf)[1])


def scripted_predict(variables, batch):
    """A stand-in model whose outputs are a known function of the newest frame, so that the
    votes can be recounted in NumPy."""
    x = batch["rgb"][:, -1, 0, 0, 0].astype(jnp.int32)  # (B,)
    # distinct offsets per class, so that a tie of votes has a clear winner by probability
    probs = jax.nn.one_hot(x % 3, 3) * 0.5 + jnp.asarray(BASE)[None]
    return {
        "mass_class": x % 3,
        "friction_class": (x // 3) % 3,
        "mass_probs": probs,
        "friction_probs": jnp.roll(probs, 1, axis=-1),
        "stiffness": variables["scale"] * (1.0 + (x % 7).astype(jnp.float32)),
    }


def scripted_episode(T=20, c=4, seed=1):
    rgb, tactile = episode(seed=seed, T=T, c=c)
    values = np.random.default_rng(seed).integers(0, 60, T).astype(np.uint8)
    rgb[:, 0, 0, 0] = values
    return rgb, tactile, values


def recount(values, c, t):
    """NumPy: the stream's voted outputs at frame t from the per-frame values since c."""
    v = values[c : t + 1].astype(np.int64)
    mass, fric = v % 3, (v // 3) % 3
    stiff = 0.5 * (1.0 + (v % 7))

    def onehot(k):
        return np.eye(3)[k] * 0.5 + np.asarray(BASE)

    mass_probs = onehot(mass).mean(0)
    fric_probs = np.roll(onehot(mass), 1, axis=-1).mean(0)

    def majority(labels, tie_score):
        counts = collections.Counter(labels.tolist())
        top = max(counts.values())
        tied = sorted(k for k, n in counts.items() if n == top)
        return max(tied, key=lambda k: (tie_score(k), -k))

    voted_stiff = float(np.exp(np.mean(np.log(stiff))))
    bins = np.searchsorted(np.asarray(EDGES), stiff, side="right")
    voted_bin_of_stiff = int(np.searchsorted(np.asarray(EDGES), voted_stiff, side="right"))
    return {
        "voted_mass_class": majority(mass, lambda k: mass_probs[k]),
        "voted_friction_class": majority(fric, lambda k: fric_probs[k]),
        "voted_stiffness_bin": majority(bins, lambda k: k == voted_bin_of_stiff),
        "voted_stiffness": voted_stiff,
        "voted_mass_probs": mass_probs,
        "voted_friction_probs": fric_probs,
        "n_votes": t - c + 1,
    }


@pytest.mark.parametrize("vote_frames", [None, 5])
def test_voting_matches_a_numpy_recount_and_the_property_token(vote_frames):
    rgb, tactile, values = scripted_episode()
    c = 4
    config = dataclasses.replace(CONFIG, vote_frames=vote_frames)
    step = ps.make_step(scripted_predict, config)
    variables = {"scale": jnp.float32(0.5)}
    state = ps.init(*ps.no_text(TEXT_DIM), config)
    for t, frame in enumerate(frames_of(rgb, tactile)):
        state, out = step(variables, state, frame)
        out = jax.device_get(out)
        assert int(out.frame_index) == t and bool(out.valid) == (t >= c) == bool(out.in_contact)
        if t < c:
            assert int(out.n_votes) == 0 and np.isnan(out.voted_stiffness)
            np.testing.assert_array_equal(out.props, [0, 3, 10, 3])
            continue
        assert int(out.contact_index) == c
        assert int(out.mass_class) == values[t] % 3  # predicted past the horizon too
        # frames c .. c + vote_frames - 1 vote; later ones leave the vote as it was
        want = recount(values, c, t if vote_frames is None else min(t, c + vote_frames - 1))
        for name, value in want.items():
            np.testing.assert_allclose(getattr(out, name), value, rtol=1e-5, err_msg=name)
        np.testing.assert_array_equal(
            out.props,
            [1, *(want[f"voted_{k}"] for k in ("mass_class", "stiffness_bin", "friction_class"))],
        )


def test_vmapped_trials_equal_single_trials():
    episodes = [scripted_episode(T=8, c=4, seed=s)[:2] for s in (2, 3)]
    variables = {"scale": jnp.float32(0.5)}
    single = ps.make_step(scripted_predict, CONFIG)
    batched = ps.make_step(scripted_predict, CONFIG, vmapped=True)
    states = [ps.init(*ps.no_text(TEXT_DIM), CONFIG) for _ in episodes]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *states)
    for t in range(8):
        frames = [ps.Frame(r[t], k[t], np.float32(t / 30)) for r, k in episodes]
        outs = []
        for i, frame in enumerate(frames):
            states[i], out = single(variables, states[i], frame)
            outs.append(jax.device_get(out))
        stacked, out_b = batched(variables, stacked, jax.tree.map(lambda *x: np.stack(x), *frames))
        for i in range(2):
            for name, value in outs[i]._asdict().items():
                np.testing.assert_array_equal(np.asarray(getattr(out_b, name))[i], value, name)


def test_bad_frames_are_refused_naming_the_field_and_leave_the_state():
    rgb, tactile = episode(T=3)
    state = ps.init(*ps.no_text(TEXT_DIM), CONFIG)
    step = ps.make_checked_step(ps.make_step(scripted_predict, CONFIG))
    variables = {"scale": jnp.float32(1.0)}
    state, _ = step(variables, state, ps.Frame(rgb[0], tactile[0], 1.0))
    snapshot = jax.device_get(state)
    nan_tactile = tactile[1].astype(np.float32)
    nan_tactile[3, 4] = np.nan
    bad = {
        "frame.rgb: shape": ps.Frame(rgb[1][:, :80], tactile[1], 2.0),
        "frame.rgb: dtype float32": ps.Frame(rgb[1].astype(np.float32), tactile[1], 2.0),
        "frame.tactile: shape": ps.Frame(rgb[1], tactile[1][:60], 2.0),
        "frame.tactile: contains NaN": ps.Frame(rgb[1], nan_tactile, 2.0),
        "frame.tactile: dtype int16": ps.Frame(rgb[1], tactile[1].astype(np.int16), 2.0),
        "frame.timestamp: 0.5 s is not after the previous frame's 1.0 s": ps.Frame(
            rgb[1], tactile[1], 0.5
        ),
        "frame.timestamp: 1.0 s is not after": ps.Frame(rgb[1], tactile[1], 1.0),
        "frame.timestamp: nan": ps.Frame(rgb[1], tactile[1], np.nan),
        "frame.timestamp: shape": ps.Frame(rgb[1], tactile[1], np.zeros(2)),
    }
    for message, frame in bad.items():
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
            step(variables, state, frame)
        jax.tree.map(np.testing.assert_array_equal, jax.device_get(state), snapshot)
    state, out = step(variables, state, ps.Frame(rgb[1], tactile[1], 2.0))
    assert int(out.frame_index) == 1


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_a_vote_horizon_must_be_a_positive_number_of_frames(bad):
    with pytest.raises(ValueError, match="vote_frames"):
        ps.StreamConfig(stiffness_edges=EDGES, vote_frames=bad)
