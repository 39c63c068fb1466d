"""The property token's indices t_phys = [c, mass, stiffness bin, friction] (paper: `tex:361`).

Indices are 0-based: mass and friction classes 0..2 (the paper's 1..3), stiffness bins 0..9
(`ontology.Ontology.stiffness_bin`). Before contact (c = 0) the paper sets the property inputs
"to zero"; since stiffness bin 0 (and class 0) is a real value, the three entries then hold a
dedicated "unknown" index, one past the last real one: UNKNOWN = (3, 10, 3). How the network reads
them is `PolicyConfig.unknown_encoding`: "token" gives the unknown index its own embedding; "zero"
(the paper's literal reading) multiplies the property embeddings by c, so what the unknown index
holds does not matter there.

Training noise (`tex:549`: "noise is added to its ground-truth physical-property index inputs
before embedding"): y~ = clip(round(y + eps), 0, n - 1), eps ~ N(0, sigma^2), drawn independently
per property and per sampled frame (every training sample gets fresh noise; the paper gives neither
sigma nor the granularity). Rounding moves an index by one with probability about
2 * Phi(-0.5 / sigma) (sigma 0.5: 32%, sigma 1: 62% for the stiffness bin at least one step), a
rough stand-in for the predictor's voted errors, which are mostly to a neighbouring class or bin.
The noise is applied to the ground truth before the contact gate, so unknown stays unknown.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vitacphys_jax.ontology import N_CLASSES, N_STIFFNESS_BINS

NUM_MASS = N_CLASSES
NUM_STIFFNESS = N_STIFFNESS_BINS
NUM_FRICTION = N_CLASSES
# The "unknown" index of each property (one past its last real index).
UNKNOWN = (NUM_MASS, NUM_STIFFNESS, NUM_FRICTION)
# Embedding-table sizes with unknown_encoding="token" (with "zero": the first three numbers).
TABLE_SIZES = (NUM_MASS + 1, NUM_STIFFNESS + 1, NUM_FRICTION + 1)


def indices(
    contact_B: jax.Array, mass_B: jax.Array, stiff_bin_B: jax.Array, fric_B: jax.Array
) -> jax.Array:
    """The token's indices (B, 4) int32: [contact 0/1, mass, stiffness bin, friction].

    contact_B (B,) bool; mass_B, stiff_bin_B, fric_B (B,) int (0-based, in range). Where contact
    is False the three property entries are UNKNOWN = (3, 10, 3) whatever the inputs.
    """
    contact_B = jnp.asarray(contact_B, bool)
    props = [
        jnp.where(contact_B, jnp.asarray(v, jnp.int32), jnp.int32(unknown))
        for v, unknown in zip((mass_B, stiff_bin_B, fric_B), UNKNOWN)
    ]
    return jnp.stack([contact_B.astype(jnp.int32), *props], axis=-1)


def perturb(
    key: jax.Array,
    mass_B: jax.Array,
    bin_B: jax.Array,
    fric_B: jax.Array,
    sigmas: tuple[float, float, float],
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Noisy indices (mass, stiffness bin, friction), each (B,) int32.

    y~ = clip(round(y + eps), 0, n - 1), eps ~ N(0, sigma^2) per element, with one key per
    property (split from `key`); sigmas = (sigma_mass, sigma_stiffness, sigma_friction) in index
    units (sigma 0: the identity).
    """
    keys = jax.random.split(key, 3)
    out = []
    for k, y_B, sigma, n in zip(keys, (mass_B, bin_B, fric_B), sigmas, UNKNOWN):
        y_B = jnp.asarray(y_B, jnp.int32)
        eps_B = sigma * jax.random.normal(k, y_B.shape, jnp.float32)
        noisy_B = jnp.round(y_B.astype(jnp.float32) + eps_B).astype(jnp.int32)
        out.append(jnp.clip(noisy_B, 0, n - 1))
    return out[0], out[1], out[2]
