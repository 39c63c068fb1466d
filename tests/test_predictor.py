"""The predictor's outputs, its ablation switches and its input checks (shapes by abstract
evaluation: nothing here compiles)."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import traverse_util

from vitacphys_jax.batch_spec import batch_spec
from vitacphys_jax.config import ALL_ABLATIONS, model_preset
from vitacphys_jax.predictor import ViTacPhys

B = 2


def _abstract(cfg, drop=()):
    spec = batch_spec(cfg, B)
    batch = {k: jnp.zeros(s.shape, s.dtype) for k, s in spec.items() if k not in drop}
    model = ViTacPhys(cfg)
    variables = jax.eval_shape(lambda: model.init(jax.random.key(0), batch))
    outputs, aux = jax.eval_shape(lambda v: model.apply(v, batch), variables)
    return variables, outputs, aux


@pytest.mark.parametrize("head", ["ordinal", "ce"])
def test_every_output_shape(head):
    cfg = model_preset("tiny", head=head)
    variables, outputs, aux = _abstract(cfg)
    d, h, p = cfg.model_dim, cfg.num_heads, cfg.text_proj_dim
    per_class = (B,) if head == "ordinal" else (B, 3)
    chex.assert_shape([outputs["mass"], outputs["friction"]], per_class)
    chex.assert_shape(outputs["stiffness"], (B,))
    assert all(x.dtype == jnp.float32 for x in outputs.values())
    want_aux = {
        "visual_features": (B, 14, d),
        "tactile_features": (B, 14, d),
        "vt_attention": (B, h, 14, 14),
        "tv_attention": (B, h, 14, 14),
        "f_vt": (B, 2 * d),
        "text_attention": (B, cfg.text_heads, 1, 257),
        "text_gate": (B, p),
        "f_fused": (B, 2 * d + p),
    }
    if head == "ordinal":
        want_aux.update(mass_cutpoints=(2,), friction_cutpoints=(2,))
    assert {k: v.shape for k, v in aux.items()} == want_aux
    assert set(variables) == {"params", "batch_stats"}


def _streams(tree):
    """{"visual_content", ...}: the streams with at least one leaf in a params / stats tree."""
    paths = traverse_util.flatten_dict(tree)
    return {
        f"{k[0]}_{k[1]}"
        for k in paths
        if k[0] in ("visual", "tactile") and k[1] in ("content", "motion")
    }


@pytest.mark.parametrize("ablation", ALL_ABLATIONS)
def test_ablation_removes_its_stream(ablation):
    cfg = model_preset("tiny", ablation=ablation)
    visual = {"visual_content", "visual_motion"}
    removed = {
        "no_tactile_content": {"tactile_content"},
        "no_visual_content": {"visual_content"},
        "no_visual_flow": {"visual_motion"},
        "no_tactile_flow": {"tactile_motion"},
        "no_flow": {"visual_motion", "tactile_motion"},
        "text_only": {"visual_content", "visual_motion", "tactile_content", "tactile_motion"},
        "tactile_content_only": visual | {"tactile_motion"},
        "tactile_only": visual,
        "tactile_text": visual,
    }.get(ablation, set())
    no_text = ablation in ("no_text", "tactile_content_only", "tactile_only")
    reads = {
        "visual_content": "rgb",
        "visual_motion": "rgb_flow",
        "tactile_content": "tactile",
        "tactile_motion": "tactile_flow",
    }
    # the removed streams' inputs are not even needed
    drop = {reads[s] for s in removed} | ({"text", "text_mask"} if no_text else set())
    variables, outputs, aux = _abstract(cfg, drop=drop)
    params = variables["params"]
    assert _streams(params) == set(reads) - removed
    assert ("text" in params) == (not no_text)
    assert ("text_query" in params) == (ablation == "text_only")
    # without visual streams the tactile features attend to themselves (one direction only)
    assert ("vt_attention" in params) == (ablation != "text_only" and not visual <= removed)
    assert ("tv_attention" in params) == (ablation != "text_only")
    # nothing of a removed modality survives in the batch norms either
    assert _streams(variables.get("batch_stats", {})) == set(reads) - removed
    assert aux["f_fused"].shape == (B, cfg.fused_dim)
    chex.assert_shape(outputs["stiffness"], (B,))


def test_bfloat16_compute_keeps_float32_parameters_and_outputs():
    variables, outputs, _ = _abstract(model_preset("tiny", compute_dtype="bfloat16"))
    assert {x.dtype for x in jax.tree.leaves(variables["params"])} == {jnp.dtype(jnp.float32)}
    assert all(x.dtype == jnp.float32 for x in outputs.values())


def test_bad_batches_are_named():
    cfg = model_preset("tiny")
    with pytest.raises(KeyError, match="rgb_flow"):
        _abstract(cfg, drop={"rgb_flow"})
    spec = batch_spec(cfg, B)
    batch = {k: jnp.zeros(s.shape, s.dtype) for k, s in spec.items()}
    model = ViTacPhys(cfg)
    bad = dict(batch, tactile=jnp.zeros((B, 15, 180, 41, 1), jnp.uint8))
    with pytest.raises(ValueError, match=r"batch\['tactile'\] has shape \(2, 15, 180, 41, 1\)"):
        jax.eval_shape(lambda: model.init(jax.random.key(0), bad))
    wrong_d = dict(batch, text=jnp.zeros((B, 257, 7), jnp.float16))
    with pytest.raises(ValueError, match="text"):
        jax.eval_shape(lambda: model.init(jax.random.key(0), wrong_d))


def test_tactile_only_pools_tactile_self_attention():
    """F_vt of the tactile rungs is the mean over time of MHA(F_t, F_t, F_t), recomputed with
    NumPy from the module's own parameters and tactile features."""
    cfg = model_preset("tiny", ablation="tactile_only")
    spec = batch_spec(cfg, B)
    rng = np.random.default_rng(1)
    batch = {
        k: jnp.asarray(rng.integers(0, 255, s.shape).astype(s.dtype))
        if s.dtype == jnp.uint8
        else jnp.asarray(rng.standard_normal(s.shape).astype(s.dtype))
        for k, s in spec.items()
    }
    model = ViTacPhys(cfg)
    variables = model.init(jax.random.key(0), batch)
    _, aux = model.apply(variables, batch)
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), variables["params"]["tv_attention"])
    f = np.asarray(aux["tactile_features"], np.float64)  # (B, 14, d)
    q = np.einsum("btd,dhk->bthk", f, p["query"]["kernel"]) + p["query"]["bias"]
    k = np.einsum("btd,dhk->bthk", f, p["key"]["kernel"])
    v = np.einsum("btd,dhk->bthk", f, p["value"]["kernel"]) + p["value"]["bias"]
    logits = np.einsum("bqhk,blhk->bhql", q, k) / np.sqrt(q.shape[-1])
    w = np.exp(logits - logits.max(-1, keepdims=True))
    w /= w.sum(-1, keepdims=True)
    ctx = np.einsum("bhql,blhk->bqhk", w, v)
    out = np.einsum("bqhk,hkd->bqd", ctx, p["out"]["kernel"]) + p["out"]["bias"]
    np.testing.assert_allclose(aux["f_vt"], out.mean(axis=1), rtol=2e-4, atol=2e-5)
    assert aux["f_vt"].shape == (B, cfg.model_dim)


