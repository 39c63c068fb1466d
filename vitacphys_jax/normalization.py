"""Stiffness log-standardisation: z = (log k - mu) / sigma.

mu and sigma are fitted on the training objects only, one value per object (not per window, so an
object with many windows weighs no more than one with few). Each seed has its own split, so each
seed carries its own normaliser in its train state. Predictions are inverted to N/mm before metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# Below this spread (e.g. a single training object) sigma falls back to 1: z is then only centred.
_MIN_SIGMA = 1e-6


class StiffnessNormalizer(NamedTuple):
    """mu and sigma of log(stiffness in N/mm); float32 scalars (or (S,) with a seed axis)."""

    mu: jax.Array
    sigma: jax.Array


def fit_stiffness_normalizer(
    stiffness: np.ndarray, object_ids: np.ndarray | None = None
) -> StiffnessNormalizer:
    """Fit mu, sigma (population std, ddof=0) of log stiffness over training objects.

    Args:
      stiffness: (N,) stiffness in N/mm, strictly positive. One value per object, or one per window
        / episode together with `object_ids`.
      object_ids: optional (N,) object identities; each object then counts once (its first value;
        an object's label is the same in all its windows).
    """
    k_N = np.asarray(stiffness, dtype=np.float64).reshape(-1)
    if k_N.size == 0:
        raise ValueError("fit_stiffness_normalizer: no training stiffness values given")
    if not np.all(np.isfinite(k_N)) or np.any(k_N <= 0):
        bad = k_N[~(np.isfinite(k_N) & (k_N > 0))][:5]
        raise ValueError(
            f"fit_stiffness_normalizer: stiffness must be finite and > 0 N/mm, got e.g. {bad}"
        )
    if object_ids is not None:
        ids_N = np.asarray(object_ids).reshape(-1)
        if ids_N.shape != k_N.shape:
            raise ValueError(
                f"fit_stiffness_normalizer: object_ids has shape {ids_N.shape}, "
                f"stiffness {k_N.shape}"
            )
        _, first = np.unique(ids_N, return_index=True)
        k_N = k_N[np.sort(first)]
    log_k = np.log(k_N)
    sigma = float(np.std(log_k))
    return StiffnessNormalizer(
        mu=jnp.asarray(np.mean(log_k), jnp.float32),
        sigma=jnp.asarray(sigma if sigma >= _MIN_SIGMA else 1.0, jnp.float32),
    )


def normalize(norm: StiffnessNormalizer, stiffness: jax.Array) -> jax.Array:
    """N/mm -> z, elementwise, float32."""
    return (jnp.log(stiffness.astype(jnp.float32)) - norm.mu) / norm.sigma


def denormalize(norm: StiffnessNormalizer, z: jax.Array) -> jax.Array:
    """z -> N/mm, elementwise, float32 (the inverse of `normalize`)."""
    return jnp.exp(z.astype(jnp.float32) * norm.sigma + norm.mu)


def stack_normalizers(norms: list[StiffnessNormalizer]) -> StiffnessNormalizer:
    """Per-seed normalisers -> one with (S,) fields, for a seed-stacked train state."""
    return StiffnessNormalizer(
        mu=jnp.stack([jnp.asarray(n.mu, jnp.float32) for n in norms]),
        sigma=jnp.stack([jnp.asarray(n.sigma, jnp.float32) for n in norms]),
    )
