"""Fingertip pressure maps from the solver's contact forces (thumb, index, middle; 60 x 40 each).

A pad's map has the solver's total normal force on that pad and the shape of the object under
it. The shape comes from an SDF footprint: the object's signed distance is evaluated at every
taxel centre on the pad face, and taxels within `reach` of the surface (or inside it) are loaded
in proportion to `(reach - sdf) ** gamma`. The reach grows with force, as a silicone skin
conforms further under load, so patches widen with force and follow the object's shape: a flat
face gives a filled rectangle, a sphere a disc, a cylinder a stripe along its axis.

Scale is set by the sensor's calibration, the paper's F = a S + b with S the mean active-taxel
reading / 255: the loaded taxels are scaled so that their mean reading is 255 (F - b) / a, so a
map's calibrated reading recovers the pad's normal force (below `b`, the dead band, a pad reads
zero). Then a fixed per-taxel gain pattern, temporal noise, 8-bit rounding and saturation.

Rows run along the pad from its proximal edge (row 0) to the fingertip (row 59); columns across
its width. The three maps are stacked on the row axis to (180, 40).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from vitacphys_jax.sim import hand as hand_lib
from vitacphys_jax.sim.world import WorldIndex


@dataclasses.dataclass(frozen=True)
class TactileConfig:
    """Sensor model. The calibration (a, b) differs per pad, as for real sensors.

    Attributes:
      calib_a: newtons per unit S (thumb, index, middle). calib_b: dead band in newtons.
      reach_m: skin conformity at zero force; reach_per_n: its growth per newton.
      gamma: pressure profile exponent. noise_counts: temporal noise (8-bit counts, std) on
      loaded taxels. gain_sigma: fixed-pattern gain spread. pattern_seed: seed of that pattern.
    """

    calib_a: tuple[float, float, float] = (62.0, 58.0, 60.0)
    calib_b: tuple[float, float, float] = (0.040, 0.055, 0.045)
    reach_m: float = 1.5e-4
    reach_per_n: float = 2.0e-5
    gamma: float = 0.8
    noise_counts: float = 0.8
    gain_sigma: float = 0.04
    pattern_seed: int = 2718

    def __post_init__(self):
        if len(self.calib_a) != 3 or len(self.calib_b) != 3:
            raise ValueError(
                f"TactileConfig: calib_a/calib_b need 3 pads, got {self.calib_a}, {self.calib_b}"
            )
        if min(self.calib_a) <= 0:
            raise ValueError(f"TactileConfig: calib_a={self.calib_a} must be > 0")
        if min(self.calib_b) < 0:
            raise ValueError(f"TactileConfig: calib_b={self.calib_b} must be >= 0")
        if self.reach_m <= 0 or self.reach_per_n < 0:
            raise ValueError(
                f"TactileConfig: reach_m={self.reach_m}, reach_per_n={self.reach_per_n}"
            )
        if self.gamma <= 0:
            raise ValueError(f"TactileConfig: gamma={self.gamma} must be > 0")
        if self.noise_counts < 0 or self.gain_sigma < 0:
            raise ValueError("TactileConfig: noise_counts and gain_sigma must be >= 0")


def taxel_grid() -> np.ndarray:
    """Taxel centres on the sensing skin, in the frame of the pad's dome, `(60, 40, 3)` metres.

    The 30 x 20 mm array (0.5 mm pitch) is wrapped on the dome the solver collides (radius
    `hand.PAD_DOME_RADIUS`, centre at the origin, crown on +x), as a flexible array on a
    fingertip follows its curvature.
    """
    _, ty, tz = hand_lib.PAD_HALF
    rows, cols = hand_lib.PAD_ROWS, hand_lib.PAD_COLS
    z_R = tz - (np.arange(rows) + 0.5) * (2 * tz / rows)
    y_C = -ty + (np.arange(cols) + 0.5) * (2 * ty / cols)
    grid_RC3 = np.zeros((rows, cols, 3))
    grid_RC3[..., 1] = y_C[None, :]
    grid_RC3[..., 2] = z_R[:, None]
    r = hand_lib.PAD_DOME_RADIUS
    grid_RC3[..., 0] = np.sqrt(r**2 - grid_RC3[..., 1] ** 2 - grid_RC3[..., 2] ** 2)
    return grid_RC3


def gain_pattern(cfg: TactileConfig) -> np.ndarray:
    """Fixed per-taxel gains of the three pads, `(3, 60, 40)`, mean about 1."""
    rng = np.random.default_rng(cfg.pattern_seed)
    return 1.0 + cfg.gain_sigma * rng.standard_normal((3, hand_lib.PAD_ROWS, hand_lib.PAD_COLS))


def contact_forces_world(mx: mjx.Model, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Every contact slot's force in world coordinates and its normal.

    Pyramidal cone: the normal force is the sum of the 2(condim-1) pyramid rows; tangential
    components are (r0 - r1) mu1 and (r2 - r3) mu2 along the contact frame's tangents (rows
    beyond those, for condim 4, carry torsion). Returns (force_C3, normal_C3); inactive slots
    have zero force.
    """
    c = d._impl.contact
    adr_C = c.efc_address
    n_rows_C = 2 * (np.asarray(c.dim) - 1)  # static per slot
    width = int(n_rows_C.max())
    valid_CR = jnp.asarray(np.arange(width)[None, :] < n_rows_C[:, None])
    rows_CR = jnp.maximum(adr_C, 0)[:, None] + jnp.arange(width)[None, :]
    r_CR = jnp.where(
        valid_CR, d._impl.efc_force[jnp.minimum(rows_CR, d._impl.efc_force.shape[0] - 1)], 0.0
    )
    active_C = (adr_C >= 0) & (c.dist < 0)
    fn_C = jnp.sum(r_CR, axis=1)
    t1_C = (r_CR[:, 0] - r_CR[:, 1]) * c.friction[:, 0]
    t2_C = (r_CR[:, 2] - r_CR[:, 3]) * c.friction[:, 1]
    frame_C33 = c.frame
    force_C3 = (
        fn_C[:, None] * frame_C33[:, 0]
        + t1_C[:, None] * frame_C33[:, 1]
        + t2_C[:, None] * frame_C33[:, 2]
    )
    force_C3 = jnp.where(active_C[:, None], force_C3, 0.0)
    return force_C3, frame_C33[:, 0]


