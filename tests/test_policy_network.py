"""The policy network: shapes per method, which parameters exist, the decoder-layer switch (through
gradients), the property token's indices and noise, and the "zero" unknown encoding.

Shape and structure tests only trace (jax.eval_shape); tests that need values fill the traced
parameter shapes with host random numbers instead of compiling the initialisers.
"""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import traverse_util

from vitacphys_jax.policy import objective, property_token
from vitacphys_jax.policy.config import (
    METHODS,
    policy_preset,
    policy_train_preset,
)
from vitacphys_jax.policy.network import Policy, sine_position_2d, sinusoid_table

B = 3


def _batch(cfg, rng, *, actions=True, b=B):
    batch = {
        "rgb": jnp.asarray(rng.integers(0, 256, (b, *cfg.image_shape)), jnp.uint8),
        "proprio": jnp.asarray(rng.normal(size=(b, cfg.proprio_dim)), jnp.float32),
    }
    if cfg.uses_props:
        batch["props"] = property_token.indices(
            rng.random(b) < 0.5,
            rng.integers(0, 3, b),
            rng.integers(0, 10, b),
            rng.integers(0, 3, b),
        )
    if cfg.uses_tactile:
        shape = (b, cfg.tactile_history, cfg.tactile_dim)
        batch["tactile"] = jnp.asarray(rng.normal(size=shape), jnp.float32)
    if actions:
        batch["actions"] = jnp.asarray(rng.normal(size=(b, cfg.chunk, 6)), jnp.float32)
        batch["action_pad"] = jnp.asarray(np.arange(cfg.chunk)[None] >= rng.integers(1, 5, (b, 1)))
    return batch


def _shapes(cfg, batch):
    model = Policy(cfg)
    return jax.eval_shape(lambda: model.init({"params": jax.random.key(0)}, batch, train=False))


def _random_variables(cfg, batch, seed=0):
    """Variables of the traced shapes filled with host random numbers (running variances 1)."""
    rng = np.random.default_rng(seed)
    shapes = _shapes(cfg, batch)

    def fill(path, s):
        if path[-1] == "var":
            return jnp.ones(s.shape, s.dtype)
        if path[-1] == "mean":
            return jnp.zeros(s.shape, s.dtype)
        return jnp.asarray(0.3 * rng.normal(size=s.shape), s.dtype)

    flat = traverse_util.flatten_dict(jax.tree.map(lambda x: x, dict(shapes)))
    return traverse_util.unflatten_dict({k: fill(k, v) for k, v in flat.items()})


@pytest.mark.parametrize("method", METHODS)
def test_output_shapes_for_each_method(method):
    cfg = policy_preset("tiny", method=method)
    batch = _batch(cfg, np.random.default_rng(0))
    variables = _shapes(cfg, batch)
    model = Policy(cfg)
    rngs = {"dropout": jax.random.key(1), "latent": jax.random.key(2)}
    out, mutated = jax.eval_shape(
        lambda v: model.apply(v, batch, train=True, rngs=rngs, mutable=["batch_stats"]),
        variables,
    )
    chex.assert_shape(out["actions"], (B, cfg.chunk, 6))
    chex.assert_shape([out["mu"], out["logvar"]], (B, cfg.latent_dim))
    assert set(mutated) == {"batch_stats"}
    no_actions = {k: v for k, v in batch.items() if k not in ("actions", "action_pad")}
    test_out = jax.eval_shape(lambda v: model.apply(v, no_actions, train=False), variables)
    chex.assert_shape(test_out["actions"], (B, cfg.chunk, 6))
    if method == "vitacformer":
        chex.assert_shape(out["tactile_next"], (B, cfg.tactile_history, cfg.tactile_dim))
    else:
        assert "tactile_next" not in out
    # extra (non-image) tokens: latent, proprio (+ 4 property | + 1 tactile)
    extra = {"phys": 6, "act": 2, "vitacformer": 3}[method]
    chex.assert_shape(variables["params"]["extra_pos"], (extra, cfg.d_model))
    h, w = cfg.image_grid
    assert cfg.num_tokens == extra + h * w


def test_paper_preset_has_21_encoder_tokens():
    cfg = policy_preset("paper")
    assert cfg.image_grid == (3, 5) and cfg.num_tokens == 21
    variables = _shapes(cfg, _batch(cfg, np.random.default_rng(0), b=1))
    params = variables["params"]
    chex.assert_shape(params["input_proj"]["kernel"], (1, 1, 512, 512))
    assert {f"decoder{i}" for i in range(4)} <= set(params)
    assert {f"layer{i}" for i in range(4)} <= set(params["style"])


