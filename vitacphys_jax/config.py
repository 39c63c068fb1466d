"""Model and training configurations, validated, with named presets.

`ModelConfig` fixes the predictor's sizes, head type, ablation and compute precision;
`TrainConfig` fixes the optimiser, task weighting and epoch budget. Presets:

- `paper`: the sizes of the paper's Method section and Implementation Details (ResNet-18
  [2, 2, 2, 2] basic blocks, 64-128-256-512 channels, 512-d projections and GRUs, 1024-d pooled
  visual-tactile vector, 257 x D text tokens projected to 256). D defaults to 768 (the paper's
  BERT); our default MiniLM text cache gives D = 384: pass `text_dim=384`.
- `cpu`: every component of `paper`, narrower, on inputs average-pooled by 5 inside the model, so
  that three seeds train in minutes on 2 CPU cores.
- `tiny`: for tests (seconds to compile and run).

Use `model_preset(name, **overrides)` / `train_preset(name, **overrides)`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

ABLATIONS = (
    "none",
    "no_tactile_content",
    "no_visual_content",
    "no_visual_flow",
    "no_tactile_flow",
    "no_flow",
    "text_only",
    "no_text",
)
# Rungs of the diagnosis ladder (experiments/ladder.py) beyond the paper's Table III rows: the
# tactile modality alone, then with one more input, so that the step at which a network falls
# below what a linear probe reads from the tactile maps can be found.
LADDER_ABLATIONS = ("tactile_content_only", "tactile_only", "tactile_text")
ALL_ABLATIONS = ABLATIONS + LADDER_ABLATIONS
# ModelConfig fields that change how the model computes, not what: same parameters, same sums up
# to rounding. A checkpoint does not depend on them, so runs resume across a change of them.
EXECUTION_FIELDS = (
    "rnn_unroll",
    "space_to_depth_stem",
    "max_pool_by_slices",
    "fused_batch_norm",
    "max_pool_block_gradient",
    "pooled_inputs",
)
HEADS = ("ordinal", "ce")
COMPUTE_DTYPES = ("float32", "bfloat16")
INPUT_SCALES = ("linear", "log")  # vitacphys_jax.encoders.scale_frames
TASK_WEIGHTINGS = ("gradnorm", "manual", "dwa")
# How seeds share one device: one vmapped step, S unrolled copies in one program, or S calls of
# a single-seed program (vitacphys_jax.train.resolve_seed_loop).
SEED_LOOPS = ("auto", "vmap", "unroll", "serial")
LR_SCHEDULES = ("constant", "cosine")
# Which epoch's state a seed reports: the last one (the paper gives no rule), or the one with the
# lowest loss on the split's validation objects (vitacphys_jax.model_selection).
MODEL_SELECTIONS = ("last", "val_loss")
RGB_AUGMENTS = ("none", "colour")  # vitacphys_jax.augment
# Forms of the ResNet's ReLU and max pool (vitacphys_jax.encoders.relu_max_pool), kept here so
# that the stem benchmark's command line lists them without importing JAX.
POOL_FORMS = ("reduce_window", "slices", "blocks")

# Streams removed by each ablation; a removed stream is never built, so its parameters do not exist.
_REMOVED_STREAMS = {
    "none": (),
    "no_tactile_content": ("tactile_content",),
    "no_visual_content": ("visual_content",),
    "no_visual_flow": ("visual_motion",),
    "no_tactile_flow": ("tactile_motion",),
    "no_flow": ("visual_motion", "tactile_motion"),
    "text_only": ("visual_content", "visual_motion", "tactile_content", "tactile_motion"),
    "no_text": (),
    "tactile_content_only": ("visual_content", "visual_motion", "tactile_motion"),
    "tactile_only": ("visual_content", "visual_motion"),
    "tactile_text": ("visual_content", "visual_motion"),
}
_NO_TEXT = ("no_text", "tactile_content_only", "tactile_only")
ALL_STREAMS = ("visual_content", "visual_motion", "tactile_content", "tactile_motion")


def _positive_int(name: str, value: Any) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


def _positive_float(name: str, value: Any) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")


HEAD_TASKS = ("mass", "friction", "stiffness")


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of the ViTacPhys predictor.

    Attributes:
      resnet_widths: channels of the four ResNet stages (the stem has `resnet_widths[0]`).
      resnet_blocks: basic blocks per stage ([2, 2, 2, 2] is ResNet-18).
      stream_dim: width of each stream's projection after its ResNet.
      model_dim: width of the per-modality projection and GRU (F_v, F_t are (B, 14, model_dim));
        the pooled visual-tactile vector F_vt has 2 * model_dim.
      num_heads: heads of the visual-tactile cross-attention.
      text_dim: D, the width of the frozen text features (768 in the paper, 384 for MiniLM).
      text_proj_dim: width of the learned text projection (256 in the paper); also the width of
        the text cross-attention output and of the gate.
      text_heads: heads of the gated text cross-attention.
      head_hidden: hidden width of each task head's two-layer MLP (0: a single linear layer).
      head: "ordinal" (one score and two cutpoints per class task) or "ce" (three logits).
      ordinal_scale: the fixed sigmoid scale alpha of the ordinal probabilities (15 in the paper).
      ablation: one of ABLATIONS (the rows of the paper's Table III) or LADDER_ABLATIONS (tactile
        streams without the visual ones; see `predictor`).
      input_downscale: integer factor of an average pooling applied to frames and flows inside the
        model (flows are also divided by it, since they are in pixels); must divide 90, 160, 180,
        40.
      visual_input_downscale: the same factor for the visual streams alone (None: input_downscale);
        must divide 90 and 160.
      compute_dtype: "float32" or "bfloat16" for convolutions and matmuls (parameters stay float32).
      dropout_rate: dropout on F_fused before the heads (the paper does not mention dropout).
      visual_content_dropout: in training, the probability that a window's visual content
        features are zeroed before the visual projection (modality dropout, not in the paper: the
        network must then also predict from the other streams).
      text_dropout: in training, the probability that a window's gated text features are zeroed
        (likewise).
      text_dropout_tasks: the heads whose input loses the text when a window's text is dropped
        (a subset of "mass", "friction", "stiffness"); the other heads always see it. Not in the
        paper: the text is one description per object, so dropping it guards the heads against
        reading the object's identity, while friction, which touch tells only together with mass,
        may need its appearance words in every window.
      tactile_input_scale: "linear" (readings / 255, the paper's) or "log" (log(1 + x) / log 256,
        `encoders.scale_frames`): how the tactile content stream sees the 8-bit maps.
      rnn_unroll: GRU time steps per loop iteration (>= 14 removes the loop). Same numbers; a
        speed setting, because every loop iteration costs the GPU a round of small kernels.
      space_to_depth_stem: compute each ResNet's 7x7 stride-2 stem as a 4x4 convolution on
        2x2-folded input (`encoders.stem_space_to_depth`). Same parameters and sums; a speed
        setting for GPUs, whose convolution kernels are slow on 1-3 input channels.
      max_pool_by_slices: each ResNet's 3x3 max pool as the maximum of nine strided slices
        (`encoders.max_pool_3x3_s2`): same values; gradients split at ties instead of going to one
        element, which after the ReLU only happens at zero, where no gradient flows. A GPU speed
        setting (its backward pass avoids a scatter).
      fused_batch_norm: the ResNets' batch norms with a hand-written backward pass
        (`batch_norm.BatchNorm`): same parameters and sums up to rounding. Meant as a GPU speed
        setting; on one H100 with JAX 0.11 it is 20% slower back to back, so it stays off.
      max_pool_block_gradient: each ResNet's max pool as `pooling.max_pool_3x3_s2` (a
        hand-written backward pass on the 2x2 block view; ties share the gradient evenly), with
        the ReLU after the pool instead of before (the same values). Takes precedence over
        max_pool_by_slices. A GPU speed setting: on one H100 the paper step ran 14% faster back
        to back than with max_pool_by_slices (BENCHMARKS.md), so the `paper` preset uses it; on
        the CPU flax's max pool is faster, so the `cpu` preset does not.
      pooled_inputs: the batch holds frames and flows already scaled and pooled as the streams
        would (`encoders.pool_content` / `pool_motion`: float32, H/factor x W/factor; the shapes
        of `batch_spec`), so that a training loop pools its dataset once instead of every
        window every step (`windows.pool_window_dataset`). Same parameters and sums up to
        rounding; a CPU speed setting that the experiment runner sets for its steps, not a
        property of a trained model (checkpoints and `load_predictor` take full-size frames).
    """

    resnet_widths: tuple[int, ...] = (64, 128, 256, 512)
    resnet_blocks: tuple[int, ...] = (2, 2, 2, 2)
    stream_dim: int = 512
    model_dim: int = 512
    num_heads: int = 8
    text_dim: int = 768
    text_proj_dim: int = 256
    text_heads: int = 8
    head_hidden: int = 256
    head: str = "ordinal"
    ordinal_scale: float = 15.0
    ablation: str = "none"
    input_downscale: int = 1
    visual_input_downscale: int | None = None
    compute_dtype: str = "float32"
    dropout_rate: float = 0.0
    visual_content_dropout: float = 0.0
    text_dropout: float = 0.0
    text_dropout_tasks: tuple[str, ...] = ("mass", "friction", "stiffness")
    tactile_input_scale: str = "linear"
    rnn_unroll: int = 1
    space_to_depth_stem: bool = False
    max_pool_by_slices: bool = False
    fused_batch_norm: bool = False
    max_pool_block_gradient: bool = False
    pooled_inputs: bool = False

    def __post_init__(self):
        if not isinstance(self.resnet_widths, tuple) or not self.resnet_widths:
            raise ValueError(f"resnet_widths must be a non-empty tuple, got {self.resnet_widths!r}")
        if not isinstance(self.resnet_blocks, tuple) or len(self.resnet_blocks) != len(
            self.resnet_widths
        ):
            raise ValueError(
                f"resnet_blocks must be a tuple as long as resnet_widths "
                f"({len(self.resnet_widths)}), got {self.resnet_blocks!r}"
            )
        for i, w in enumerate(self.resnet_widths):
            _positive_int(f"resnet_widths[{i}]", w)
        for i, b in enumerate(self.resnet_blocks):
            _positive_int(f"resnet_blocks[{i}]", b)
        for name in (
            "stream_dim",
            "model_dim",
            "num_heads",
            "text_dim",
            "text_proj_dim",
            "text_heads",
            "input_downscale",
            "rnn_unroll",
        ):
            _positive_int(name, getattr(self, name))
        if not isinstance(self.head_hidden, int) or self.head_hidden < 0:
            raise ValueError(f"head_hidden must be an int >= 0, got {self.head_hidden!r}")
        if self.model_dim % self.num_heads:
            raise ValueError(
                f"model_dim={self.model_dim} must be divisible by num_heads={self.num_heads}"
            )
        if self.text_proj_dim % self.text_heads:
            raise ValueError(
                f"text_proj_dim={self.text_proj_dim} must be divisible by "
                f"text_heads={self.text_heads}"
            )
        for size in (90, 160, 180, 40):
            if size % self.input_downscale:
                raise ValueError(
                    f"input_downscale={self.input_downscale} must divide the frame sizes "
                    f"90, 160 (visual) and 180, 40 (tactile)"
                )
        if self.visual_input_downscale is not None:
            _positive_int("visual_input_downscale", self.visual_input_downscale)
            if 90 % self.visual_input_downscale or 160 % self.visual_input_downscale:
                raise ValueError(
                    f"visual_input_downscale={self.visual_input_downscale} must divide the visual "
                    "frame sizes 90 and 160"
                )
        _choice("head", self.head, HEADS)
        _choice("ablation", self.ablation, ALL_ABLATIONS)
        _choice("compute_dtype", self.compute_dtype, COMPUTE_DTYPES)
        _choice("tactile_input_scale", self.tactile_input_scale, INPUT_SCALES)
        _positive_float("ordinal_scale", self.ordinal_scale)
        for name in ("dropout_rate", "visual_content_dropout", "text_dropout"):
            rate = getattr(self, name)
            if not isinstance(rate, (int, float)) or not 0.0 <= rate < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {rate!r}")
        tasks = self.text_dropout_tasks
        distinct = isinstance(tasks, tuple) and len(set(tasks)) == len(tasks)
        if not distinct or not set(tasks) <= set(HEAD_TASKS):
            raise ValueError(
                f"text_dropout_tasks must be a tuple of distinct tasks out of {HEAD_TASKS}, "
                f"got {tasks!r}"
            )

    @property
    def streams(self) -> tuple[str, ...]:
        """The streams this configuration builds, a subset of ALL_STREAMS."""
        removed = _REMOVED_STREAMS[self.ablation]
        return tuple(s for s in ALL_STREAMS if s not in removed)

    @property
    def uses_text(self) -> bool:
        return self.ablation not in _NO_TEXT

    @property
    def uses_visual_tactile(self) -> bool:
        return self.ablation != "text_only"

    @property
    def uses_visual(self) -> bool:
        return any(s.startswith("visual") for s in self.streams)

    @property
    def visual_downscale(self) -> int:
        if self.visual_input_downscale is None:
            return self.input_downscale
        return self.visual_input_downscale

    @property
    def trunk_dropout(self) -> bool:
        """Whether the trunk draws random numbers in training (it then needs a "dropout" rng)."""
        return self.visual_content_dropout > 0.0 and "visual_content" in self.streams

    @property
    def fused_dim(self) -> int:
        """Width of F_fused, the input of the three heads (F_vt is model_dim wide when only the
        tactile modality is present)."""
        vt = 0
        if self.uses_visual_tactile:
            vt = 2 * self.model_dim if self.uses_visual else self.model_dim
        return vt + (self.text_proj_dim if self.uses_text else 0)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation of the predictor.

    Attributes:
      learning_rate: AdamW learning rate (peak value with the cosine schedule).
      weight_decay: AdamW decoupled weight decay, applied to kernels only (not to biases, norms,
        cutpoints).
      adam_eps: AdamW's epsilon.
      batch_size: windows per step and seed.
      epochs: passes over the training windows.
      lr_schedule: "constant" or "cosine" (decay to 0 over `epochs` epochs).
      grad_clip_norm: global-norm clipping of the parameter gradient, or None.
      task_weighting: "gradnorm" (Chen et al. 2018), "manual" (fixed weights) or "dwa" (Liu et
        al. 2019).
      gradnorm_alpha: GradNorm's asymmetry alpha (1.5 in the paper).
      gradnorm_lr: learning rate of GradNorm's own Adam on the task weights (5e-4 in the paper).
      dwa_temperature: DWA's temperature (2 in Liu et al.).
      manual_weights: the fixed weights of "manual", in task order (mass, stiffness, friction).
      num_seeds: independent runs trained together (split and initialisation both reseeded).
      windows_per_episode: windows sampled per training episode and epoch (None: all of them).
      model_selection: "last" (the state after the last epoch) or "val_loss" (per seed, the
        state after the epoch with the lowest validation loss; needs validation objects).
      rgb_augment: "none" or "colour" (per-window colour jitter of the wrist frames in training,
        `vitacphys_jax.augment`; not in the paper).
    """

    learning_rate: float = 5e-5
    weight_decay: float = 1e-4
    adam_eps: float = 1e-8
    batch_size: int = 32
    epochs: int = 30
    lr_schedule: str = "constant"
    grad_clip_norm: float | None = None
    task_weighting: str = "gradnorm"
    gradnorm_alpha: float = 1.5
    gradnorm_lr: float = 5e-4
    dwa_temperature: float = 2.0
    manual_weights: tuple[float, ...] = (1.0, 1.0, 1.0)
    num_seeds: int = 3
    windows_per_episode: int | None = None
    model_selection: str = "last"
    rgb_augment: str = "none"

    def __post_init__(self):
        _positive_float("learning_rate", self.learning_rate)
        _positive_float("gradnorm_lr", self.gradnorm_lr)
        _positive_float("dwa_temperature", self.dwa_temperature)
        _positive_float("adam_eps", self.adam_eps)
        if not isinstance(self.weight_decay, (int, float)) or self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay!r}")
        if not isinstance(self.gradnorm_alpha, (int, float)) or self.gradnorm_alpha < 0:
            raise ValueError(f"gradnorm_alpha must be >= 0, got {self.gradnorm_alpha!r}")
        for name in ("batch_size", "epochs", "num_seeds"):
            _positive_int(name, getattr(self, name))
        if self.windows_per_episode is not None:
            _positive_int("windows_per_episode", self.windows_per_episode)
        if self.grad_clip_norm is not None:
            _positive_float("grad_clip_norm", self.grad_clip_norm)
        _choice("lr_schedule", self.lr_schedule, LR_SCHEDULES)
        _choice("task_weighting", self.task_weighting, TASK_WEIGHTINGS)
        _choice("model_selection", self.model_selection, MODEL_SELECTIONS)
        _choice("rgb_augment", self.rgb_augment, RGB_AUGMENTS)
        if len(self.manual_weights) != 3 or any(w < 0 for w in self.manual_weights):
            raise ValueError(
                f"manual_weights must be three non-negative numbers (mass, stiffness, friction), "
                f"got {self.manual_weights!r}"
            )


MODEL_PRESETS: dict[str, ModelConfig] = {
    # GPU speed settings (same parameters and sums): the GRU unrolled, 11% faster steps on one
    # H200, then the stems by space-to-depth and the max pools by slices, 11% more (BENCHMARKS.md,
    # "Where the paper-preset step's time goes"); the max pools' backward on the 2x2 block view
    # instead of the slices' another 14% on one H100 ("The block-view max pool on one NVIDIA
    # H100"). The cpu preset keeps the plain forms, in which RESULTS.md's CPU runs were made, so
    # that they reproduce.
    "paper": ModelConfig(rnn_unroll=14, space_to_depth_stem=True, max_pool_block_gradient=True),
    # Sized by measurement on 2 shared CPU cores (docs/benchmarks-history.md, "Predictor core"): an
    # eighth of the paper's widths on inputs average-pooled by 5 (visual 18x32, tactile 36x8) keeps
    # every component and trains 3 vmapped seeds at about 20 windows/s even on a loaded machine;
    # with input_downscale=2 a window costs about 3x more (widths 16-128: about 15x more).
    "cpu": ModelConfig(
        resnet_widths=(8, 16, 32, 64),
        resnet_blocks=(2, 2, 2, 2),
        stream_dim=64,
        model_dim=64,
        num_heads=4,
        text_dim=384,
        text_proj_dim=64,
        text_heads=4,
        head_hidden=64,
        input_downscale=5,
        # Modality dropout (not in the paper): trained without it on the default dataset, the
        # network learned each training object's labels from its looks and text, which are the
        # same in every episode of the object, and predicted unseen objects by what they look
        # like (a paper cup as stiff as a mug). Object-level CV on the default dataset: stiffness
        # MAPE 269% without, 120% with it (docs/results_notes.md, "Unseen objects").
        visual_content_dropout=0.5,
        text_dropout=0.5,
    ),
    # One ResNet stage of one block: XLA's compile time grows with the number of layers, and the
    # tests compile the whole model several times.
    "tiny": ModelConfig(
        resnet_widths=(4,),
        resnet_blocks=(1,),
        stream_dim=8,
        model_dim=8,
        num_heads=2,
        text_dim=12,
        text_proj_dim=8,
        text_heads=2,
        head_hidden=8,
        input_downscale=5,
        dropout_rate=0.1,  # so that the tests exercise the per-step keys
    ),
}

TRAIN_PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(),
    # A few hundred steps instead of the paper's tens of thousands: at lr 5e-5 the small model
    # would barely leave its initialisation, so the CPU run uses a larger AdamW lr with a cosine
    # decay, and GradNorm's lr is raised by the same logic (its weights move about lr per step).
    # The tactile streams learn slowly at that budget (a tactile-only network under-fits with
    # 4 windows per episode at lr 1e-3): 6 windows per episode at lr 3e-3 is what fits into
    # heldout.py's 15 minutes on 2 cores with the dataset's generation (BENCHMARKS.md).
    "cpu": TrainConfig(
        learning_rate=3e-3,
        lr_schedule="cosine",
        epochs=6,
        gradnorm_lr=5e-3,
        windows_per_episode=6,
    ),
    # Adam moves a parameter by about lr whatever the size of its gradient, so on gradients that
    # are zero up to rounding (biases in front of a batch norm) it turns float-level differences
    # into lr-sized ones. The tests compare training trajectories (vmapped vs single seeds, sharded
    # vs one device), so the tiny preset damps such updates with a large epsilon.
    "tiny": TrainConfig(
        learning_rate=1e-3, adam_eps=1e-3, batch_size=4, epochs=2, gradnorm_lr=1e-2
    ),
}


def model_preset(name: str, **overrides: Any) -> ModelConfig:
    """The named ModelConfig preset ("paper", "cpu", "tiny") with fields replaced by `overrides`."""
    if name not in MODEL_PRESETS:
        raise ValueError(f"unknown model preset {name!r}; expected one of {tuple(MODEL_PRESETS)}")
    return dataclasses.replace(MODEL_PRESETS[name], **overrides)


def train_preset(name: str, **overrides: Any) -> TrainConfig:
    """The named TrainConfig preset ("paper", "cpu", "tiny") with fields replaced by `overrides`."""
    if name not in TRAIN_PRESETS:
        raise ValueError(f"unknown train preset {name!r}; expected one of {tuple(TRAIN_PRESETS)}")
    return dataclasses.replace(TRAIN_PRESETS[name], **overrides)
