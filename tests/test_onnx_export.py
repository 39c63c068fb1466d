"""ONNX export of the tiny predictor and (through experiments/export_onnx.py) the tiny policy
network: onnxruntime against JAX on the same inputs, and the streaming predictor with the onnx
backend against the jax one, vmapped. Skipped without the deploy extra and jax2onnx."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
pytest.importorskip("jax2onnx")

from experiments import export_onnx
from tests.cli_helpers import run
from vitacphys_jax.batch_spec import random_batch, required_input_keys
from vitacphys_jax.config import model_preset
from vitacphys_jax.deploy import onnx_export as ox
from vitacphys_jax.deploy import predictor_stream as ps
from vitacphys_jax.inference import make_predict
from vitacphys_jax.normalization import StiffnessNormalizer
from vitacphys_jax.policy import objective
from vitacphys_jax.policy.config import policy_preset, policy_train_preset
from vitacphys_jax.predictor import ViTacPhys

# float32 both sides; onnxruntime's kernels sum in other orders than XLA's
PROB_ATOL, STIFF_RTOL, ACTION_ATOL = 1e-5, 1e-5, 1e-4


@pytest.fixture(scope="module")
def predictor():
    cfg = model_preset("tiny")
    batch = random_batch(0, cfg, 1)
    inputs = {k: batch[k] for k in required_input_keys(cfg)}
    v = ViTacPhys(cfg).init(jax.random.key(0), inputs, train=False)
    variables = {
        "params": v["params"],
        "batch_stats": v["batch_stats"],
        "normalizer": StiffnessNormalizer(jnp.float32(0.3), jnp.float32(1.2)),
    }
    predict = make_predict(cfg)
    return cfg, predict, variables, ox.export_predictor(predict, variables, cfg)


def test_exported_predictor_matches_jax(predictor, tmp_path):
    cfg, predict, variables, model = predictor
    path = ox.save(model, tmp_path / "predictor.onnx")
    sess = ox.session(path, threads=1)
    assert tuple(i.name for i in sess.get_inputs()) == required_input_keys(cfg)
    for seed in (1, 2):
        batch = random_batch(seed, cfg, 1)
        got = ox.run_session(sess, batch)
        want = jax.device_get(jax.jit(predict)(variables, batch))
        for k in ("mass_class", "friction_class"):
            np.testing.assert_array_equal(got[k], want[k])
        for k in ("mass_probs", "friction_probs"):
            np.testing.assert_allclose(got[k], want[k], atol=PROB_ATOL)
        for k in ("stiffness", "stiffness_normalized"):
            np.testing.assert_allclose(got[k], want[k], rtol=STIFF_RTOL, atol=1e-6)


def test_export_cli_writes_a_policy_that_matches_jax(tmp_path):
    code, stdout, stderr = run(
        export_onnx.main, ["--out", str(tmp_path), "--policy-preset", "tiny"]
    )
    assert code == 0, stderr[-3000:]
    record = json.loads((tmp_path / "export.json").read_text())["policy"]
    assert record["inputs"] == ["rgb", "proprio", "props"] and "largest" in stdout
    # the same initialisation as the CLI's, and inputs of its own
    cfg = policy_preset("tiny")
    example = {k: jnp.asarray(v) for k, v in ox.policy_example_batch(cfg, 1, seed=0).items()}
    state = objective.create_state(jax.random.key(0), cfg, policy_train_preset("tiny"), example)
    batch = ox.policy_example_batch(cfg, 1, seed=5)
    got = ox.run_session(ox.session(tmp_path / "policy.onnx", threads=1), batch)["actions"]
    want = objective.predict(state.params, state.batch_stats, batch, cfg)
    assert got.shape == (1, cfg.chunk, cfg.action_dim)
    np.testing.assert_allclose(got, np.asarray(want), atol=ACTION_ATOL)
    assert record["max_abs_diff"]["actions"] <= ACTION_ATOL


def assert_streams_agree(steps, states, trials, variables):
    """Step both streams ("jax", "onnx") over the vmapped trials; their outputs agree at every
    frame. Returns the last frame's outputs."""
    for t in range(len(trials[0][0])):
        frame = ps.Frame(
            np.stack([r[t] for r, _ in trials]),
            np.stack([k[t] for _, k in trials]),
            np.full(len(trials), t / 30, np.float32),
        )
        outs = {}
        for name, step in steps.items():
            states[name], outs[name] = step(variables, states[name], frame)
        got, want = outs["onnx"], outs["jax"]
        np.testing.assert_array_equal(got.valid, want.valid)
        np.testing.assert_array_equal(got.mass_class, want.mass_class)
        np.testing.assert_array_equal(got.props, want.props)
        for k in ("mass_probs", "friction_probs"):
            np.testing.assert_allclose(getattr(got, k), getattr(want, k), atol=PROB_ATOL)
        np.testing.assert_allclose(got.stiffness, want.stiffness, rtol=STIFF_RTOL, atol=1e-6)
    return outs


def test_stream_onnx_backend_matches_jax_backend_vmapped(predictor):
    from tests.test_predictor_stream import CONFIG, episode

    cfg, predict, variables, model = predictor
    onnx_predict = ox.onnx_predict(model, threads=1)
    trials = [episode(seed=s, T=6, c=4) for s in (0, 1)]
    text, mask = np.zeros((257, cfg.text_dim), np.float16), np.zeros(257, bool)
    states = {
        name: jax.tree.map(lambda *x: jnp.stack(x), *[ps.init(text, mask, CONFIG)] * 2)
        for name in ("jax", "onnx")
    }
    steps = {
        "jax": ps.make_step(predict, CONFIG, vmapped=True),
        "onnx": ps.make_step(onnx_predict, CONFIG, vmapped=True),
    }
    outs = assert_streams_agree(steps, states, trials, variables)
    assert bool(outs["jax"].valid.all())


def test_stream_onnx_feature_cache_matches_the_jax_feature_cache(predictor):
    """The ONNX stream with the feature cache (each frame and pair encoded once by the exported
    encode_step, the rest by the exported from_features) against the JAX stream's cache, two
    trials vmapped, contact at frames 4 and 6 so that the zero-flow and (c, c+1) steps occur."""
    from tests.test_predictor_stream import CONFIG, episode

    cfg, predict, variables, _ = predictor
    cached = ox.OnnxFeaturePredict(ox.export_feature_predictor(predict, variables, cfg), cfg,
                                   threads=1)
    assert isinstance(cached, ps.FeaturePredict)
    trials = [episode(seed=s, T=9, c=c) for s, c in ((0, 4), (1, 6))]
    text = np.random.default_rng(0).standard_normal((257, cfg.text_dim)).astype(np.float16)
    mask = np.arange(257) < 40
    states, steps = {}, {}
    for name, p in (("jax", predict), ("onnx", cached)):
        states[name] = jax.tree.map(lambda *x: jnp.stack(x), *[ps.init(text, mask, CONFIG, p)] * 2)
        steps[name] = ps.make_step(p, CONFIG, vmapped=True)
    assert states["onnx"].features is not None  # the cached path, not the whole window's
    outs = assert_streams_agree(steps, states, trials, variables)
    assert bool(outs["jax"].valid.all())
    with pytest.raises(TypeError, match="whole windows"):
        cached(variables, {})
