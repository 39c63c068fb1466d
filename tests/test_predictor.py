"""The predictor's outputs, its ablation switches and its input checks (shapes by abstract
evaluation: nothing here compiles)."""

import chex
import jax
import jax.numpy as jnp
import pytest
from flax import traverse_util

from vitacphys_jax.batch_spec import batch_spec
from vitacphys_jax.config import ABLATIONS, model_preset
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


@pytest.mark.parametrize("ablation", ABLATIONS)
def test_ablation_removes_its_stream(ablation):
    cfg = model_preset("tiny", ablation=ablation)
    removed = {
        "no_tactile_content": {"tactile_content"},
        "no_visual_content": {"visual_content"},
        "no_visual_flow": {"visual_motion"},
        "no_tactile_flow": {"tactile_motion"},
        "no_flow": {"visual_motion", "tactile_motion"},
        "text_only": {"visual_content", "visual_motion", "tactile_content", "tactile_motion"},
    }.get(ablation, set())
    reads = {
        "visual_content": "rgb",
        "visual_motion": "rgb_flow",
        "tactile_content": "tactile",
        "tactile_motion": "tactile_flow",
    }
    # the removed streams' inputs are not even needed
    drop = {reads[s] for s in removed} | ({"text", "text_mask"} if ablation == "no_text" else set())
    variables, outputs, aux = _abstract(cfg, drop=drop)
    params = variables["params"]
    assert _streams(params) == set(reads) - removed
    assert ("text" in params) == (ablation != "no_text")
    assert ("text_query" in params) == (ablation == "text_only")
    assert ("vt_attention" in params) == (ablation != "text_only")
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
