"""The three task losses of the paper's "Training Loss", in a fixed task order.

mass and friction: ordinal NLL (or cross-entropy with head="ce"); stiffness: MSE between the
predicted normalised stiffness and the log-standardised label. Every loss is a mean over windows
weighted by batch["weight"] (1 for training windows, 0 drops padding), i.e. the paper's 1/B mean.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from vitacphys_jax import ordinal
from vitacphys_jax.config import ModelConfig
from vitacphys_jax.normalization import StiffnessNormalizer, normalize

TASKS = ("mass", "stiffness", "friction")


def task_losses(
    outputs: Mapping[str, jax.Array],
    aux: Mapping[str, jax.Array],
    batch: Mapping[str, jax.Array],
    normalizer: StiffnessNormalizer,
    cfg: ModelConfig,
) -> jax.Array:
    """(3,) float32 unweighted losses in TASKS order.

    outputs/aux: the predictor's; batch: labels mass_class, friction_class (B,) int32, stiffness
    (B,) N/mm and weight (B,).
    """
    weight_B = batch["weight"].astype(jnp.float32)
    losses = {}
    for task in ("mass", "friction"):
        labels_B = batch[f"{task}_class"]
        if cfg.head == "ordinal":
            losses[task] = ordinal.nll(
                outputs[task], aux[f"{task}_cutpoints"], labels_B, cfg.ordinal_scale, weight_B
            )
        else:
            losses[task] = ordinal.ce_nll(outputs[task], labels_B, weight_B)
    target_B = normalize(normalizer, batch["stiffness"])
    err_B = outputs["stiffness"].astype(jnp.float32) - target_B
    losses["stiffness"] = jnp.sum(weight_B * err_B * err_B) / jnp.maximum(jnp.sum(weight_B), 1e-12)
    return jnp.stack([losses[t] for t in TASKS])