def pad_forces(mx: mjx.Model, d: mjx.Data, ix: WorldIndex) -> tuple[jax.Array, jax.Array]:
    """Normal and tangential (load) force magnitude on each pad, `(3,)` and `(3,)` newtons."""
    force_C3, _ = contact_forces_world(mx, d)
    geom_C2 = d._impl.contact.geom
    normals, tangents = [], []
    for p, pad in enumerate(ix.pad_geoms):
        on_C = (geom_C2[:, 0] == pad) | (geom_C2[:, 1] == pad)
        total_3 = jnp.sum(jnp.where(on_C[:, None], force_C3, 0.0), axis=0)
        n_3 = d.geom_xmat[pad][:, 0]  # pad face normal (pad x axis)
        fn = jnp.abs(jnp.dot(total_3, n_3))
        ft = jnp.linalg.norm(total_3 - jnp.dot(total_3, n_3) * n_3)
        normals.append(fn)
        tangents.append(ft)
    return jnp.stack(normals), jnp.stack(tangents)


def _sdf_box(p_N3, half_3):
    q_N3 = jnp.abs(p_N3) - half_3[None, :]
    outside = jnp.linalg.norm(jnp.maximum(q_N3, 0.0), axis=-1)
    inside = jnp.minimum(jnp.max(q_N3, axis=-1), 0.0)
    return outside + inside


def _sdf_capsule(p_N3, radius, half_len):
    z_N = jnp.clip(p_N3[:, 2], -half_len, half_len)
    seg_N3 = p_N3 - jnp.stack([jnp.zeros_like(z_N), jnp.zeros_like(z_N), z_N], axis=-1)
    return jnp.linalg.norm(seg_N3, axis=-1) - radius


