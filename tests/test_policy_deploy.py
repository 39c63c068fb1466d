"""The policy's streaming controller against the training batch, the demonstration split, the
training sampler and the grasping report's statistics (no physics)."""

import numpy as np
import pytest
import scipy.stats

jax = pytest.importorskip("jax")
import jax.numpy as jnp

from data_pipeline.policy_data import ObjectLabels, PolicyEpisodes, split_demonstrations
from experiments import grasping_report
from vitacphys_jax import contact
from vitacphys_jax.policy import controller, objective, training
from vitacphys_jax.policy.config import policy_preset, policy_train_preset


def _tactile_sequence(rng, t=12, onset=5):
    """(t, 180, 40) uint8: faint noise, then the pads pressed from `onset` on."""
    seq = rng.integers(0, 3, (t, 180, 40)).astype(np.uint8)
    seq[onset:, 10:40, 10:30] = 120
    seq[onset:, 70:100, 10:30] = 110
    return seq


@pytest.mark.parametrize("method", ["phys", "vitacformer"])
def test_controller_builds_the_training_batch_and_detects_contact_like_the_labels(method):
    cfg = policy_preset("tiny", method=method)
    tc = policy_train_preset("tiny")
    rng = np.random.default_rng(0)
    t_len = 12
    tactile = _tactile_sequence(rng, t_len)
    onset = int(contact.detect_onset(jnp.asarray(tactile)))
    assert 0 < onset < t_len
    from vitacphys_jax.policy import tactile_summary

    feats = np.asarray(jax.vmap(tactile_summary.frame_features)(jnp.asarray(tactile)))
    data = objective.PolicyData(
        rgb=jnp.asarray(rng.integers(0, 256, (1, t_len, 90, 160, 3)), jnp.uint8),
        proprio=jnp.asarray(rng.normal(size=(1, t_len, 6)), jnp.float32),
        action=jnp.asarray(rng.normal(size=(1, t_len, 6)), jnp.float32),
        contact_index=jnp.array([onset], jnp.int32),
        props_gt=jnp.array([[2, 7, 1]], jnp.int32),
        length=jnp.array([t_len], jnp.int32),
        tactile_features=jnp.asarray(feats[None]),
    )
    mask = np.ones((1, t_len), bool)
    norm = objective.fit_normaliser(data.proprio, data.action, mask, data.tactile_features)
    ccfg = controller.ControllerConfig(cfg)
    state = controller.init(ccfg)
    for t in range(t_len):
        obs = {
            "rgb": data.rgb[0, t],
            "proprio": data.proprio[0, t],
            "tactile": jnp.asarray(tactile[t]),
        }
        onset_state, in_contact = contact.update(state.onset, obs["tactile"])
        feats_t = tactile_summary.frame_features(obs["tactile"])
        hist, window = tactile_summary.history_update(state.tactile, feats_t)
        got = controller.network_batch(norm, in_contact, obs, jnp.array([2, 7, 1]), window, cfg)
        want = objective.sample_batch(
            data, np.array([0]), np.array([t]), None, cfg, tc, norm, train=False
        )
        assert bool(in_contact) == (t >= onset)
        for key in got:
            np.testing.assert_allclose(got[key], want[key], rtol=1e-5, atol=1e-5, err_msg=key)
        state = state.replace(onset=onset_state, tactile=hist)


def test_controller_step_runs_a_tiny_policy_and_ensembles_its_chunks():
    cfg = policy_preset("tiny")
    tc = policy_train_preset("tiny")
    example = {
        "rgb": jnp.zeros((1, 90, 160, 3), jnp.uint8),
        "proprio": jnp.zeros((1, 6)),
        "props": jnp.zeros((1, 4), jnp.int32),
    }
    st = objective.create_state(jax.random.key(0), cfg, tc, example)
    ones = jnp.ones(6)
    norm = objective.Normaliser(jnp.zeros(6), ones, jnp.full(6, 0.5), 2 * ones)
    variables = {"params": st.params, "batch_stats": st.batch_stats, "normaliser": norm}
    ccfg = controller.ControllerConfig(cfg)
    act = jax.jit(controller.PolicyAct(ccfg))
    state = controller.init(ccfg)
    obs = {"rgb": example["rgb"][0], "proprio": jnp.zeros(6), "tactile": jnp.zeros((180, 40))}
    chunks, actions = [], []
    for _ in range(3):
        state, action, info = act(variables, state, obs, jnp.array([0, 0, 0]))
        chunks.append(np.asarray(info["chunk"]))
        actions.append(np.asarray(action))
    # The same observation every frame gives the same chunk; the ensembled action of frame j is
    # the exp(-0.01 i)-weighted mean of the chunks' predictions for that frame (i = 0 oldest).
    np.testing.assert_allclose(chunks[0], chunks[2], rtol=1e-5)
    w = np.exp(-0.01 * np.arange(3))
    want = (w[0] * chunks[0][2] + w[1] * chunks[1][1] + w[2] * chunks[2][0]) / w.sum()
    np.testing.assert_allclose(actions[2], want, rtol=1e-5, atol=1e-6)
    assert int(state.frame) == 3


