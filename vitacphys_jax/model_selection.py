"""Model selection on the validation objects: a score per seed and epoch, and the best state.

The paper gives no selection rule (its reported model could be the last epoch's); the held-out
split already sets validation objects apart, so `TrainConfig.model_selection = "val_loss"` keeps,
per seed, the state of the epoch with the lowest validation loss:

    L_val = NLL_mass + NLL_friction + MSE_stiffness

the three unweighted task losses of training (`vitacphys_jax.losses`), each a mean over the
validation windows: -log p(true class) of the predicted class probabilities (floored at 1e-12),
and the squared error of the predicted stiffness on the seed's own log-standardised scale. Task
weights are left out on purpose: GradNorm's weights move during training, and a score must compare
epochs on one scale.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

_PROB_FLOOR = 1e-12


def validation_loss(
    mass_probs_Mx3: np.ndarray,
    friction_probs_Mx3: np.ndarray,
    stiffness_M: np.ndarray,
    mass_class_M: np.ndarray,
    friction_class_M: np.ndarray,
    stiffness_label_M: np.ndarray,
    mu: float,
    sigma: float,
) -> float:
    """L_val of one seed's validation windows (host arrays, padding already dropped; stiffness in
    N/mm, mu and sigma of the seed's normaliser)."""
    if len(mass_class_M) == 0:
        raise ValueError("validation_loss: no validation windows")

    def mean(x):
        return float(np.mean(x))

    total = 0.0
    for probs, labels in ((mass_probs_Mx3, mass_class_M), (friction_probs_Mx3, friction_class_M)):
        p = np.take_along_axis(np.asarray(probs, np.float64), np.asarray(labels)[:, None], 1)[:, 0]
        total += mean(-np.log(np.maximum(p, _PROB_FLOOR)))
    z_pred = (np.log(np.asarray(stiffness_M, np.float64)) - mu) / sigma
    z_true = (np.log(np.asarray(stiffness_label_M, np.float64)) - mu) / sigma
    return total + mean((z_pred - z_true) ** 2)


def keep_best(best: Any, current: Any, improved_S: np.ndarray) -> Any:
    """Seed-stacked pytrees: seed s of the result is `current`'s where improved_S[s], else `best`'s.

    Leaves have a leading (S,) axis; improved_S is (S,) bool. Pure; jit-friendly.
    """
    improved = jnp.asarray(improved_S, bool)

    def pick(b, c):
        mask = improved.reshape((-1,) + (1,) * (c.ndim - 1))
        return jnp.where(mask, c, b)

    return jax.tree.map(pick, best, current)