def test_act_has_no_property_parameters():
    rng = np.random.default_rng(0)
    phys = policy_preset("tiny", method="phys")
    act = policy_preset("tiny", method="act")
    vtf = policy_preset("tiny", method="vitacformer")
    p_phys = _shapes(phys, _batch(phys, rng))["params"]
    batch = _batch(act, rng)
    assert "props" not in batch
    p_act = _shapes(act, batch)["params"]
    p_vtf = _shapes(vtf, _batch(vtf, rng))["params"]
    assert set(p_phys["props"]) == {"contact", "mass", "stiffness", "friction"}
    assert set(p_phys) - set(p_act) == {"props"}
    assert set(p_vtf) - set(p_act) == {"tactile_proj", "tactile_head"}
    assert not any("tactile" in "/".join(k) for k in traverse_util.flatten_dict(p_phys))
    chex.assert_shape(p_phys["props"]["stiffness"]["embedding"], (11, phys.d_model))
    zero = policy_preset("tiny", unknown_encoding="zero")
    p_zero = _shapes(zero, _batch(zero, rng))["params"]
    chex.assert_shape(p_zero["props"]["stiffness"]["embedding"], (10, zero.d_model))
    chex.assert_shape(p_zero["props"]["mass"]["embedding"], (3, zero.d_model))


def _action_grads(cfg, variables, batch):
    model = Policy(cfg)

    @jax.jit
    def grads(params):
        def f(p):
            v = {"params": p, "batch_stats": variables["batch_stats"]}
            return jnp.sum(model.apply(v, batch, train=False)["actions"] ** 2)

        return jax.grad(f)(params)

    return grads(variables["params"])


def _max_abs(tree):
    return max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(tree))


def test_first_decoder_layer_switch_cuts_later_layers_off():
    rng = np.random.default_rng(0)
    last = policy_preset("tiny", dec_layers=2, dec_layer_used="last")
    first = policy_preset("tiny", dec_layers=2, dec_layer_used="first")
    batch = _batch(last, rng, actions=False)
    variables = _random_variables(last, batch)  # the same parameter tree for both switches
    g_first = _action_grads(first, variables, batch)
    g_last = _action_grads(last, variables, batch)
    assert all(not np.any(np.asarray(x)) for x in jax.tree.leaves(g_first["decoder1"]))
    assert _max_abs(g_first["decoder0"]) > 0
    assert _max_abs(g_last["decoder1"]) > 0 and _max_abs(g_last["decoder0"]) > 0


def test_predict_is_eval_mode_and_ignores_actions():
    cfg = policy_preset("tiny")
    rng = np.random.default_rng(2)
    batch = _batch(cfg, rng)
    other = dict(batch, actions=batch["actions"] + 1.0, action_pad=~batch["action_pad"])
    variables = _random_variables(cfg, batch, seed=2)
    predict = jax.jit(functools.partial(objective.predict, config=cfg))
    got = predict(variables["params"], variables["batch_stats"], batch)
    chex.assert_shape(got, (B, cfg.chunk, 6))
    np.testing.assert_array_equal(
        got, predict(variables["params"], variables["batch_stats"], other)
    )
    # whereas in eval mode with actions the network uses the CVAE encoder's mean
    apply = jax.jit(functools.partial(Policy(cfg).apply, train=False))
    with_mu = apply(variables, batch)
    assert not np.allclose(with_mu["actions"], got)
    assert not np.allclose(apply(variables, other)["mu"], with_mu["mu"])


def test_unknown_indices_before_contact():
    contact = np.array([False, True, False, True])
    got = np.asarray(
        property_token.indices(
            contact, np.array([0, 1, 2, 2]), np.array([0, 9, 3, 0]), [2, 0, 1, 1]
        )
    )
    want = np.array([[0, 3, 10, 3], [1, 1, 9, 0], [0, 3, 10, 3], [1, 2, 0, 1]])
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.int32
    assert property_token.UNKNOWN == (3, 10, 3)


