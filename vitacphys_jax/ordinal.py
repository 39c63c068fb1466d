"""Ordinal regression heads for three ordered classes (paper: "Training Loss"), and the 3-logit
cross-entropy alternative of Table IV.

A head outputs one score eta per window; two cutpoints theta_0 < theta_1 split the score axis:

    pi(0) = sigmoid(a (theta_0 - eta))
    pi(1) = sigmoid(a (theta_1 - eta)) - sigmoid(a (theta_0 - eta))
    pi(2) = 1 - sigmoid(a (theta_1 - eta))

with the fixed scale a (15 in the paper). The cutpoints are ordered by construction:
theta_1 = theta_0 + softplus(gap) + MIN_GAP, with theta_0 and gap free parameters; the small fixed
margin keeps them strictly apart in float32 whatever the updates, so pi(1) and its log stay finite.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

NUM_CLASSES = 3
MIN_GAP = 1e-3
# theta = (-0.1, 0.1): with scores near 0 at initialisation and scale 15 this starts every class
# at a non-negligible probability (about 0.18, 0.64, 0.18) instead of one near-certain class.
_INIT_THETA0 = -0.1
_INIT_GAP = 0.2


def ordered_cutpoints(theta0: jax.Array, gap: jax.Array) -> jax.Array:
    """(2,) ascending cutpoints from the free parameters:
    (theta0, theta0 + softplus(gap) + MIN_GAP)."""
    theta0 = jnp.reshape(theta0, ())
    return jnp.stack([theta0, theta0 + jax.nn.softplus(jnp.reshape(gap, ())) + MIN_GAP])


def log_class_probs(scores: jax.Array, cutpoints: jax.Array, scale: float = 15.0) -> jax.Array:
    """Log class probabilities, (B,) scores and (2,) ascending cutpoints -> (B, 3).

    Computed without subtracting probabilities, so the log of a tiny middle-class probability
    stays finite: sigmoid(b) - sigmoid(a) = sigmoid(b) sigmoid(-a) (1 - exp(a - b)) for a < b.
    """
    scores_B = scores.astype(jnp.float32)
    cutpoints = cutpoints.astype(jnp.float32)
    a_B = scale * (cutpoints[0] - scores_B)
    b_B = scale * (cutpoints[1] - scores_B)
    log_p0 = jax.nn.log_sigmoid(a_B)
    log_p2 = jax.nn.log_sigmoid(-b_B)
    log_p1 = jax.nn.log_sigmoid(b_B) + jax.nn.log_sigmoid(-a_B) + jnp.log(-jnp.expm1(a_B - b_B))
    return jnp.stack([log_p0, log_p1, log_p2], axis=-1)


def class_probs(scores: jax.Array, cutpoints: jax.Array, scale: float = 15.0) -> jax.Array:
    """The paper's ordinal class probabilities: (B,) scores, (2,) ascending cutpoints -> (B, 3).

    Rows sum to one; float32.
    """
    return jnp.exp(log_class_probs(scores, cutpoints, scale))


def _weighted_mean(values_B: jax.Array, weights_B: jax.Array | None) -> jax.Array:
    if weights_B is None:
        return jnp.mean(values_B)
    weights_B = weights_B.astype(jnp.float32)
    return jnp.sum(weights_B * values_B) / jnp.maximum(jnp.sum(weights_B), 1e-12)


def nll(
    scores: jax.Array,
    cutpoints: jax.Array,
    labels: jax.Array,
    scale: float = 15.0,
    weights: jax.Array | None = None,
) -> jax.Array:
    """Mean ordinal negative log-likelihood -log pi(y) over (B,) int labels in {0, 1, 2}.

    With (B,) `weights` the mean is weighted (sum w l / sum w); weight 0 drops a padded window.
    """
    log_p_Bx3 = log_class_probs(scores, cutpoints, scale)
    picked_B = jnp.take_along_axis(log_p_Bx3, labels.astype(jnp.int32)[:, None], axis=1)[:, 0]
    return _weighted_mean(-picked_B, weights)


def decode(scores: jax.Array, cutpoints: jax.Array) -> jax.Array:
    """Class of each (B,) score: the number of cutpoints at or below it -> (B,) int32.

    This is the paper's case split (class 0 for eta < theta_0, 1 for theta_0 <= eta < theta_1,
    2 otherwise).
    """
    return jnp.sum(scores[:, None] >= cutpoints[None, :], axis=1).astype(jnp.int32)


def ce_nll(logits: jax.Array, labels: jax.Array, weights: jax.Array | None = None) -> jax.Array:
    """Mean softmax cross-entropy of (B, 3) logits against (B,) int labels (optionally weighted)."""
    log_p_Bx3 = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
    picked_B = jnp.take_along_axis(log_p_Bx3, labels.astype(jnp.int32)[:, None], axis=1)[:, 0]
    return _weighted_mean(-picked_B, weights)


class Cutpoints(nn.Module):
    """The two learnable, ordered cutpoints of one ordinal head; returns (2,) ascending."""

    @nn.compact
    def __call__(self) -> jax.Array:
        theta0 = self.param("theta0", nn.initializers.constant(_INIT_THETA0), (), jnp.float32)
        # softplus^-1(gap) so that the initial cutpoints are exactly (-0.1, 0.1).
        raw_gap = math.log(math.expm1(_INIT_GAP - MIN_GAP))
        gap = self.param("gap", nn.initializers.constant(raw_gap), (), jnp.float32)
        return ordered_cutpoints(theta0, gap)
