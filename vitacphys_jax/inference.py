"""A trained predictor outside the experiment scripts: a pure predict function and its variables.

`make_predict(model_cfg)` is the predictor's inference, `predict(variables, batch) ->
predictions` for one model (no seed axis), with variables `{"params", "batch_stats",
"normalizer"}`; the training's eval step (`vitacphys_jax.train.build_eval_step`) is this
function. `load_predictor(run_dir, seed)` rebuilds a run's model config and reads that seed's
reported variables from its checkpoints, for predictions outside the experiment scripts or as the
initialisation of fine-tuning.

What it reads of a run folder (written by experiments/runner.py):

    config.json              "rows": {row: {"fingerprint", "payload": {"model", "train",
                             "seeds", and under cross-validation "cv_folds"}}}
    [<row>/]checkpoints/     orbax checkpoints of the seed-stacked train state, the newest after
                             the last epoch; with model_selection="val_loss" also
                             checkpoints/best: per seed, the parameters and batch statistics
                             after the epoch of lowest validation loss
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax import checkpoint, ordinal
from vitacphys_jax.config import ModelConfig
from vitacphys_jax.normalization import StiffnessNormalizer, denormalize
from vitacphys_jax.predictor import ViTacPhys

Predict = Callable[[Mapping[str, Any], Mapping[str, jax.Array]], dict]


def make_predict(model_cfg: ModelConfig) -> ModelPredict:
    """Pure `predict(variables, batch) -> predictions` of one model (jit it for speed).

    variables: "params", "batch_stats" (the Flax collections) and "normalizer" (a
    `StiffnessNormalizer` of float32 scalars). batch: the windows of docs/architecture.md
    without a seed axis (labels, if present, are not read).
    predictions: "mass_class", "friction_class" (B,) int32 (ordinal: the paper's cutpoint rule;
    ce: argmax), "mass_probs", "friction_probs" (B, 3) float32, "stiffness" (B,) in N/mm,
    "stiffness_normalized" (B,) (the model's output, on the normaliser's scale).

    The function is a `ModelPredict`, which also has the model's pieces the streaming predictor
    caches with (`encode_step`, `from_features`).
    """
    return ModelPredict(model_cfg)


@dataclasses.dataclass(frozen=True)
class ModelPredict:
    """`make_predict`'s predict: `predict(variables, batch) -> predictions`, and the same
    network in two pieces for callers that keep per-step features (the streaming predictor,
    `vitacphys_jax.deploy.predictor_stream`):

        features_BxS = predict.encode_step(variables, step)            # {stream: (B, S)}
        predictions = predict.from_features(variables, features_Bx14xS, text, text_mask)

    with S = `model_cfg.stream_dim`. Pure; hashable by its configuration.
    """

    model_cfg: ModelConfig

    @property
    def streams(self) -> tuple[str, ...]:
        """The streams whose features `encode_step` gives and `from_features` reads."""
        return self.model_cfg.streams

    @property
    def feature_dim(self) -> int:
        """S, the width of each stream's per-step features."""
        return self.model_cfg.stream_dim

    @property
    def feature_dtype(self):
        """The dtype of the stream features (the compute dtype: the streams end in a Dense)."""
        return jnp.bfloat16 if self.model_cfg.compute_dtype == "bfloat16" else jnp.float32

    def _model_variables(self, variables):
        return {"params": variables["params"], "batch_stats": variables["batch_stats"]}

    def __call__(self, variables: Mapping[str, Any], batch: Mapping[str, jax.Array]) -> dict:
        outputs, aux = ViTacPhys(self.model_cfg).apply(
            self._model_variables(variables), batch, False
        )
        return _predictions(self.model_cfg, variables, outputs, aux)

    def encode_step(
        self, variables: Mapping[str, Any], step: Mapping[str, jax.Array]
    ) -> dict[str, jax.Array]:
        """Per-step stream features {stream: (B, S)} (`ViTacPhys.encode_step`: step holds rgb
        (B, 90, 160, 3), tactile (B, 180, 40, 1), rgb_flow, tactile_flow (B, H, W, 2), any of
        them; the streams whose input is present are encoded)."""
        return ViTacPhys(self.model_cfg).apply(
            self._model_variables(variables), step, False, method=ViTacPhys.encode_step
        )

    def from_features(
        self,
        variables: Mapping[str, Any],
        stream_features: Mapping[str, jax.Array],
        text: jax.Array | None = None,
        text_mask: jax.Array | None = None,
    ) -> dict:
        """Predictions as `__call__`'s from the windows' stream features {stream: (B, 14, S)}
        (every stream of `streams`), text (B, 257, D) and text_mask (B, 257)."""
        outputs, aux = ViTacPhys(self.model_cfg).apply(
            self._model_variables(variables),
            stream_features,
            text,
            text_mask,
            False,
            method=ViTacPhys.from_features,
        )
        return _predictions(self.model_cfg, variables, outputs, aux)


