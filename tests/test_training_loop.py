"""The library's training loop on its own: a toy linear regression with optax, two seeds."""

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from vitacphys_jax import training_loop
from vitacphys_jax.training_loop import (
    CheckpointMismatch,
    Controls,
    EpochEnd,
    Hooks,
    LoopConfig,
    NonFiniteLossError,
    RunIncomplete,
)

S, D, N, B = 2, 3, 24, 4  # seeds, features, examples, batch
CONFIG = LoopConfig(epochs=3, chunks_per_epoch=3, chunk_steps=2, num_seeds=S)
TX = optax.adam(0.05)


@flax.struct.dataclass
class State:
    w: jax.Array  # (S, D)
    opt_state: optax.OptState
    step: jax.Array  # (S,) int32


def _data():
    rng = np.random.default_rng(0)
    x_ND = rng.normal(size=(N, D)).astype(np.float32)
    y_N = (x_ND @ np.array([1.0, -2.0, 0.5], np.float32)).astype(np.float32)
    return jnp.asarray(x_ND), jnp.asarray(y_N)


X_ND, Y_N = _data()


def _init() -> State:
    keys = jax.random.split(jax.random.key(0), S)
    w_SxD = jax.vmap(lambda k: jax.random.normal(k, (D,)))(keys)
    return State(w_SxD, jax.vmap(TX.init)(w_SxD), jnp.zeros(S, jnp.int32))


def _one_seed(state: State, index_KxB):
    def one_step(state, index_B):
        def loss_fn(w):
            return jnp.mean((X_ND[index_B] @ w - Y_N[index_B]) ** 2)

        loss, grad = jax.value_and_grad(loss_fn)(state.w)
        updates, opt_state = TX.update(grad, state.opt_state, state.w)
        new = State(optax.apply_updates(state.w, updates), opt_state, state.step + 1)
        return new, {"step": state.step, "loss": loss}

    return jax.lax.scan(one_step, state, index_KxB)


_STEP = jax.jit(jax.vmap(_one_seed), donate_argnums=0)


def step(state, index_SxKxB):
    return _STEP(state, index_SxKxB)


def chunks(epoch: int) -> list[np.ndarray]:
    """Per chunk, (S, K, B) example indices: each seed's own permutation of this epoch."""
    orders = [np.random.default_rng([s, epoch]).permutation(N) for s in range(S)]
    order_SxM = np.stack(orders)[:, : CONFIG.steps_per_epoch * B]
    index_SxCxKxB = order_SxM.reshape(S, CONFIG.chunks_per_epoch, CONFIG.chunk_steps, B)
    return [index_SxCxKxB[:, c] for c in range(CONFIG.chunks_per_epoch)]


def _history(result):
    return [{k: v for k, v in h.items() if k != "seconds"} for h in result.history]


def test_plan_chunks_takes_the_largest_divisor():
    assert training_loop.plan_chunks(12, 5) == (4, 3)
    assert training_loop.plan_chunks(7, 4) == (1, 7)  # prime: one step per call
    assert training_loop.plan_chunks(3, 8) == (3, 1)
    with pytest.raises(ValueError, match="max_chunk_steps"):
        training_loop.plan_chunks(3, 0)


def test_resume_after_a_time_budget_stop_equals_an_uninterrupted_run(tmp_path):
    full = training_loop.run(_init(), step, chunks, config=CONFIG, checkpoint_dir=tmp_path / "a")
    assert [h["epoch"] for h in full.history] == [1, 2, 3] and full.resumed_from_step is None
    assert np.asarray(full.state.step).tolist() == [9 * 2] * S
    # A fake clock: each device call takes 1 s. With a deadline at 5.5 s the loop stops in the
    # second epoch, after its first chunk (the next one would overrun), with a checkpoint.
    clock = {"now": 0.0}

    def timed(state, inputs):
        clock["now"] += 1.0
        return step(state, inputs)

    stopped = tmp_path / "b"
    with pytest.raises(RunIncomplete, match="time budget") as stop:
        training_loop.run(
            _init(), timed, chunks, config=CONFIG, checkpoint_dir=stopped,
            controls=Controls(deadline=5.5), clock=lambda: clock["now"],
        )  # fmt: skip
    assert (stop.value.epoch, stop.value.step) == (1, 4 * 2)
    resumed = training_loop.run(
        _init(), step, chunks, config=CONFIG, checkpoint_dir=stopped, resume=True
    )
    assert resumed.resumed_from_step == 8
    assert _history(resumed) == _history(full)
    np.testing.assert_array_equal(np.asarray(resumed.state.w), np.asarray(full.state.w))