def test_modality_dropout_zeroes_whole_windows_in_training_only():
    cfg = model_preset("tiny", dropout_rate=0.0, text_dropout=0.5, visual_content_dropout=0.5)
    spec = batch_spec(cfg, 8)
    batch = {k: jnp.ones(s.shape, s.dtype) for k, s in spec.items()}
    model = ViTacPhys(cfg)
    variables = model.init(jax.random.key(0), batch)
    rngs = {"dropout": jax.random.key(3)}
    (_, aux), _ = model.apply(variables, batch, True, rngs=rngs, mutable=["batch_stats"])
    text_part = np.asarray(aux["f_fused"])[:, 2 * cfg.model_dim :]
    zeroed = np.all(text_part == 0, axis=1)
    assert 0 < zeroed.sum() < 8  # some windows lose their text, not all (for this key)
    _, aux_eval = model.apply(variables, batch, False)
    assert not np.any(np.all(np.asarray(aux_eval["f_fused"])[:, 2 * cfg.model_dim :] == 0, 1))
    # no dropout rng, no trunk dropout needed at evaluation; in training the trunk draws one
    assert cfg.trunk_dropout
    with pytest.raises(Exception, match="dropout"):
        model.apply(variables, batch, True, rngs={}, mutable=["batch_stats"])


def test_text_dropout_reaches_only_the_heads_it_names():
    """With text_dropout_tasks=("stiffness",), friction and mass read as with no text dropout and
    stiffness as with text dropout for every head (three configurations, the same parameters)."""
    base = {"dropout_rate": 0.0, "visual_content_dropout": 0.5}
    cfg_all = model_preset("tiny", text_dropout=0.5, **base)
    cfg_none = model_preset("tiny", text_dropout=0.0, **base)
    cfg_stiff = model_preset("tiny", text_dropout=0.5, text_dropout_tasks=("stiffness",), **base)
    spec = batch_spec(cfg_all, 8)
    keys = jax.random.split(jax.random.key(1), len(spec))
    batch = {
        k: (jax.random.uniform(kk, s.shape) * 255).astype(s.dtype) if s.dtype != jnp.bool_
        else jnp.ones(s.shape, bool)
        for kk, (k, s) in zip(keys, spec.items())
    }
    variables = ViTacPhys(cfg_all).init(jax.random.key(0), batch)

    def run(cfg):
        (out, aux), _ = ViTacPhys(cfg).apply(
            variables, batch, True, rngs={"dropout": jax.random.key(3)}, mutable=["batch_stats"]
        )
        return out, aux

    out_all, aux_all = run(cfg_all)
    out_none, _ = run(cfg_none)
    out_stiff, _ = run(cfg_stiff)
    dropped = np.all(np.asarray(aux_all["f_fused"])[:, 2 * cfg_all.model_dim :] == 0, axis=1)
    assert 0 < dropped.sum() < 8
    for task in ("mass", "friction"):
        np.testing.assert_allclose(out_stiff[task], out_none[task], rtol=1e-6, atol=1e-6)
        # the windows that lost their text read otherwise when every head loses it
        assert np.all(np.asarray(out_all[task])[dropped] != np.asarray(out_none[task])[dropped])
    np.testing.assert_allclose(out_stiff["stiffness"], out_all["stiffness"], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="text_dropout_tasks"):
        model_preset("tiny", text_dropout_tasks=("colour",))