def _predictions(model_cfg: ModelConfig, variables, outputs, aux) -> dict:
    """The model's outputs as `make_predict`'s predictions (classes, probabilities, N/mm)."""
    predictions = {}
    for task in ("mass", "friction"):
        if model_cfg.head == "ordinal":
            cut = aux[f"{task}_cutpoints"]
            probs = ordinal.class_probs(outputs[task], cut, model_cfg.ordinal_scale)
            classes = ordinal.decode(outputs[task], cut)
        else:
            probs = jax.nn.softmax(outputs[task].astype(jnp.float32), axis=-1)
            classes = jnp.argmax(outputs[task], axis=-1).astype(jnp.int32)
        predictions[f"{task}_class"], predictions[f"{task}_probs"] = classes, probs
    predictions["stiffness_normalized"] = outputs["stiffness"]
    predictions["stiffness"] = denormalize(variables["normalizer"], outputs["stiffness"])
    return predictions


class Predictor(NamedTuple):
    """What `load_predictor` returns (unpacks as `predict, variables, model_cfg, info`).

    info: "row", "seed", "checkpoint" (the folder the parameters came from) and "epoch" (the
    1-based epoch whose parameters these are).
    """

    predict: ModelPredict
    variables: dict
    model_cfg: ModelConfig
    info: dict


def _config(cls, fields: Mapping[str, Any]):
    """A frozen config from a run's JSON fields (lists back to tuples; absent fields default)."""
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ValueError(f"the run's {cls.__name__} has fields this code lacks: {unknown}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


def _model_seeds(payload: Mapping[str, Any]) -> list[int]:
    """The seeds of the checkpoint's seed axis: the row's seeds, or under the object-level
    cross-validation with K folds, one model s*K + f per split seed s and fold f (seed-major; the
    numbering of the run's metrics_seed<i>.json files)."""
    folds = payload.get("cv_folds")
    if folds is None:
        return [int(s) for s in payload["seeds"]]
    return [int(s) * folds + f for s in payload["seeds"] for f in range(folds)]


def load_predictor(run_dir: str | Path, seed: int = 0, *, row: str | None = None) -> Predictor:
    """The predictor of one seed of a finished run: `predict(variables, batch)` and its variables.

    run_dir: a run folder (config.json and checkpoints, see the module docstring). seed: one of
    the row's seeds (under cross-validation, a model index i, as in metrics_seed<i>.json). row:
    the row of a multi-row run (None: the run's only row). The parameters and batch statistics
    are those the run reported for the seed (with model_selection="val_loss", its selected
    epoch's), as float32 arrays without the seed axis on the default device.
    Raises ValueError for an unknown row or seed or an unfinished run, FileNotFoundError when
    the folder holds no run.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{run_dir}: not a run folder (no config.json)")
    rows = json.loads(config_path.read_text()).get("rows", {})
    if row is None:
        if len(rows) != 1:
            raise ValueError(f"{run_dir} holds rows {sorted(rows)}: name one with row=")
        (row,) = rows
    if row not in rows:
        raise ValueError(f"{run_dir} has no row {row!r} (rows: {sorted(rows)})")
    payload = rows[row]["payload"]
    seeds = _model_seeds(payload)
    if seed not in seeds:
        raise ValueError(f"row {row!r} of {run_dir} has no seed {seed} (seeds: {seeds})")
    index = seeds.index(seed)
    folder = run_dir / row if (run_dir / row).is_dir() else run_dir
    checkpoints = folder / "checkpoints"
    if not checkpoints.is_dir():
        raise FileNotFoundError(f"{checkpoints}: no checkpoints")

    manager = checkpoint.checkpoint_manager(checkpoints, max_to_keep=None)
    try:
        number = checkpoint.latest_epoch(manager)
        meta = {} if number is None else checkpoint.read_metadata(manager, number)
        epochs = payload["train"]["epochs"]
        if meta.get("epoch") != epochs or meta.get("chunk") != 0:
            raise ValueError(
                f"{checkpoints}: the run has not finished its {epochs} epochs (resume it first)"
            )
        if meta.get("fingerprint") != rows[row]["fingerprint"]:
            raise ValueError(f"{checkpoints}: the checkpoint is not of this run's configuration")
        last = checkpoint.restore_host_arrays(
            manager, number, ("params", "batch_stats", "normalizer")
        )
    finally:
        manager.close()
    source, epoch, arrays = checkpoints, epochs, last
    if payload["train"].get("model_selection", "last") == "val_loss":
        source = checkpoints / "best"
        best_manager = checkpoint.checkpoint_manager(source, max_to_keep=None)
        try:
            best_number = checkpoint.latest_epoch(best_manager)
            if best_number is None:
                raise ValueError(f"{source}: no selected state")
            epoch = int(checkpoint.read_metadata(best_manager, best_number)["epoch"][index])
            arrays = checkpoint.restore_host_arrays(
                best_manager, best_number, ("params", "batch_stats")
            )
        finally:
            best_manager.close()

    def of_seed(tree):
        return jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[index]), tree)

    normalizer = last["normalizer"]
    variables = {
        "params": of_seed(arrays["params"]),
        "batch_stats": of_seed(arrays["batch_stats"]),
        "normalizer": StiffnessNormalizer(*of_seed((normalizer["mu"], normalizer["sigma"]))),
    }
    model_cfg = _config(ModelConfig, payload["model"])
    info = {"row": row, "seed": seed, "checkpoint": str(source), "epoch": epoch}
    return Predictor(make_predict(model_cfg), variables, model_cfg, info)