def test_a_nan_loss_names_step_and_seed_and_keeps_the_last_good_checkpoint(tmp_path):
    def poisoned(state, inputs):
        state, metrics = step(state, inputs)
        seed_S1 = jnp.arange(S)[:, None]
        nan = jnp.where((metrics["step"] == 7) & (seed_S1 == 1), jnp.nan, metrics["loss"])
        return state, dict(metrics, loss=nan)

    with pytest.raises(
        NonFiniteLossError,
        match=r"non-finite total loss \(nan\) at step 7 of seed 1 \(last good checkpoint: step 6",
    ):
        training_loop.run(_init(), poisoned, chunks, config=CONFIG, checkpoint_dir=tmp_path)


def test_hooks_are_called_per_chunk_and_epoch_and_select_each_seeds_best_epoch(tmp_path):
    calls = {"start": [], "chunk": [], "epoch": []}
    weights = []
    # Seed 0 scores best after epoch 2, seed 1 after epoch 1 (lower is better).
    scores = {0: [3.0, 1.0], 1: [1.0, 2.0], 2: [2.0, 3.0]}

    def on_epoch_end(state, epoch):
        calls["epoch"].append(epoch)
        weights.append(np.array(state.w))  # a copy: the next step donates the state
        return EpochEnd({"val": f"epoch {epoch}"}, np.asarray(scores[epoch]))

    def on_chunk(position, metrics):
        calls["chunk"].append((position, metrics["loss"].shape))

    hooks = Hooks(
        on_start=lambda position, resumed: calls["start"].append((position, resumed)),
        on_chunk=on_chunk,
        on_epoch_end=on_epoch_end,
    )
    result = training_loop.run(
        _init(), step, chunks, config=CONFIG, checkpoint_dir=tmp_path, hooks=hooks,
        select=lambda state: {"w": state.w},
    )  # fmt: skip
    assert calls["start"] == [((0, 0, 0), False)]
    assert [p for p, _ in calls["chunk"]] == [
        (e, c, e * 6 + c * 2) for e in range(3) for c in (1, 2, 3)
    ]
    assert {shape for _, shape in calls["chunk"]} == {(S, 2)}
    assert calls["epoch"] == [0, 1, 2]
    assert [h["val"] for h in result.history] == ["epoch 0", "epoch 1", "epoch 2"]
    assert [h["selected"] for h in result.history] == [[True, True], [True, False], [False, False]]
    assert list(result.history[0]) == ["epoch", "train", "val", "selected", "seconds"]
    assert set(result.history[0]["train"]) == {"loss"}  # every metric but "step"
    assert result.selected_epochs == [2, 1]
    np.testing.assert_array_equal(np.asarray(result.selected["w"][0]), weights[1][0])
    np.testing.assert_array_equal(np.asarray(result.selected["w"][1]), weights[0][1])
    # the epoch means in the history are those of the metrics the chunks reported
    assert np.all(np.isfinite(result.history[-1]["train"]["loss"]))


def test_resume_refuses_a_checkpoint_of_another_fingerprint(tmp_path):
    with pytest.raises(RunIncomplete, match="after epoch 1"):
        training_loop.run(
            _init(), step, chunks, config=CONFIG, checkpoint_dir=tmp_path, fingerprint="a",
            controls=Controls(stop_after_epoch=1),
        )  # fmt: skip
    with pytest.raises(CheckpointMismatch, match="different configuration"):
        training_loop.run(
            _init(), step, chunks, config=CONFIG, checkpoint_dir=tmp_path, fingerprint="b",
            resume=True,
        )  # fmt: skip


def test_loop_config_validates_its_fields():
    with pytest.raises(ValueError, match="chunk_steps"):
        LoopConfig(epochs=1, chunks_per_epoch=1, chunk_steps=0)