def _episodes(n_demos, ood=("", "", "pair_a")):
    objs = ("a", "b", "c")
    object_id, outcome = [], []
    for o, n in zip(objs, n_demos):
        object_id += [o] * n
        outcome += ["clean"] * (n - 1) + ["failure"]
    labels = ObjectLabels(
        object_id=objs,
        mass_g=np.ones(3),
        stiffness=np.ones(3),
        friction=np.ones(3),
        props=np.zeros((3, 3), np.int32),
        ood_pair=ood,
    )
    n = len(object_id)
    return PolicyEpisodes(
        dataset_dir=None,
        episode_id=tuple(f"e{i}" for i in range(n)),
        object_id=tuple(object_id),
        outcome=tuple(outcome),
        length=np.full(n, 10),
        contact_index=np.full(n, 3),
        gbar_n=np.ones(n),
        objects=labels,
        ontology=None,
    )


def test_split_keeps_clean_id_demonstrations_only_and_one_per_object_for_training():
    eps = _episodes((3, 6, 4))
    train, val = split_demonstrations(eps, 0.4, seed=0)
    usable = np.flatnonzero(eps.clean & ~eps.ood)  # a: 2 clean, b: 5 clean; c is OOD
    assert sorted(np.concatenate([train, val]).tolist()) == usable.tolist()
    assert len(val) == round(0.4 * len(usable))
    ids = np.asarray(eps.object_id)
    for obj in ("a", "b"):
        assert np.any(ids[train] == obj)
    # One per object in turn: both objects give validation demonstrations.
    assert set(ids[val]) == {"a", "b"}
    again = split_demonstrations(eps, 0.4, seed=0)
    np.testing.assert_array_equal(again[1], val)
    with pytest.raises(ValueError, match="val_fraction"):
        split_demonstrations(eps, 1.0, seed=0)


def test_sampler_and_validation_frames():
    length = np.array([5, 1, 9])
    ep, t = training.sample_indices(length, (4000,), np.random.default_rng(0))
    assert np.all(t < length[ep]) and np.all(t >= 0)
    np.testing.assert_allclose(np.bincount(ep, minlength=3) / 4000, 1 / 3, atol=0.03)
    ep, t, w = training.validation_frames(length, stride=4, batch=4)
    want = [(0, 0), (0, 4), (1, 0), (2, 0), (2, 4), (2, 8)]
    got = [(int(e), int(s)) for e, s, x in zip(ep.ravel(), t.ravel(), w.ravel()) if x > 0]
    assert got == want and ep.shape == (2, 4) and w.sum() == len(want)


def test_paired_clean_difference_by_hand():
    ids = np.array(["a", "a", "b", "b", "c", "c"])
    a = {"object_id": ids, "outcome": np.array([0, 0, 0, 2, 2, 2])}
    b = {"object_id": ids, "outcome": np.array([0, 2, 2, 2, 2, 2])}
    d = grasping_report.paired_clean_difference(a, b)
    per_object = np.array([0.5, 0.5, 0.0])
    half = scipy.stats.norm.ppf(0.975) * per_object.std(ddof=1) / np.sqrt(3)
    assert d["mean"] == pytest.approx(per_object.mean())
    assert d["low"] == pytest.approx(per_object.mean() - half)
    assert d["n_objects"] == 3
    np.testing.assert_array_equal(
        grasping_report.stiffness_third(np.arange(10)), [0] * 4 + [1] * 3 + [2] * 3
    )


def test_token_control_pairs_trials_and_correlates_told_mass_with_force():
    ids = np.array(["a", "b", "c", "d"])
    props = {"a": [0, 0, 0], "b": [2, 0, 0], "c": [1, 0, 0], "d": [0, 0, 0]}
    gt = {"object_id": ids, "gbar_n": np.array([5.0, 20.0, 10.0, np.nan])}
    rev = {"object_id": ids, "gbar_n": np.array([9.0, 15.0, 11.0, 4.0])}
    c = grasping_report.token_control(gt, rev, props)
    d_force, d_mass = np.array([4.0, -5.0, 1.0]), np.array([2.0, -2.0, 0.0])  # d lacks a pair
    assert c["n_pairs"] == 3
    assert c["mean_abs_change_n"] == pytest.approx(np.abs(d_force).mean())
    assert c["r"] == pytest.approx(np.corrcoef(d_mass, d_force)[0, 1])
    with pytest.raises(ValueError, match="paired"):
        grasping_report.token_control(gt, {**rev, "object_id": ids[::-1]}, props)
