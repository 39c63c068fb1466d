"""The policy objective: loss and normaliser against numpy, batch gathering, and a few vmapped
training steps on a tiny fixed problem (loss falls, seeds differ, metrics (S, K))."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.policy import objective
from vitacphys_jax.policy.config import policy_preset, policy_train_preset

N, T = 3, 9


def _data(rng, tactile=False):
    lengths = np.array([9, 6, 4], np.int32)
    return objective.PolicyData(
        rgb=jnp.asarray(rng.integers(0, 256, (N, T, 90, 160, 3)), jnp.uint8),
        proprio=jnp.asarray(rng.normal(size=(N, T, 6)), jnp.float32),
        action=jnp.asarray(rng.normal(size=(N, T, 6)) * 2 + 1, jnp.float32),
        contact_index=jnp.array([3, 0, 10], jnp.int32),  # episode 2: no contact
        props_gt=jnp.array([[0, 5, 2], [2, 9, 0], [1, 0, 1]], jnp.int32),
        length=jnp.asarray(lengths),
        tactile_features=jnp.asarray(rng.normal(size=(N, T, 18)), jnp.float32) if tactile else None,
    )


def _valid(data):
    return np.arange(T)[None, :] < np.asarray(data.length)[:, None]


def test_normaliser_matches_numpy_with_std_clip():
    rng = np.random.default_rng(0)
    proprio = rng.normal(size=(N, T, 6)) * np.array([1, 2, 3, 4, 5, 6])
    action = rng.normal(size=(N, T, 6))
    action[..., 4] = 0.3 + 1e-4 * rng.normal(size=(N, T))  # nearly constant: std clipped
    mask = _valid(_data(rng))
    proprio[~mask] = 1e6  # padding must not count
    norm = objective.fit_normaliser(proprio, action, mask)
    for got_mean, got_std, x in (
        (norm.proprio_mean, norm.proprio_std, proprio),
        (norm.action_mean, norm.action_std, action),
    ):
        frames = x[mask]
        np.testing.assert_allclose(got_mean, frames.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(got_std, np.maximum(frames.std(0), 1e-2), rtol=1e-5)
    assert float(norm.action_std[4]) == pytest.approx(1e-2)
    a = jnp.asarray(action[0], jnp.float32)
    np.testing.assert_allclose(
        objective.denormalise_action(norm, objective.normalise_action(norm, a)), a, atol=1e-5
    )
    np.testing.assert_allclose(
        objective.normalise_proprio(norm, proprio[0, :2]),
        (proprio[0, :2] - proprio[mask].mean(0)) / proprio[mask].std(0),
        rtol=1e-4,
        atol=1e-5,
    )


@pytest.mark.parametrize("method", ["phys", "vitacformer"])
def test_loss_matches_numpy(method):
    cfg = policy_preset("tiny", method=method)
    rng = np.random.default_rng(1)
    b, k, z = 5, cfg.chunk, cfg.latent_dim
    a, a_hat = rng.normal(size=(b, k, 6)), rng.normal(size=(b, k, 6))
    pad = rng.random((b, k)) < 0.4
    mu, logvar = rng.normal(size=(b, z)), 0.5 * rng.normal(size=(b, z))
    tac, tac_hat = rng.normal(size=(b, 4, 36)), rng.normal(size=(b, 4, 36))
    outputs = {"actions": a_hat, "mu": mu, "logvar": logvar, "tactile_next": tac_hat}
    batch = {"actions": a, "action_pad": pad, "tactile_target": tac}
    outputs = {n: jnp.asarray(v, jnp.float32) for n, v in outputs.items()}
    total, aux = objective.loss(outputs, {n: jnp.asarray(v) for n, v in batch.items()}, cfg)

    l1 = np.abs(a - a_hat)[~pad].mean()
    kl = np.mean(np.sum(0.5 * (mu**2 + np.exp(logvar) - 1.0 - logvar), axis=1))
    want = l1 + 10.0 * kl
    np.testing.assert_allclose(aux["loss/l1"], l1, rtol=1e-5)
    np.testing.assert_allclose(aux["loss/kl"], kl, rtol=1e-5)
    if method == "vitacformer":
        tactile = np.abs(tac - tac_hat).mean()
        np.testing.assert_allclose(aux["loss/tactile"], tactile, rtol=1e-5)
        want = want + tactile
    else:
        assert "loss/tactile" not in aux
    np.testing.assert_allclose(total, want, rtol=1e-5)
    # no valid entries: l1 is 0, not NaN
    _, aux = objective.loss(outputs, dict(batch, action_pad=np.ones((b, k), bool)), cfg)
    assert float(aux["loss/l1"]) == 0.0


def test_sample_batch_gathers_chunks_props_and_tactile():
    rng = np.random.default_rng(2)
    cfg = policy_preset("tiny", method="vitacformer")
    data = _data(rng, tactile=True)
    feats = np.asarray(data.tactile_features)
    norm = objective.fit_normaliser(data.proprio, data.action, _valid(data), feats)
    tc = policy_train_preset("tiny")
    ep, t = np.array([0, 1, 1, 2]), np.array([7, 0, 5, 1])
    batch = objective.sample_batch(data, ep, t, None, cfg, tc, norm, train=False)
    chex.assert_shape(batch["rgb"], (4, 90, 160, 3))
    np.testing.assert_array_equal(batch["rgb"], np.asarray(data.rgb)[ep, t])
    k, h = cfg.chunk, cfg.tactile_history
    action = np.asarray(data.action)
    mean, std = np.asarray(norm.action_mean), np.asarray(norm.action_std)
    for i, (e, s) in enumerate(zip(ep, t)):
        n = int(data.length[e])
        pad = np.arange(s, s + k) >= n
        np.testing.assert_array_equal(batch["action_pad"][i], pad)
        want = (action[e, s : min(s + k, n)] - mean) / std
        np.testing.assert_allclose(batch["actions"][i, : len(want)], want, rtol=1e-5, atol=1e-5)
        assert not np.any(np.asarray(batch["actions"][i, len(want) :]))
        past = feats[e, np.clip(np.arange(s - h + 1, s + 1), 0, None)]
        future = feats[e, np.clip(np.arange(s + 1, s + h + 1), None, n - 1)]
        # Both windows are relative to the history window's first frame (one reference).
        for got, frames in ((batch["tactile"][i], past), (batch["tactile_target"][i], future)):
            t_mean, t_std = np.asarray(norm.tactile_mean), np.asarray(norm.tactile_std)
            want = np.concatenate([(frames - t_mean) / t_std, (frames - past[:1]) / t_std], -1)
            np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert "props" not in batch

    phys = policy_preset("tiny")
    batch = objective.sample_batch(data, ep, t, None, phys, tc, norm, train=False)
    # contact_index (3, 0, 10): ep 0 at t 7 in contact, ep 1 always, ep 2 never
    want = [[1, 0, 5, 2], [1, 2, 9, 0], [1, 2, 9, 0], [0, 3, 10, 3]]
    np.testing.assert_array_equal(batch["props"], want)
    noisy = objective.sample_batch(data, ep, t, jax.random.key(0), phys, tc, norm)
    np.testing.assert_array_equal(noisy["props"][3], [0, 3, 10, 3])  # unknown stays unknown
    quiet = policy_train_preset("tiny", sigma_mass=0.0, sigma_stiffness=0.0, sigma_friction=0.0)
    same = objective.sample_batch(data, ep, t, None, phys, quiet, norm)
    np.testing.assert_array_equal(same["props"], want)


S, K, B = 2, 6, 4


@pytest.fixture(scope="module")
def trained():
    """Two seeds, two chunks of K steps on one fixed batch of the tiny phys policy (one compile
    of the initialisation and one of the chunk step, about 20 s on 2 cores)."""
    cfg = policy_preset("tiny")
    tc = policy_train_preset("tiny")
    data = _data(np.random.default_rng(3))
    norm = objective.fit_normaliser(data.proprio, data.action, _valid(data))
    ep, t = np.array([0, 0, 1, 2]), np.array([1, 5, 3, 2])
    example = objective.sample_batch(data, ep, t, None, cfg, tc, norm, train=False)
    states = objective.create_states(jax.random.split(jax.random.key(0), S), cfg, tc, example)
    step = objective.make_chunk_step(cfg, tc, data, norm, S)
    inputs = (np.broadcast_to(ep, (S, K, B)), np.broadcast_to(t, (S, K, B)))
    chunks = []
    for _ in range(2):
        states, metrics = step(states, inputs)
        chunks.append(jax.tree.map(np.asarray, metrics))
    metrics = jax.tree.map(lambda a, b: np.concatenate([a, b], axis=1), *chunks)
    return states, metrics


def test_training_steps_lower_the_loss_and_seeds_differ(trained):
    states, metrics = trained
    assert set(metrics) == {"loss", "loss/l1", "loss/kl", "step"}
    for value in metrics.values():
        chex.assert_shape(value, (S, 2 * K))
    np.testing.assert_array_equal(metrics["step"], np.broadcast_to(np.arange(2 * K), (S, 2 * K)))
    np.testing.assert_array_equal(states.step, [2 * K, 2 * K])
    assert np.all(np.isfinite(metrics["loss"]))
    for name in ("loss", "loss/l1"):
        first, last = metrics[name][:, :3].mean(1), metrics[name][:, -3:].mean(1)
        assert np.all(last < first), (name, first, last)
    assert not np.allclose(metrics["loss"][0], metrics["loss"][1])
    kernels = states.params["action_head"]["kernel"]
    assert not np.allclose(kernels[0], kernels[1])
