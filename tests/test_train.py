"""Seed-vmapped training: equal to single-seed runs, no recompilation, gradients equal to plain
autodiff, NaN detection, evaluation. (Sharding over devices: test_sharding.py.)

One module-scoped fixture compiles and runs everything that trains, so the expensive compiles
happen once: a 3-seed step with a fused gather, and a single-seed step scanned over K steps.
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import traverse_util

from vitacphys_jax import train
from vitacphys_jax.batch_spec import random_batch
from vitacphys_jax.config import model_preset, train_preset
from vitacphys_jax.losses import TASKS, task_losses
from vitacphys_jax.normalization import StiffnessNormalizer
from vitacphys_jax.predictor import ViTacPhys

# Every test here shares one fixture that compiles three training steps (~1 min on 2 cores).
pytestmark = pytest.mark.slow

MODEL = model_preset("tiny")
TRAIN = train_preset("tiny")
S, B, K, POOL = 3, 4, 3, 10
TRACES = {"gather": 0}


def counting_gather(dataset, episode_B, t_B):
    """A toy window gather (pool index = episode); counts how often it is traced."""
    TRACES["gather"] += 1
    batch = jax.tree.map(lambda x: x[episode_B], dataset)
    return dict(batch, t=t_B)


def _setup():
    dataset = random_batch(7, MODEL, POOL)
    keys = jax.random.split(jax.random.key(0), S)
    norms = StiffnessNormalizer(jnp.array([0.0, 0.3, -0.2]), jnp.array([1.0, 0.8, 1.2]))
    # each seed its own data order
    episodes = np.stack([np.random.default_rng(s).integers(0, POOL, (K, B)) for s in range(S)])
    ts = np.zeros_like(episodes)
    return dataset, keys, norms, jnp.asarray(episodes, jnp.int32), jnp.asarray(ts, jnp.int32)


def run_vmapped():
    """S seeds, K steps of the jitted gather-fused step; returns (states, step fn, metrics
    (S, K))."""
    dataset, keys, norms, episodes, ts = _setup()
    states = train.init_train_states(MODEL, TRAIN, keys, norms)
    step = train.make_train_step(
        MODEL, TRAIN, num_seeds=S, gather=counting_gather, seed_loop="vmap"
    )
    history = []
    for k in range(K):
        states, metrics = step(states, dataset, episodes[:, k], ts[:, k])
        history.append(metrics)
    metrics = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs], axis=1), *history)
    return states, step, metrics


def _host(tree):
    return jax.tree.map(np.asarray, tree)


@pytest.fixture(scope="module")
def runs():
    with jax.numpy_rank_promotion("raise"):
        dataset, keys, norms, episodes, ts = _setup()
        out = {}
        states, step, metrics = run_vmapped()
        out["vmapped"] = {
            "params": _host(states.params),
            "batch_stats": _host(states.batch_stats),
            "weights": np.asarray(states.weighting.weights),
            "step": np.asarray(states.step),
            "metrics": metrics,
        }
        # A poisoned dataset of the same shapes: no retrace, and the NaN is located.
        bad = dict(dataset, stiffness=-jnp.ones_like(dataset["stiffness"]))
        _, out["nan_metrics"] = step(states, bad, episodes[:, 0], ts[:, 0])
        out["traces"], out["cache_size"] = TRACES["gather"], step._cache_size()

        single_step = train.make_train_step(MODEL, TRAIN, num_seeds=1, num_steps=K)
        out["single"] = []
        for i in range(S):
            norm_i = StiffnessNormalizer(norms.mu[i : i + 1], norms.sigma[i : i + 1])
            state = train.init_train_states(MODEL, TRAIN, keys[i : i + 1], norm_i)
            if i == 0:
                out["initial0"] = jax.tree.map(lambda x: x[0], state)
            batches = jax.tree.map(lambda x, e=episodes[i]: x[e][None], dataset)  # (1, K, B, ...)
            batches["t"] = ts[i][None]
            state, metrics = single_step(state, batches)
            out["single"].append((state, _host(metrics)))
            if i == 0:
                out["batch0"] = jax.tree.map(lambda x: x[0, 0], batches)
        # The serial seed loop (K rounds of S calls of a single-seed gradient program and one
        # vmapped update) and the unrolled one (K scanned steps of S gradient phases and one
        # vmapped update).
        batches = jax.tree.map(lambda x: x[episodes], dataset)  # (S, K, B, ...)
        batches["t"] = ts
        for loop in ("serial", "unroll"):
            step = train.make_train_step(MODEL, TRAIN, num_seeds=S, num_steps=K, seed_loop=loop)
            states = train.init_train_states(MODEL, TRAIN, keys, norms)
            states, metrics = step(states, batches)
            out[loop] = {"state": states, "metrics": _host(metrics)}
            if loop == "serial":
                out["serial_cache_size"] = (step.one_seed._cache_size(), step.update._cache_size())
        return out


def test_vmapped_seeds_equal_single_seed_runs(runs):
    vm = runs["vmapped"]
    tol = {"rtol": 2e-4, "atol": 2e-6}
    for i, (state, metrics) in enumerate(runs["single"]):
        for name in ("params", "batch_stats"):
            got = traverse_util.flatten_dict(_host(getattr(state, name)))
            for path, value in traverse_util.flatten_dict(vm[name]).items():
                np.testing.assert_allclose(value[i], got[path][0], **tol, err_msg=str(path))
        np.testing.assert_allclose(vm["weights"][i], np.asarray(state.weighting.weights[0]), **tol)
        for name in ["loss", "grad_norm"] + [f"loss/{t}" for t in TASKS]:
            np.testing.assert_allclose(vm["metrics"][name][i], metrics[name][0], **tol)
        np.testing.assert_array_equal(vm["metrics"]["step"][i], np.arange(K))
    assert np.all(vm["step"] == K)
    # the seeds really differ (own initialisation, data order and normaliser)
    kernel = vm["params"]["heads"]["stiffness"]["out"]["kernel"]
    assert not np.allclose(kernel[0], kernel[1])
    # GradNorm moved the weights, and they still sum to the number of tasks
    assert not np.allclose(vm["weights"], 1.0)
    np.testing.assert_allclose(vm["weights"].sum(axis=1), 3.0, rtol=1e-5)


@pytest.mark.parametrize("loop", ["serial", "unroll"])
def test_serial_and_unrolled_seed_loops_equal_the_vmapped_step(runs, loop):
    vm, other = runs["vmapped"], runs[loop]
    tol = {"rtol": 2e-4, "atol": 2e-6}
    for name in ("params", "batch_stats"):
        got = traverse_util.flatten_dict(_host(getattr(other["state"], name)))
        for path, value in traverse_util.flatten_dict(vm[name]).items():
            np.testing.assert_allclose(got[path], value, **tol, err_msg=str(path))
    np.testing.assert_allclose(np.asarray(other["state"].weighting.weights), vm["weights"], **tol)
    for name in ["loss", "grad_norm"] + [f"loss/{t}" for t in TASKS]:
        assert other["metrics"][name].shape == (S, K)
        np.testing.assert_allclose(other["metrics"][name], vm["metrics"][name], **tol)
    np.testing.assert_array_equal(np.asarray(other["state"].step), K)
    if loop == "serial":
        # one gradient program for the S seeds, one update program for the K steps
        assert runs["serial_cache_size"] == (1, 1)


def test_second_call_does_not_recompile(runs):
    # K + 1 calls (the last on a different dataset of the same shapes): traced and compiled once.
    assert runs["traces"] == 1
    assert runs["cache_size"] == 1


def test_step_gradients_equal_plain_autodiff(runs):
    """The trunk/top vjp split gives the gradients of the whole model's apply."""
    state, batch = runs["initial0"], runs["batch0"]
    model = ViTacPhys(MODEL)

    @jax.jit
    def reference(state, batch):
        key = jax.random.fold_in(state.key, state.step)

        def losses(params):
            (outputs, aux), _ = model.apply(
                {"params": params, "batch_stats": state.batch_stats},
                batch,
                True,
                mutable=["batch_stats"],
                rngs={"dropout": key},
            )
            return task_losses(outputs, aux, batch, state.normalizer, MODEL)

        jac = jax.jacrev(losses)(state.params)  # leaves (3, ...)
        w = state.weighting.weights
        full = jax.tree.map(lambda g: jnp.tensordot(w, g, axes=1), jac)
        shared = traverse_util.flatten_dict(train.shared_params(jac))
        assert {k[:2] for k in shared} == {
            ("vt_attention", "out"),
            ("tv_attention", "out"),
            ("text", "attention"),
            ("text", "gate"),
        }
        norms = jnp.sqrt(sum(jnp.sum(x.reshape(3, -1) ** 2, axis=1) for x in shared.values()))
        return losses(state.params), optax.tree.norm(full), norms

    with jax.numpy_rank_promotion("raise"):
        losses, grad_norm, shared_norms = reference(state, batch)
    metrics = runs["single"][0][1]
    tol = {"rtol": 1e-4, "atol": 1e-6}
    for i, task in enumerate(TASKS):
        np.testing.assert_allclose(metrics[f"loss/{task}"][0, 0], losses[i], **tol)
        np.testing.assert_allclose(
            metrics[f"shared_grad_norm/{task}"][0, 0], shared_norms[i], **tol
        )
    np.testing.assert_allclose(metrics["grad_norm"][0, 0], grad_norm, **tol)