def test_perturb_identity_range_and_independent_keys():
    rng = np.random.default_rng(0)
    n = 2000
    mass, stiff, fric = rng.integers(0, 3, n), rng.integers(0, 10, n), rng.integers(0, 3, n)
    key = jax.random.key(0)
    same = property_token.perturb(key, mass, stiff, fric, (0.0, 0.0, 0.0))
    for got, want in zip(same, (mass, stiff, fric)):
        np.testing.assert_array_equal(got, want)
    noisy = property_token.perturb(key, mass, stiff, fric, (3.0, 5.0, 3.0))
    for got, top in zip(noisy, (2, 9, 2)):
        got = np.asarray(got)
        assert got.dtype == np.int32 and got.min() == 0 and got.max() == top
    # sigma 0.5: an index moves with probability 2 Phi(-1) = 0.317 (less at the clipped ends)
    half = property_token.perturb(key, mass, stiff, fric, (0.5,) * 3)
    assert 0.2 < np.mean(np.asarray(half[1]) != stiff) < 0.35
    # one key per property: equal inputs and sigmas still get different noise
    zeros = np.full(n, 1)
    m, s, f = property_token.perturb(jax.random.key(1), zeros, zeros, zeros, (1.0, 1.0, 1.0))
    assert np.any(np.asarray(m) != np.asarray(f)) and np.any(np.asarray(m) != np.asarray(s))
    # a different key, different noise
    other = property_token.perturb(jax.random.key(2), mass, stiff, fric, (3.0, 5.0, 3.0))
    assert np.any(np.asarray(other[1]) != np.asarray(noisy[1]))


def test_zero_encoding_ignores_properties_before_contact():
    rng = np.random.default_rng(1)
    cfg = policy_preset("tiny", unknown_encoding="zero")
    batch = _batch(cfg, rng, actions=False, b=4)
    variables = _random_variables(cfg, batch, seed=1)
    apply = jax.jit(functools.partial(Policy(cfg).apply, train=False))

    def with_props(props):
        return np.asarray(
            apply(variables, dict(batch, props=jnp.asarray(props, jnp.int32)))["actions"]
        )

    before_a = with_props([[0, 3, 10, 3], [0, 0, 0, 0], [0, 2, 9, 2], [0, 1, 4, 0]])
    before_b = with_props([[0, 0, 0, 0], [0, 2, 5, 1], [0, 3, 10, 3], [0, 0, 9, 2]])
    np.testing.assert_array_equal(before_a, before_b)
    after_a = with_props([[1, 0, 0, 0], [1, 0, 0, 0], [1, 2, 9, 2], [1, 1, 4, 0]])
    after_b = with_props([[1, 2, 5, 1], [1, 0, 0, 2], [1, 0, 9, 2], [1, 1, 4, 0]])
    changed = np.any(after_a != after_b, axis=(1, 2))
    np.testing.assert_array_equal(changed, [True, True, True, False])
    assert np.all(np.isfinite(before_a))


def test_position_tables():
    table = sinusoid_table(5, 8)
    np.testing.assert_allclose(table[3, 0], np.sin(3.0), rtol=1e-6)
    np.testing.assert_allclose(table[3, 5], np.cos(3.0 / 10000 ** (4 / 8)), rtol=1e-6)
    pos = sine_position_2d(3, 5, 16)
    assert pos.shape == (15, 16)
    # row-major tokens: the first half encodes the row, the second the column
    np.testing.assert_array_equal(pos[0, :8], pos[4, :8])
    np.testing.assert_array_equal(pos[0, 8:], pos[5, 8:])
    assert not np.allclose(pos[0, 8:], pos[1, 8:])


def test_configs_validate():
    with pytest.raises(ValueError, match="method"):
        policy_preset("tiny", method="diffusion")
    with pytest.raises(ValueError, match="dec_layer_used"):
        policy_preset("tiny", dec_layer_used=0)
    with pytest.raises(ValueError, match="unknown_encoding"):
        policy_preset("tiny", unknown_encoding="none")
    with pytest.raises(ValueError, match="d_model"):
        policy_preset("tiny", d_model=30)
    with pytest.raises(ValueError, match="image_downscale"):
        policy_preset("tiny", image_downscale=7)
    with pytest.raises(ValueError, match="warmup_steps"):
        policy_train_preset("tiny", warmup_steps=100)
    with pytest.raises(ValueError, match="sigma_stiffness"):
        policy_train_preset("tiny", sigma_stiffness=-1.0)
    with pytest.raises(ValueError, match="unknown policy preset"):
        policy_preset("huge")
    cpu, paper = policy_preset("cpu"), policy_preset("paper")
    assert (cpu.d_model, cpu.chunk, cpu.backbone_blocks) == (128, 10, (1, 1, 1, 1))
    assert (paper.d_model, paper.ffn_dim, paper.dropout, paper.latent_dim) == (512, 3200, 0.1, 32)
    assert paper.dec_layer_used == "last" and paper.unknown_encoding == "token"
    assert policy_train_preset("paper").sigmas == (0.5, 1.0, 0.5)
