"""Per-trial draws of the environment's script and the demonstrator's plan are independent.

Two draws from one PRNG key are monotone functions of the same random bits (`uniform(k)` and
`normal(k)` included), so a reused key shows as a rank correlation of +-1 between the two
quantities it drives, whatever their ranges. Over many keys, every pair of quantities that comes
from its own draw must instead be about uncorrelated.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from vitacphys_jax.sim import demonstrator, env

N_KEYS = 1000
MAX_RHO = 0.3  # about 9.5 standard errors of an independent pair's Spearman rho at N_KEYS


@pytest.fixture(scope="module")
def lab():
    return env.Lab("human")


def _episode(protocol: int) -> env.Episode:
    return env.Episode(
        half=jnp.array([0.03, 0.03, 0.05]),
        mass=jnp.float32(0.2),
        friction=jnp.float32(0.6),
        stiffness=jnp.float32(5.0),
        crush_mm=jnp.float32(5.0),
        protocol=jnp.int32(protocol),
    )


def _keys(seed: int):
    return jax.random.split(jax.random.key(seed), N_KEYS)


def _most_correlated(columns: dict) -> tuple[float, str]:
    worst = (0.0, "")
    for (a, x), (b, y) in itertools.combinations(columns.items(), 2):
        rho = abs(stats.spearmanr(x, y).statistic)
        worst = max(worst, (rho, f"{a} ~ {b}"))
    return worst


def test_script_and_posture_draws_are_independent(lab):
    # The shaking protocol uses every draw (a lift and a shake). Offsets and the shake direction
    # are read in the wrist's frame (pinch axis ex, across it ey), where each is one draw.
    episode = _episode(env.SHAKING)
    sample = jax.jit(jax.vmap(lambda k: lab.sample_script(k, episode, jnp.zeros(3), 0.0)))
    script, posture = jax.tree_util.tree_map(np.asarray, sample(_keys(0)))
    c, s = np.cos(script.yaw), np.sin(script.yaw)
    ex = np.stack([c, s], axis=1)
    ey = np.stack([-s, c], axis=1)

    def along(v, e):
        return np.sum(v[:, :2] * e, axis=1)

    columns = {
        "approach offset along the pinch axis": along(script.start_offset, ex),
        "approach offset across it": along(script.start_offset, ey),
        "approach height": script.start_offset[:, 2],
        "grasp offset across the pinch axis": along(script.grasp_pos, ey),
        "grasp height": script.grasp_pos[:, 2],
        "yaw": script.yaw,
        "approach frames": script.approach_frames,
        "hold frames": script.hold_frames,
        "lift speed": script.lift_speed,
        "lift height": script.lift_height,
        "shake amplitude": script.shake_amp,
        "shake frequency": script.shake_cycles_per_frame,
        "shake direction": np.arctan2(along(script.shake_dir, ey), along(script.shake_dir, ex)),
        "thumb rotation": posture["thumb_rot"],
        "ring and little curl": posture["curl"],
    }
    for name, values in columns.items():
        assert np.ptp(values) > 0, name  # a constant column would hide any pairing
    rho, pair = _most_correlated(columns)
    assert rho < MAX_RHO, f"{pair}: |spearman rho| = {rho:.3f}"


def test_plan_draws_are_independent(lab):
    episode = _episode(env.SHAKING)
    script, _ = lab.sample_script(jax.random.key(1), episode, jnp.zeros(3), 0.0)
    plan = jax.jit(jax.vmap(lambda k: demonstrator.plan(k, lab, episode, script)))(_keys(2))
    plan = jax.tree_util.tree_map(np.asarray, plan)
    columns = {
        "friction estimate": plan.mu_est,
        "safety margin": plan.safety,
        "closing start": plan.t_close,
        "fast closing speed": plan.v_fast,
        "slow closing speed": plan.v_slow,
        "slow-down angle (width estimate)": plan.theta_slow[:, 0],
        "force gain (stiffness estimate)": plan.gain_n_per_rad[:, 0],
        "force ramp": plan.ramp_frames,
    }
    for name, values in columns.items():
        assert np.ptp(values) > 0, name
    rho, pair = _most_correlated(columns)
    assert rho < MAX_RHO, f"{pair}: |spearman rho| = {rho:.3f}"
