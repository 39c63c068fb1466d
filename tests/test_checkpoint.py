"""A run resumed from its latest orbax checkpoint ends exactly like an uninterrupted run."""

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax import train
from vitacphys_jax.batch_spec import random_batch
from vitacphys_jax.checkpoint import (
    checkpoint_manager,
    latest_epoch,
    restore_checkpoint,
    save_checkpoint,
)
from vitacphys_jax.config import model_preset, train_preset
from vitacphys_jax.normalization import StiffnessNormalizer

# Same configs and step arguments as test_train's single-seed runs: the compiled step is shared.
MODEL = model_preset("tiny")
TRAIN = train_preset("tiny")
K, B, POOL, EPOCHS = 3, 4, 10, 3


def _epoch_batch(dataset, epoch):
    # the runner's data order: a generator seeded by (seed, epoch), so a resumed run replays it
    episodes = np.random.default_rng([0, epoch]).integers(0, POOL, (K, B))
    batch = jax.tree.map(lambda x: x[episodes][None], dataset)  # (1, K, B, ...)
    batch["t"] = jnp.zeros((1, K, B), jnp.int32)
    return batch


def _fresh_state():
    norm = StiffnessNormalizer(jnp.array([0.2]), jnp.array([0.9]))
    return train.init_train_states(MODEL, TRAIN, jax.random.split(jax.random.key(5), 1), norm)


def _host(tree):
    return jax.tree.map(np.asarray, tree)


def _train(state, step, dataset, epochs, manager):
    metrics = []
    for epoch in epochs:
        state, m = step(state, _epoch_batch(dataset, epoch))
        train.check_finite(m)
        metrics.append(_host(m))
        save_checkpoint(
            manager, epoch + 1, state, {"epoch": epoch + 1, "loss": float(m["loss"][0, -1])}
        )
    return state, metrics


def test_resume_from_latest_checkpoint_equals_uninterrupted(tmp_path):
    dataset = random_batch(9, MODEL, POOL)
    step = train.make_train_step(MODEL, TRAIN, num_seeds=1, num_steps=K)
    with jax.numpy_rank_promotion("raise"):
        full, full_metrics = _train(
            _fresh_state(), step, dataset, range(EPOCHS), checkpoint_manager(tmp_path / "a")
        )
        full = _host(full.params), _host(full.batch_stats), _host(full.weighting)

        # interrupted after the first epoch ...
        _train(_fresh_state(), step, dataset, range(1), checkpoint_manager(tmp_path / "b"))
        # ... and resumed by a new manager on the same folder, into a freshly initialised template
        manager = checkpoint_manager(tmp_path / "b")
        assert latest_epoch(manager) == 1
        state, epoch, meta = restore_checkpoint(manager, _fresh_state())
        assert epoch == 1 and meta["epoch"] == 1
        assert int(state.step[0]) == K
        resumed, resumed_metrics = _train(state, step, dataset, range(epoch, EPOCHS), manager)

    for a, b in zip(full_metrics[1:], resumed_metrics):
        jax.tree.map(np.testing.assert_array_equal, a, b)
    got = _host(resumed.params), _host(resumed.batch_stats), _host(resumed.weighting)
    jax.tree.map(np.testing.assert_array_equal, full, got)
    # the run really trained, and the old checkpoints were pruned to the last two
    assert not np.allclose(full_metrics[0]["loss"], full_metrics[-1]["loss"])
    assert sorted(checkpoint_manager(tmp_path / "a").all_steps()) == [2, 3]


def test_no_checkpoint_gives_none(tmp_path):
    assert restore_checkpoint(checkpoint_manager(tmp_path / "empty"), {"x": jnp.zeros(2)}) is None


def test_async_save_keeps_the_state_of_its_call_although_the_next_step_donates_it(tmp_path):
    dataset = random_batch(9, MODEL, POOL)
    step = train.make_train_step(MODEL, TRAIN, num_seeds=1, num_steps=K)
    state = _fresh_state()
    state, _ = step(state, _epoch_batch(dataset, 0))
    saved = _host(state.replace(key=jax.random.key_data(state.key)))
    manager = checkpoint_manager(tmp_path / "async", async_save=True)
    save_checkpoint(manager, 1, state, {"epoch": 1}, block=False)
    state, _ = step(state, _epoch_batch(dataset, 1))  # the state argument is donated
    later = _host(state.replace(key=jax.random.key_data(state.key)))
    restored, number, meta = restore_checkpoint(manager, _fresh_state())  # waits for the write
    assert number == 1 and meta == {"epoch": 1}
    restored = restored.replace(key=jax.random.key_data(restored.key))
    jax.tree.map(np.testing.assert_array_equal, saved, _host(restored))
    # the step after the save really changed the state, so equality above is not vacuous
    changed = jax.tree.leaves(jax.tree.map(lambda a, b: not np.array_equal(a, b), saved, later))
    assert any(changed)
