"""The predictor in the closed loop (the paper's deployment loop, Fig. 4C): a tiny untrained
predictor streams the rendered wrist frames and tactile maps of two short robot trials, and its
voted classes are what a tiny untrained policy is told. The belief the controller received is
checked against the same stream run offline over the frames the loop fed it."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.batch_spec import random_batch, required_input_keys
from vitacphys_jax.config import model_preset
from vitacphys_jax.deploy import predictor_stream as ps
from vitacphys_jax.inference import make_predict
from vitacphys_jax.normalization import StiffnessNormalizer
from vitacphys_jax.policy import closed_loop, controller, objective
from vitacphys_jax.policy.config import policy_preset, policy_train_preset
from vitacphys_jax.predictor import ViTacPhys
from vitacphys_jax.sim import robot_objects

EDGES = tuple(float(x) for x in np.geomspace(0.2, 5.0, 9))
B = 2


@dataclasses.dataclass(frozen=True)
class Recording:
    """A perception that also traces what it was fed (the frames for the offline replay)."""

    inner: closed_loop.PredictorPerception
    needs_rgb = True

    def __call__(self, variables, state, obs):
        state, belief, info = self.inner(variables, state, obs)
        fed = {"rgb": obs["rgb"], "tactile": obs["tactile"], "timestamp": obs["timestamp"]}
        return state, belief, {**info, **fed}


def tiny_predictor():
    cfg = model_preset("tiny")
    batch = random_batch(0, cfg, 1)
    # Initialised in one compiled program: op by op, the initialisers' hundreds of small
    # programs cost about as much compile time as the loop itself.
    init = jax.jit(ViTacPhys(cfg).init)
    v = init(jax.random.key(0), {k: batch[k] for k in required_input_keys(cfg)})
    variables = {
        "params": v["params"],
        "batch_stats": v["batch_stats"],
        "normalizer": StiffnessNormalizer(jnp.float32(0.0), jnp.float32(1.0)),
    }
    return make_predict(cfg), variables, cfg


def tiny_policy():
    cfg = policy_preset("tiny")
    example = {
        "rgb": jnp.zeros((1, 90, 160, 3), jnp.uint8),
        "proprio": jnp.zeros((1, 6)),
        "props": jnp.zeros((1, 4), jnp.int32),
    }
    st = jax.jit(objective.create_state, static_argnums=(1, 2))(
        jax.random.key(1), cfg, policy_train_preset("tiny"), example
    )
    ones = jnp.ones(6)
    # Actions near 0 rad (a small spread around it): that pose already pinches the test objects,
    # so the pads press and the stream has contact frames to vote on.
    norm = objective.Normaliser(jnp.zeros(6), ones, jnp.zeros(6), 0.05 * ones)
    variables = {"params": st.params, "batch_stats": st.batch_stats, "normaliser": norm}
    return controller.ControllerConfig(cfg), variables


@pytest.mark.mjx
def test_the_controller_is_told_the_streams_voted_classes():
    predict, p_vars, model_cfg = tiny_predictor()
    stream = ps.StreamConfig(stiffness_edges=EDGES)
    perception = Recording(closed_loop.PredictorPerception(predict, stream))
    ccfg, a_vars = tiny_policy()
    loop = closed_loop.LoopConfig(hold_s=0.2)
    specs = robot_objects.robot_objects(0)[:B]
    text = np.zeros((B, 257, model_cfg.text_dim), np.float16)
    mask = np.zeros((B, 257), bool)
    states = perception.inner.init(text, mask)
    out = closed_loop.simulate(
        loop,
        controller.PolicyAct(ccfg),
        controller.init(ccfg),
        a_vars,
        specs,
        np.full((B, 3), 9),  # a constant belief: ignored once a perception is given
        jax.random.split(jax.random.key(3), B),
        perceive=perception,
        perception_states=states,
        perception_variables=p_vars,
    )
    n = loop.n_frames
    frames, summary = out["frames"], out["summary"]
    assert frames["belief"].shape == (B, n, 3) and frames["belief"].dtype == np.int32
    assert frames["perception/rgb"].shape == (B, n, 90, 160, 3)
    assert summary["outcome"].shape == (B,)
    for k in ("voted_mass_class", "voted_stiffness_bin", "voted_friction_class", "n_votes"):
        assert summary[f"perception/{k}"].shape == (B,)
        np.testing.assert_array_equal(summary[f"perception/{k}"], frames[f"perception/{k}"][:, -1])
    want_s = np.tile(np.arange(n) / 30.0, (B, 1))
    np.testing.assert_allclose(frames["perception/timestamp"], want_s, rtol=1e-6)
    # Both trials touch: the stream votes, and its detector agrees with the controller's.
    assert np.all(summary["perception/n_votes"] > 0)
    np.testing.assert_array_equal(frames["perception/in_contact"], frames["in_contact"])
    # What the controller was given on each frame is what the stream voted on that frame.
    names = ("voted_mass_class", "voted_stiffness_bin", "voted_friction_class")
    in_loop = np.stack([frames[f"perception/{k}"] for k in names], -1)
    np.testing.assert_array_equal(frames["belief"], in_loop)

    # The same stream, offline and vmapped over the trials, on the frames the loop fed it.
    step = ps.make_step(predict, stream, vmapped=True)
    state = perception.inner.init(text, mask)
    voted = []
    for t in range(n):
        frame = ps.Frame(
            *(frames[f"perception/{k}"][:, t] for k in ("rgb", "tactile", "timestamp"))
        )
        state, o = step(p_vars, state, frame)
        voted.append(
            np.stack([o.voted_mass_class, o.voted_stiffness_bin, o.voted_friction_class], -1)
        )
    np.testing.assert_array_equal(frames["belief"], np.stack(voted, 1))
    assert np.all(frames["belief"][:, 0] == 0)  # no votes before contact: argmax of none


def test_report_pairs_gt_with_predicted_properties_and_scores_the_votes():
    """The grasping report's "pred" parts on hand-made trials (no simulation)."""
    from types import SimpleNamespace

    from experiments import grasping_report as gr

    ids = ("a", "b")
    episodes = SimpleNamespace(
        objects=SimpleNamespace(props=np.array([[0, 5, 1], [2, 9, 0]]), index=ids.index)
    )
    base = {"object_id": np.array(["a", "a", "b", "b"]), "ood": np.array([0, 0, 1, 1], bool)}
    trials = {
        ("phys", "gt"): {**base, "outcome": np.array([0, 0, 0, 2])},
        ("phys", "pred"): {
            **base,
            "outcome": np.array([0, 2, 2, 2]),
            "pred_mass_class": np.array([0, 1, 2, 2]),
            "pred_stiffness_bin": np.array([5, 6, 7, 0]),
            "pred_friction_class": np.array([1, 1, 0, 0]),
            "pred_n_votes": np.array([3, 3, 3, 0]),  # the last trial never voted
        },
    }
    by_split = {
        k: {s: gr._subset(t, gr._split(t["ood"]) == s) for s in gr.SPLITS}
        for k, t in trials.items()
    }
    findings = [f for f in gr.evaluate_findings(by_split, []) if "predicted" in f["claim"]]
    assert [f["numbers"]["mean"] for f in findings] == [0.5, 0.5]  # a: 1 - 1/2, b: 1/2 - 0
    assert all(f["verdict"] == "unclear" for f in findings)  # one object: no interval
    rows = {r["split"]: r for r in gr.predictor_accuracy(episodes, trials)}
    assert (rows["all"]["n"], rows["all"]["n_voted"], rows["OOD"]["n_voted"]) == (4, 3, 1)
    np.testing.assert_allclose([rows["all"][k] for k in ("mass_acc", "friction_acc")], [2 / 3, 1.0])
    np.testing.assert_allclose(
        [rows["all"][k] for k in ("stiffness_bin_exact", "stiffness_bin_within_one")],
        [1 / 3, 2 / 3],
    )
    assert rows["ID"]["mass_acc"] == 0.5 and rows["OOD"]["stiffness_bin_within_one"] == 0.0
    md = gr.markdown(
        {
            "config": {
                "preset": "tiny",
                "n_train": 1,
                "n_objects": 2,
                "trials_per_object": 2,
                "seeds": [0],
            },
            "outcomes": [],
            "table6": [],
            "findings": findings,
            "predictor_in_loop": list(rows.values()),
        }
    )
    assert "| all | 4 | 3 | 0.667 | 1.000 | 0.333 | 0.667 |" in md
    # Without "pred" trials the finding stays "not run" and no accuracy is reported.
    del by_split[("phys", "pred")], trials[("phys", "pred")]
    (left,) = [f for f in gr.evaluate_findings(by_split, []) if "predicted" in f["claim"]]
    assert left["verdict"].startswith("not run") and gr.predictor_accuracy(episodes, trials) == []
