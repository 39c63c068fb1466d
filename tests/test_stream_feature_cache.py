"""The streaming predictor's feature cache: the cached stream (the model's `encode_step` and
`from_features`) gives per-tick predictions and votes equal to the whole-window predictor's on
the same windows (the offline gather, and the stream without the cache), vmapped over trials
whose contact comes at different frames, for the full model and for one without visual streams.
That also checks that the pieces compose to `__call__` (the whole-window predictor's). float32
throughout; the cached path sums the same terms as the window's batched convolutions, in other
groupings, hence the tolerances."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.test_predictor_stream import CONFIG, episode, offline_batches, scripted_predict
from vitacphys_jax import contact
from vitacphys_jax.batch_spec import random_batch, required_input_keys
from vitacphys_jax.config import model_preset
from vitacphys_jax.deploy import predictor_stream as ps
from vitacphys_jax.inference import make_predict
from vitacphys_jax.normalization import StiffnessNormalizer
from vitacphys_jax.predictor import ViTacPhys

PROB_ATOL, RTOL = 1e-6, 1e-5
# Two trials of 40 frames with contact at frames 6 and 11: the later windows of each reach back
# past the (c, c+1) pair and the rings wrap around.
T, CONTACTS = 40, (6, 11)


def tiny(ablation):
    cfg = model_preset("tiny", ablation=ablation)
    batch = random_batch(0, cfg, 1)
    v = jax.jit(ViTacPhys(cfg).init)(
        jax.random.key(0), {k: batch[k] for k in required_input_keys(cfg)}
    )
    # Away from the initialisation, whose zero biases and unit batch statistics would encode a
    # zero flow field to zero features, so that the zero-flow steps are tested too.
    leaves, tree = jax.tree.flatten((v["params"], v["batch_stats"]))
    keys = jax.random.split(jax.random.key(1), len(leaves))
    noisy = [x + 0.2 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
    params, stats = jax.tree.unflatten(tree, noisy)
    stats = jax.tree_util.tree_map_with_path(
        lambda path, x: jnp.abs(x) + 0.5 if path[-1].key == "var" else x, stats
    )
    variables = {
        "params": params,
        "batch_stats": stats,
        "normalizer": StiffnessNormalizer(jnp.float32(0.3), jnp.float32(1.2)),
    }
    return cfg, variables


def text_prior(cfg, seed):
    rng = np.random.default_rng(seed)
    features = rng.standard_normal((257, cfg.text_dim)).astype(np.float16)
    return features, np.arange(257) < 20 + 30 * seed


def run_stream(step, state, trials, variables):
    outs = []
    for t in range(T):
        frame = ps.Frame(
            np.stack([r[t] for r, _ in trials]),
            np.stack([k[t] for _, k in trials]),
            np.full(len(trials), t / 30, np.float32),
        )
        state, out = step(variables, state, frame)
        outs.append(jax.device_get(out))
    return state, outs


@pytest.mark.parametrize("ablation", ["none", "tactile_only"])
def test_cached_stream_equals_the_whole_window_predictor(ablation):
    cfg, variables = tiny(ablation)
    # The encoders' parameter names are those of checkpoints written before the split into
    # `encode_content`, `encode_motion` and `fuse`.
    assert set(variables["params"]["tactile"]) == {"content", "motion", "proj", "gru"}
    assert ("visual" in variables["params"]) == (ablation == "none")
    predict = make_predict(cfg)
    trials = [episode(seed=i, T=T, c=c) for i, c in enumerate(CONTACTS)]
    priors = [text_prior(cfg, i) for i in range(len(trials))]

    def states(cached):
        one = [ps.init(*p, CONFIG, predict if cached else None) for p in priors]
        return jax.tree.map(lambda *x: jnp.stack(x), *one)

    step = ps.make_step(predict, CONFIG, vmapped=True)
    cached_state, cached = run_stream(step, states(True), trials, variables)
    _, window = run_stream(step, states(False), trials, variables)

    # The cache replaces the frame and flow rings.
    assert cached_state.rgb_flow_ring is None and cached_state.rgb_ring.shape[1] == 2
    assert set(cached_state.features.content) == {s for s in cfg.streams if "content" in s}

    for i, ((rgb, tactile), (text, mask), c) in enumerate(zip(trials, priors, CONTACTS)):
        assert int(contact.detect_onset(tactile)) == c
        offline = offline_batches(rgb, tactile, c)
        offline["text"] = np.broadcast_to(text, (T - c, *text.shape))
        offline["text_mask"] = np.broadcast_to(mask, (T - c, 257))
        want = jax.device_get(jax.jit(predict)(variables, offline))
        got = {k: np.stack([getattr(o, k)[i] for o in cached]) for k in cached[0]._fields}
        before = got["valid"][:c]
        assert not before.any() and got["valid"][c:].all()
        for k in ("mass_class", "friction_class"):
            np.testing.assert_array_equal(got[k][c:], want[k], err_msg=f"{k}, trial {i}")
        for k in ("mass_probs", "friction_probs"):
            np.testing.assert_allclose(got[k][c:], want[k], rtol=RTOL, atol=PROB_ATOL, err_msg=k)
        np.testing.assert_allclose(got["stiffness"][c:], want["stiffness"], rtol=RTOL)
        # The votes and the token, frame by frame, as the stream without the cache gives them.
        for k in ("n_votes", "voted_mass_class", "voted_friction_class", "voted_stiffness_bin"):
            ref = np.stack([getattr(o, k)[i] for o in window])
            np.testing.assert_array_equal(got[k], ref, err_msg=f"{k}, trial {i}")
        np.testing.assert_array_equal(got["props"], np.stack([o.props[i] for o in window]))
        for k in ("voted_stiffness", "voted_mass_probs", "voted_friction_probs"):
            ref = np.stack([getattr(o, k)[i] for o in window])
            np.testing.assert_allclose(got[k], ref, rtol=RTOL, atol=PROB_ATOL, err_msg=k)


@pytest.mark.parametrize("ablation", ["none", "no_visual_flow"])
def test_single_trial_cached_stream_skips_before_contact_and_matches_the_window(
    ablation, monkeypatch
):
    """Without vmap the step's contact branch is a real skip: the rings are left as they were
    before contact, and the predictions still match the whole window's. A model without the
    visual motion stream has the host compute the tactile flow only."""
    kinds = set()
    host = ps._host_pair_flow

    def recording(*args, **kwargs):
        kinds.add(kwargs["kinds"])
        return host(*args, **kwargs)

    monkeypatch.setattr(ps, "_host_pair_flow", recording)
    cfg, variables = tiny(ablation)
    predict = make_predict(cfg)
    rgb, tactile = episode(seed=3, T=12, c=4)
    text, mask = text_prior(cfg, 0)
    step = ps.make_step(predict, CONFIG)
    state = ps.init(text, mask, CONFIG, predict)
    zeros = jax.device_get(state.features)
    offline = offline_batches(rgb, tactile, 4)
    offline["text"] = np.broadcast_to(text, (8, *text.shape))
    offline["text_mask"] = np.broadcast_to(mask, (8, 257))
    want = jax.device_get(jax.jit(predict)(variables, offline))
    for t in range(12):
        state, out = step(variables, state, ps.Frame(rgb[t], tactile[t], np.float32(t / 30)))
        if t < 4:
            jax.tree.map(np.testing.assert_array_equal, jax.device_get(state.features), zeros)
            assert not bool(out.valid)
            continue
        np.testing.assert_allclose(out.mass_probs, want["mass_probs"][t - 4], RTOL, PROB_ATOL)
        np.testing.assert_allclose(out.stiffness, want["stiffness"][t - 4], rtol=RTOL)
    assert kinds == ({("rgb", "tactile")} if ablation == "none" else {("tactile",)})


def test_a_feature_cache_state_needs_a_feature_predict():
    cfg = model_preset("tiny")
    predict = make_predict(cfg)
    assert isinstance(predict, ps.FeaturePredict)
    assert not isinstance(scripted_predict, ps.FeaturePredict)
    assert not isinstance(jax.jit(predict), ps.FeaturePredict)  # a jitted predict: windows
    state = ps.init(*ps.no_text(cfg.text_dim), CONFIG, predict)
    rgb, tactile = episode(T=1)
    frame = ps.Frame(rgb[0], tactile[0], np.float32(0.0))
    with pytest.raises(TypeError, match="FeaturePredict"):
        ps.update({}, state, frame, predict=scripted_predict, config=CONFIG)
    with pytest.raises(ValueError, match="feature cache"):
        ps.advance(state, frame, CONFIG)
    with pytest.raises(ValueError, match="feature-cache state"):
        ps.window(state)
    with pytest.raises(ValueError, match="pooled_inputs"):
        pooled = make_predict(model_preset("tiny", pooled_inputs=True))
        ps.init(*ps.no_text(cfg.text_dim), CONFIG, pooled)
