"""The offline executed-action score against a NumPy replay of the same chunks: temporal
ensembling written as ACT's weighted mean over the predictions for each frame, open-loop chunks
as a queue read every n frames."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.policy import ensemble, objective, offline_eval
from vitacphys_jax.policy.config import policy_preset, policy_train_preset

N, T = 2, 9
LENGTH = np.array([9, 6], np.int32)


def numpy_executed(chunks_TkA, mode, coeff=0.01, n_steps=None):
    t_len, k, _ = chunks_TkA.shape
    out = []
    for t in range(t_len):
        if mode == "ensemble":
            # predictions for frame t were made at s = t-k+1 .. t; i = 0 is the oldest
            made = [s for s in range(max(0, t - k + 1), t + 1)]
            w = np.exp(-coeff * np.arange(len(made)))
            preds = np.stack([chunks_TkA[s, t - s] for s in made])
            out.append((w[:, None] * preds).sum(0) / w.sum())
        else:
            n = k if n_steps is None else n_steps
            s = (t // n) * n
            out.append(chunks_TkA[s, t - s])
    return np.stack(out)


@pytest.fixture(scope="module")
def setup():
    cfg = policy_preset("tiny")
    tc = policy_train_preset("tiny")
    rng = np.random.default_rng(0)
    data = objective.PolicyData(
        rgb=jnp.asarray(rng.integers(0, 256, (N, T, 90, 160, 3)), jnp.uint8),
        proprio=jnp.asarray(rng.normal(size=(N, T, 6)), jnp.float32),
        action=jnp.asarray(rng.normal(size=(N, T, 6)), jnp.float32),
        contact_index=jnp.array([3, 2], jnp.int32),
        props_gt=jnp.array([[2, 7, 1], [0, 1, 2]], jnp.int32),
        length=jnp.asarray(LENGTH),
    )
    mask = np.arange(T)[None] < LENGTH[:, None]
    norm = objective.fit_normaliser(data.proprio, data.action, mask, None)
    example = objective.sample_batch(
        data, np.array([0]), np.array([0]), None, cfg, tc, norm, train=False
    )
    # Initialised in one compiled program: op by op, the initialisers' small programs cost
    # several times its compile.
    st = jax.jit(objective.create_state, static_argnums=(1, 2))(jax.random.key(0), cfg, tc, example)
    variables = {"params": st.params, "batch_stats": st.batch_stats, "normaliser": norm}
    return cfg, tc, data, variables


def test_chunks_are_the_networks_at_every_valid_frame(setup):
    cfg, tc, data, variables = setup
    chunks = np.asarray(offline_eval.episode_chunks(variables, data, cfg, tc, batch=4))
    assert chunks.shape == (N, T, cfg.chunk, 6)
    for e in range(N):
        for t in range(LENGTH[e]):
            b = objective.sample_batch(
                data,
                np.array([e]),
                np.array([t]),
                None,
                cfg,
                tc,
                variables["normaliser"],
                train=False,
            )
            want = objective.predict(variables["params"], variables["batch_stats"], b, cfg)[0]
            np.testing.assert_allclose(chunks[e, t], want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    "execution",
    [
        ensemble.ExecutionConfig("ensemble", 0.01),
        ensemble.ExecutionConfig("ensemble", -0.5),
        ensemble.ExecutionConfig("open_loop", n_action_steps=2),
        ensemble.ExecutionConfig("open_loop"),
    ],
)
def test_executed_l1_equals_a_numpy_replay(setup, execution):
    cfg, tc, data, variables = setup
    chunks = np.asarray(offline_eval.episode_chunks(variables, data, cfg, tc, batch=4))
    target = np.asarray(objective.normalise_action(variables["normaliser"], data.action))
    errors = []
    for e in range(N):
        n = LENGTH[e]
        got = np.asarray(offline_eval.executed_actions(jnp.asarray(chunks[e, :n]), execution))
        want = numpy_executed(
            chunks[e, :n], execution.mode, execution.coeff, execution.n_action_steps
        )
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        errors.append(np.abs(want - target[e, :n]))
    want_l1 = np.concatenate(errors).mean()
    got_l1 = offline_eval.make_executed_l1(cfg, tc, execution, batch=4)(variables, data)
    np.testing.assert_allclose(float(got_l1), want_l1, rtol=1e-5)


def test_a_sweep_trains_each_value_and_chooses_the_lowest_validation_score(setup, tmp_path):
    from experiments import policy_sweep
    from experiments.grasping_run import Options

    data = setup[2]
    options = Options(
        data=tmp_path, preset="tiny", out=tmp_path / "sweep", methods=("phys",), seeds=[0, 1],
        trials_per_object=None, steps=4, max_objects=None, hold_s=None, batch=None,
        resume=False, progress=False,
    )  # fmt: skip
    modes = ["ensemble", "open_loop"]
    folders = []

    def closed_loop(trained, folder):  # a stand-in for the validation scenes' outcomes
        folders.append(folder.name)
        clean = 0.25 * trained["config"].chunk
        low, high = clean - 0.1, clean + 0.1
        per_object = {"a": clean, "b": clean - 0.5, "c": clean + 0.5}
        return {
            "n": 8,
            "clean": clean,
            "clean_low": low,
            "clean_high": high,
            "per_object": per_object,
        }

    result = policy_sweep.sweep(
        options, "chunk", ["2", "4"], modes, data, data, "fp", print, closed_loop
    )
    assert folders == ["chunk-2", "chunk-4"]  # each value's own trained policy, in its folder
    assert result["closed_loop_choice"]["value"] == 4 and result["rows"][1]["closed_loop"]["n"] == 8
    paired = result["rows"][0]["closed_loop"]["choice_minus_this"]  # chunk 4's scenes minus 2's
    assert (paired["mean"], paired["objects"], paired["favours_first"]) == (0.5, 3, 3)
    assert "choice_minus_this" not in result["rows"][1]["closed_loop"]
    assert [r["value"] for r in result["rows"]] == [2, 4]
    for r in result["rows"]:
        assert set(r["scores"]) == set(modes) and all(len(s) == 2 for s in r["scores"].values())
        record = json.loads((tmp_path / "sweep" / f"chunk-{r['value']}" / "train.json").read_text())
        assert record["policy_config"]["chunk"] == r["value"]  # each value is what trained
    best = min((r["mean"][m], r["value"], m) for r in result["rows"] for m in modes)
    assert (result["choice"]["value"], result["choice"]["mode"]) == best[1:]
    table = policy_sweep.table_markdown("chunk", result, modes)
    assert (
        "| 2 |" in table and "0.500 [0.400, 0.600] of 8 | +0.500 [+0.500, +0.500] over 3" in table
    )
    assert "Closed loop on validation scenes (highest clean success): chunk = 4" in table
    policy_sweep.plot("chunk", result, modes, tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 0
    with pytest.raises(ValueError, match="not a field"):
        policy_sweep.field_overrides("no_such_field", "1")
    with pytest.raises(ValueError, match="not a numeric field"):
        policy_sweep.field_overrides("method", "act")
    assert policy_sweep.field_overrides("kl_weight", "3")[0] == {"kl_weight": 3.0}
    assert policy_sweep.field_overrides("sigma_all", "0.5")[1] == dict.fromkeys(
        policy_sweep.SIGMA_FIELDS, 0.5
    )


def test_validation_scenes_are_other_trials_than_the_reported_ones():
    import jax

    from experiments import grasping_run

    ids = ["a", "b", "c"]
    plan, test_keys = grasping_run.trial_plan(ids, 2)
    plan_v, val_keys = grasping_run.trial_plan(ids, 2, grasping_run.VAL_SCENES_SEED)
    assert plan_v == plan
    data = lambda keys: {tuple(jax.random.key_data(k).tolist()) for k in keys}
    assert not data(test_keys) & data(val_keys) and len(data(val_keys)) == len(plan)
    again = grasping_run.trial_plan(ids, 2, grasping_run.VAL_SCENES_SEED)[1]
    assert data(again) == data(val_keys)


def test_closed_loop_rates_grasp_the_id_objects_on_validation_scenes(monkeypatch, tmp_path):
    from types import SimpleNamespace

    from experiments import grasping_run, policy_sweep

    objects = SimpleNamespace(object_id=["cup", "ood_cup", "box"], is_ood=lambda o: "ood" in o)
    episodes = SimpleNamespace(objects=objects, length=np.array([90, 120]))
    calls = []

    def evaluate(opts, method, condition, trained, eps, specs, ids, hold_s, log):
        calls.append((opts.out, opts.eval_seed, opts.trials_per_object, method, condition, ids))
        # cup: clean, over-force; box: clean, clean, failure (codes 0, 1, 2)
        return {"batches": [{"seed": 0, "object_id": ["cup", "cup", "box", "box", "box"],
                             "outcome": [0, 1, 0, 0, 2]}]}  # fmt: skip

    monkeypatch.setattr(grasping_run, "object_specs", lambda eps: {})
    monkeypatch.setattr(grasping_run, "evaluate", evaluate)
    options = grasping_run.Options(
        data=tmp_path, preset="tiny", out=tmp_path / "sweep", methods=("phys",), seeds=[0],
        trials_per_object=None, steps=4, max_objects=None, hold_s=None, batch=None,
        resume=False, progress=False,
    )  # fmt: skip
    rates = policy_sweep.closed_loop_rates(options, episodes, 3, print)
    got = rates({"config": None}, tmp_path / "sweep" / "chunk-10")
    assert calls == [
        (tmp_path / "sweep", grasping_run.VAL_SCENES_SEED, 3, "chunk-10", "gt", ["cup", "box"])
    ]
    # Wilson 95 % interval of 3 clean of 5 by hand: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2))
    # / (1 + z^2/n)
    z, n, p = 1.959963984540054, 5, 0.6
    centre, half = p + z * z / (2 * n), z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    want_low, want_high = (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)
    assert (got["n"], got["clean"], got["over_force"], got["failure"]) == (5, 0.6, 0.2, 0.2)
    np.testing.assert_allclose([got["clean_low"], got["clean_high"]], [want_low, want_high])
    assert got["per_object"] == {"box": 2 / 3, "cup": 0.5}