def footprint_sdf(mx: mjx.Model, d: mjx.Data, ix: WorldIndex) -> jax.Array:
    """Signed distance from every taxel centre to the object surface facing it, `(3, 60, 40)` m.

    Each pad sees the jaw it can touch (thumb: jaw A; index, middle: jaw B), as the union of that
    jaw's box and capsule (the unused one is a speck at the centre and never the nearest).
    """
    grid_N3 = jnp.asarray(taxel_grid().reshape(-1, 3))
    out = []
    for pad, (gbox, gcap) in zip(ix.pad_geoms, ix.jaw_geoms):
        world_N3 = d.geom_xpos[pad][None, :] + grid_N3 @ d.geom_xmat[pad].T
        box_N3 = (world_N3 - d.geom_xpos[gbox][None, :]) @ d.geom_xmat[gbox]
        cap_N3 = (world_N3 - d.geom_xpos[gcap][None, :]) @ d.geom_xmat[gcap]
        sdf_N = jnp.minimum(
            _sdf_box(box_N3, mx.geom_size[gbox]),
            _sdf_capsule(cap_N3, mx.geom_size[gcap][0], mx.geom_size[gcap][1]),
        )
        out.append(sdf_N.reshape(hand_lib.PAD_ROWS, hand_lib.PAD_COLS))
    return jnp.stack(out)


def pressure_maps(
    key: jax.Array, normal_force_3: jax.Array, sdf_3RC: jax.Array, cfg: TactileConfig
) -> jax.Array:
    """8-bit maps of the three pads, `(3, 60, 40)` uint8.

    Args:
      key: noise key. normal_force_3: `(3,)` N per pad. sdf_3RC: `(3, 60, 40)` from
        `footprint_sdf` (or any footprint, e.g. a calibration indenter).
    """
    a_3 = jnp.asarray(cfg.calib_a)
    b_3 = jnp.asarray(cfg.calib_b)
    reach_3 = cfg.reach_m + cfg.reach_per_n * normal_force_3
    load_3RC = jnp.maximum(reach_3[:, None, None] - sdf_3RC, 0.0) ** cfg.gamma
    loaded_3RC = load_3RC > 0
    n_loaded_3 = jnp.maximum(jnp.sum(loaded_3RC, axis=(1, 2)), 1)
    mean_load_3 = jnp.sum(load_3RC, axis=(1, 2)) / n_loaded_3
    s_target_3 = jnp.maximum(normal_force_3 - b_3, 0.0) / a_3
    scale_3 = 255.0 * s_target_3 / jnp.maximum(mean_load_3, 1e-12)
    counts_3RC = scale_3[:, None, None] * load_3RC * jnp.asarray(gain_pattern(cfg))
    noise_3RC = cfg.noise_counts * jax.random.normal(key, counts_3RC.shape)
    counts_3RC = jnp.where(
        loaded_3RC & (s_target_3[:, None, None] > 0), counts_3RC + noise_3RC, 0.0
    )
    return jnp.clip(jnp.round(counts_3RC), 0, 255).astype(jnp.uint8)


def stack_pads(maps_3RC: jax.Array) -> jax.Array:
    """(3, 60, 40) -> (180, 40): thumb, index, middle along rows."""
    return maps_3RC.reshape(3 * hand_lib.PAD_ROWS, hand_lib.PAD_COLS)


def indenter_sdf(radius_m: float, depth_m: float) -> np.ndarray:
    """Footprint of a flat round indenter of `radius_m` pressed `depth_m` into the pad centre,
    `(3, 60, 40)` (the same on every pad): used for the simulated known-load calibration."""
    grid_RC3 = taxel_grid()
    r_RC = np.hypot(grid_RC3[..., 1], grid_RC3[..., 2])
    sdf_RC = np.where(r_RC <= radius_m, -depth_m, 1.0)
    return np.broadcast_to(sdf_RC, (3, *sdf_RC.shape)).copy()