def test_nan_loss_is_reported_with_step_seed_and_task(runs):
    with pytest.raises(train.NonFiniteLossError, match=rf"stiffness loss .* at step {K} of seed 0"):
        train.check_finite(runs["nan_metrics"])
    train.check_finite(runs["vmapped"]["metrics"])  # finite: no error
    # (S, K) metrics: the earliest step wins, then the lowest seed
    fake = {
        "step": np.array([[0, 1, 2], [0, 1, 2]]),
        "loss/mass": np.array([[1.0, 1.0, np.nan], [1.0, np.inf, 1.0]]),
        "loss/friction": np.ones((2, 3)),
        "loss": np.ones((2, 3)),
    }
    with pytest.raises(train.NonFiniteLossError, match="mass loss \\(inf\\) at step 1 of seed 1"):
        train.check_finite(fake)


def test_eval_step_predictions(runs):
    states = [s for s, _ in runs["single"]]
    stacked = jax.tree.map(lambda *xs: jnp.concatenate(xs), *states)
    dataset, _, norms, episodes, _ = _setup()
    batch = jax.tree.map(lambda x: x[episodes[:, 0]], dataset)  # (S, B, ...)
    with jax.numpy_rank_promotion("raise"):
        preds = train.make_eval_step(MODEL, num_seeds=S, seed_loop="vmap")(stacked, batch)
    assert preds["mass_class"].shape == (S, B) and preds["mass_class"].dtype == jnp.int32
    assert preds["friction_probs"].shape == (S, B, 3)
    np.testing.assert_allclose(np.sum(preds["mass_probs"], axis=-1), 1.0, rtol=1e-5)
    # stiffness in N/mm through each seed's own normaliser
    z = np.asarray(preds["stiffness_normalized"])
    want = np.exp(z * np.asarray(norms.sigma)[:, None] + np.asarray(norms.mu)[:, None])
    np.testing.assert_allclose(preds["stiffness"], want, rtol=1e-5)
    with jax.numpy_rank_promotion("raise"):
        serial = train.make_eval_step(MODEL, num_seeds=S, seed_loop="serial")(stacked, batch)
    for name, value in preds.items():
        np.testing.assert_allclose(serial[name], value, rtol=1e-5, atol=1e-6, err_msg=name)
