"""The friction rig: a silicone-coated plane that tilts until the object slides.

The lab measures each object on a sample of its surface material: a flat 100 g coupon with the
object's friction against pad silicone (round objects would roll rather than slide; Coulomb
friction does not depend on the normal load, and a fixed sample mass keeps the soft-contact
solver well conditioned for 10 g and 1 kg objects alike). The plane tilts at a
steady rate; tilting is simulated by turning gravity, which for a free body on an infinite plane
is the same experiment. The tilt axis is chosen so that the downhill direction is a pyramid axis
of the contact (MJX builds plane contact frames with tangents along y and x), where the
pyramidal cone's capacity is exactly mu N.

The critical angle is read when the coupon breaks away: its speed down the slope exceeds
`slide_speed_m_s` and stays above it.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

RIG_TIMESTEP = 0.004  # s
# Soft contacts creep under a tangential load below the friction limit (a solver artefact, not
# static friction); on the rig it would read as early sliding, most for slippery-looking high-mu
# contacts. A stiffer frictional impedance than the grasp world's keeps creep well below the
# sliding threshold.
RIG_IMPRATIO = 10.0
COUPON_HALF = (0.02, 0.02, 0.008)  # m
COUPON_MASS = 0.1  # kg


@dataclasses.dataclass(frozen=True)
class TiltConfig:
    """duration_s: simulated time per trial; record_every: physics steps per recorded sample;
    slide_speed_m_s: speed down the slope that counts as sliding; persist: samples it must last."""

    duration_s: float = 9.5
    record_every: int = 5
    slide_speed_m_s: float = 0.005
    persist: int = 4

    def __post_init__(self):
        if not 1.0 <= self.duration_s <= 60.0:
            raise ValueError(f"TiltConfig: duration_s={self.duration_s} not in [1, 60]")
        if self.record_every < 1:
            raise ValueError(f"TiltConfig: record_every={self.record_every} must be >= 1")
        if self.persist < 1:
            raise ValueError(f"TiltConfig: persist={self.persist} must be >= 1")
        if self.slide_speed_m_s <= 0:
            raise ValueError(f"TiltConfig: slide_speed_m_s={self.slide_speed_m_s} must be > 0")


def rig_xml() -> str:
    hx, hy, hz = COUPON_HALF
    ixx = COUPON_MASS * (hy**2 + hz**2) / 3
    iyy = COUPON_MASS * (hx**2 + hz**2) / 3
    izz = COUPON_MASS * (hx**2 + hy**2) / 3
    return f"""
<mujoco model="vitacphys_tilt_rig">
  <option timestep="{RIG_TIMESTEP}" integrator="implicitfast" solver="Newton" cone="pyramidal"
          iterations="8" ls_iterations="8" impratio="{RIG_IMPRATIO:g}">
    <flag eulerdamp="disable"/>
  </option>
  <asset><material name="plain" rgba="1 1 1 1"/></asset>
  <worldbody>
    <geom name="silicone" type="plane" size="1 1 0.01" friction="0.1 0.005 0.0001" condim="3"/>
    <body name="coupon" pos="0 0 {hz}">
      <freejoint name="coupon_free"/>
      <inertial pos="0 0 0" mass="{COUPON_MASS}" diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>
      <geom name="coupon" type="box" size="{hx} {hy} {hz}" friction="0.5 0.005 0.0001" condim="3"
            solref="0.01 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@functools.cache
def rig_model() -> tuple[mujoco.MjModel, mjx.Model]:
    m = mujoco.MjModel.from_xml_string(rig_xml())
    return m, mjx.put_model(m)


def _trial(mx: mjx.Model, friction, rate_rad_s, n_steps: int, record_every: int):
    """Angle and downhill speed every `record_every` steps, `(n_steps // record_every,)` each."""
    mx = mx.replace(geom_friction=mx.geom_friction.at[1, 0].set(friction))
    d = mjx.make_data(mx)
    g = jnp.linalg.norm(mx.opt.gravity)

    def block(d, k):
        def step(d, j):
            t = (k * record_every + j) * RIG_TIMESTEP
            theta = rate_rad_s * t
            # Plane tilted about x: downhill is +y, a contact-frame tangent.
            gravity = g * jnp.array([0.0, jnp.sin(theta), -jnp.cos(theta)])
            m_t = mx.replace(opt=mx.opt.replace(gravity=gravity))
            return mjx.step(m_t, d), None

        d, _ = jax.lax.scan(step, d, jnp.arange(record_every))
        theta = rate_rad_s * (k + 1) * record_every * RIG_TIMESTEP
        return d, (theta, d.qvel[1])

    _, (theta_S, speed_S) = jax.lax.scan(block, d, jnp.arange(n_steps // record_every))
    return theta_S, speed_S


@functools.cache
def _compiled(n_steps: int, record_every: int):
    _, mx = rig_model()

    @jax.jit
    def run(friction_B, rate_B):
        return jax.vmap(lambda f, r: _trial(mx, f, r, n_steps, record_every))(friction_B, rate_B)

    return run


def critical_angles(friction, rate_rad_s, config: TiltConfig = TiltConfig()) -> np.ndarray:
    """Simulated critical sliding angles (rad), `(B,)`; NaN if the coupon did not slide in time.

    Args: `(B,)` friction coefficients of the coupons' contact with the silicone, and tilt rates
      (rad/s).
    """
    fric_B = jnp.asarray(np.asarray(friction, np.float32))
    rate_B = jnp.asarray(np.asarray(rate_rad_s, np.float32))
    if fric_B.shape != rate_B.shape or fric_B.ndim != 1:
        raise ValueError(
            f"friction and rate must be (B,) alike, got {fric_B.shape} and {rate_B.shape}"
        )
    n_steps = round(config.duration_s / RIG_TIMESTEP)
    n_steps -= n_steps % config.record_every
    theta_BS, speed_BS = _compiled(n_steps, config.record_every)(fric_B, rate_B)
    theta_BS, speed_BS = np.asarray(theta_BS), np.asarray(speed_BS)
    # Sliding must persist (contact chatter gives single-sample spikes): the first sample from
    # which the speed stays above the threshold for `config.persist` samples.
    fast = speed_BS > config.slide_speed_m_s
    sliding = np.ones_like(fast)
    for k in range(config.persist):
        sliding[:, : fast.shape[1] - k] &= fast[:, k:]
        sliding[:, fast.shape[1] - k :] = False
    first = np.argmax(sliding, axis=1)
    angle = theta_BS[np.arange(len(first)), first]
    return np.where(sliding.any(axis=1), angle, np.nan)
