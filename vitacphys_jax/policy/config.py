"""Policy and policy-training configurations, validated, with named presets.

`PolicyConfig` fixes the network (method, transformer sizes, image backbone, property-token
encoding, loss weights); `PolicyTrainConfig` the optimiser, schedule, budget and the noise on the
ground-truth property indices. Presets:

- `paper`: the paper's ACT sizes (d 512, 8 heads, FFN 3200, dropout 0.1, 4 encoder, 4 decoder and
  4 CVAE-encoder layers, latent 32, ResNet-18) with chunk 30 (1 s at 30 Hz; the paper gives no
  chunk) and the last decoder layer's output (as the paper states; see `dec_layer_used`).
- `cpu`: the same structure at d 128 with a narrow one-block-per-stage ResNet on the frame
  pooled to 45x80, and chunk 10 (chosen in closed loop on validation scenes; 1,500 steps of
  batch 16 train in about 5 to 8 min per method on 2 CPU cores).
- `tiny`: for tests (compiles and runs a step in seconds on the CPU).

Use `policy_preset(name, **overrides)` / `policy_train_preset(name, **overrides)`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from vitacphys_jax.config import _choice, _positive_float, _positive_int

METHODS = ("phys", "act", "vitacformer")
DEC_LAYERS_USED = ("last", "first")
UNKNOWN_ENCODINGS = ("token", "zero")
LR_SCHEDULES = ("cosine", "constant")

IMAGE_SHAPE = (90, 160, 3)


def _non_negative_float(name: str, value: Any) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not value >= 0:
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Network and loss of the grasping policy.

    Attributes:
      method: "phys" (ours: ACT + property token), "act" (no property token; no property
        parameters exist) or "vitacformer" (ACT + one tactile token, visual-tactile
        cross-attention in every encoder layer and a future-tactile head).
      d_model, n_heads, ffn_dim, dropout: the DETR post-norm transformer's width, heads, FFN
        hidden width (ReLU) and dropout (on attention weights, residual branches and the FFN).
        d_model must be divisible by 4 (2-D sine positions) and by n_heads.
      enc_layers, dec_layers, cvae_layers: layers of the observation encoder, the action decoder
        and the CVAE (style) encoder.
      latent_dim: width of the CVAE latent z (z = 0 at inference, as in ACT).
      chunk: k, actions predicted per query (30 = 1 s at 30 Hz).
      dec_layer_used: which decoder layer's output feeds the action head: "last" (the paper:
        4 decoder layers, the last one used) or "first" (what the original ACT code and LeRobot
        effectively do: `[0]` of the intermediate outputs, act#25; the later layers then get no
        gradient).
      backbone_widths, backbone_blocks: the image ResNet (`encoders.ResNet`, unpooled, batch norm
        with a "batch_stats" collection); (64, 128, 256, 512) x (2, 2, 2, 2) is ResNet-18, whose
        90x160 input gives a 3x5 map = 15 image tokens.
      image_shape: (H, W, C) of the uint8 wrist RGB frame.
      image_downscale: integer factor of an average pooling of the frame inside the network,
        before the backbone (1: none; must divide H and W). A CPU/test setting: the tiny preset
        pools 90x160 to 18x32.
      proprio_dim, action_dim: 6 proximal hand joints and 6 joint targets.
      unknown_encoding: how the property inputs read before contact. "token" (default): each
        property has an extra "unknown" embedding entry (mass 3, stiffness 10, friction 3), since
        stiffness bin 0 is a real bin. "zero": the paper's literal reading ("the physical-property
        inputs are set to zero"): the three property embeddings (3, 10, 3 entries) are multiplied
        by the contact flag, so before contact they are zero vectors.
      tactile_history: H, frames of the tactile window (vitacformer; 18 = 0.6 s, ViTacFormer's).
      tactile_dim: features per tactile frame (36 = 18 summary values, absolute and relative to
        the window's first frame).
      kl_weight, tactile_weight: weights of the KL term (ACT: 10) and of the future-tactile L1
        (vitacformer; ViTacFormer: 1). The action L1 has weight 1.
    """

    method: str = "phys"
    d_model: int = 512
    n_heads: int = 8
    ffn_dim: int = 3200
    dropout: float = 0.1
    enc_layers: int = 4
    dec_layers: int = 4
    cvae_layers: int = 4
    latent_dim: int = 32
    chunk: int = 30
    dec_layer_used: str = "last"
    backbone_widths: tuple[int, ...] = (64, 128, 256, 512)
    backbone_blocks: tuple[int, ...] = (2, 2, 2, 2)
    image_shape: tuple[int, int, int] = IMAGE_SHAPE
    image_downscale: int = 1
    proprio_dim: int = 6
    action_dim: int = 6
    unknown_encoding: str = "token"
    tactile_history: int = 18
    tactile_dim: int = 36
    kl_weight: float = 10.0
    tactile_weight: float = 1.0

    def __post_init__(self):
        _choice("method", self.method, METHODS)
        _choice("dec_layer_used", self.dec_layer_used, DEC_LAYERS_USED)
        _choice("unknown_encoding", self.unknown_encoding, UNKNOWN_ENCODINGS)
        for name in (
            "d_model",
            "n_heads",
            "ffn_dim",
            "enc_layers",
            "dec_layers",
            "cvae_layers",
            "latent_dim",
            "chunk",
            "image_downscale",
            "proprio_dim",
            "action_dim",
            "tactile_history",
            "tactile_dim",
        ):
            _positive_int(name, getattr(self, name))
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by n_heads={self.n_heads}")
        if self.d_model % 4:
            raise ValueError(
                f"d_model={self.d_model} must be divisible by 4 (2-D sine position embedding)"
            )
        if not isinstance(self.dropout, (int, float)) or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout!r}")
        if not isinstance(self.backbone_widths, tuple) or not self.backbone_widths:
            raise ValueError(
                f"backbone_widths must be a non-empty tuple, got {self.backbone_widths!r}"
            )
        if not isinstance(self.backbone_blocks, tuple) or len(self.backbone_blocks) != len(
            self.backbone_widths
        ):
            raise ValueError(
                f"backbone_blocks must be a tuple as long as backbone_widths "
                f"({len(self.backbone_widths)}), got {self.backbone_blocks!r}"
            )
        for i, w in enumerate(self.backbone_widths):
            _positive_int(f"backbone_widths[{i}]", w)
        for i, b in enumerate(self.backbone_blocks):
            _positive_int(f"backbone_blocks[{i}]", b)
        if (
            not isinstance(self.image_shape, tuple)
            or len(self.image_shape) != 3
            or any(not isinstance(s, int) or s < 1 for s in self.image_shape)
        ):
            raise ValueError(
                f"image_shape must be a tuple of three positive ints, got {self.image_shape!r}"
            )
        h, w = self.image_shape[:2]
        if h % self.image_downscale or w % self.image_downscale:
            raise ValueError(
                f"image_downscale={self.image_downscale} must divide the frame size {h}x{w}"
            )
        _non_negative_float("kl_weight", self.kl_weight)
        _non_negative_float("tactile_weight", self.tactile_weight)

    @property
    def uses_props(self) -> bool:
        """Whether the network reads batch["props"] (and has property parameters)."""
        return self.method == "phys"

    @property
    def uses_tactile(self) -> bool:
        """Whether the network reads batch["tactile"] and predicts "tactile_next"."""
        return self.method == "vitacformer"

    @property
    def image_grid(self) -> tuple[int, int]:
        """(h, w) of the backbone's feature map: the image tokens are h * w."""
        h, w = (s // self.image_downscale for s in self.image_shape[:2])
        h, w = _conv_out(h), _conv_out(w)  # stem, stride 2
        h, w = _conv_out(h), _conv_out(w)  # max pool, stride 2
        for _ in self.backbone_widths[1:]:  # one stride-2 block per later stage
            h, w = _conv_out(h), _conv_out(w)
        return h, w

    @property
    def num_tokens(self) -> int:
        """Tokens of the observation encoder: latent, proprio, (4 property | 1 tactile), image."""
        extra = 2 + (4 if self.uses_props else 0) + (1 if self.uses_tactile else 0)
        h, w = self.image_grid
        return extra + h * w


def _conv_out(n: int) -> int:
    """Output length of a stride-2 3x3 (or 7x7 with padding 3) layer on n: ceil(n / 2)."""
    return (n - 1) // 2 + 1


@dataclasses.dataclass(frozen=True)
class PolicyTrainConfig:
    """Optimisation of the policy.

    Attributes:
      learning_rate: AdamW peak learning rate (ACT/LeRobot: 1e-5 at batch 8; ViTacFormer 1e-4 at
        batch 16).
      weight_decay: AdamW decoupled weight decay on kernels and embeddings (ndim >= 2), as in the
        predictor's optimiser.
      adam_eps: AdamW's epsilon.
      grad_clip: global-norm clipping of the gradient (LeRobot: 10).
      batch_size: frames per step and seed.
      steps: training steps (the schedule's length; the same for all methods).
      warmup_steps: linear warm-up from 0 to the peak (must be < steps).
      lr_schedule: "cosine" (warm-up then cosine decay to 0 at `steps`) or "constant" (warm-up
        then constant).
      sigma_mass, sigma_stiffness, sigma_friction: std of the Gaussian noise added to the
        ground-truth mass class, stiffness bin and friction class indices before rounding and
        clipping (`property_token.perturb`); 0 disables it.
    """

    learning_rate: float = 1e-4
    weight_decay: float = 1e-4
    adam_eps: float = 1e-8
    grad_clip: float = 10.0
    batch_size: int = 64
    steps: int = 50_000
    warmup_steps: int = 1_000
    lr_schedule: str = "cosine"
    sigma_mass: float = 0.5
    sigma_stiffness: float = 1.0
    sigma_friction: float = 0.5

    def __post_init__(self):
        _positive_float("learning_rate", self.learning_rate)
        _positive_float("adam_eps", self.adam_eps)
        _positive_float("grad_clip", self.grad_clip)
        _non_negative_float("weight_decay", self.weight_decay)
        for name in ("batch_size", "steps"):
            _positive_int(name, getattr(self, name))
        if (
            not isinstance(self.warmup_steps, int)
            or isinstance(self.warmup_steps, bool)
            or not 0 <= self.warmup_steps < self.steps
        ):
            raise ValueError(
                f"warmup_steps must be an int in [0, steps={self.steps}), got {self.warmup_steps!r}"
            )
        _choice("lr_schedule", self.lr_schedule, LR_SCHEDULES)
        for name in ("sigma_mass", "sigma_stiffness", "sigma_friction"):
            _non_negative_float(name, getattr(self, name))

    @property
    def sigmas(self) -> tuple[float, float, float]:
        """(mass, stiffness bin, friction) noise stds, in index units."""
        return (self.sigma_mass, self.sigma_stiffness, self.sigma_friction)


POLICY_PRESETS: dict[str, PolicyConfig] = {
    "paper": PolicyConfig(),
    "cpu": PolicyConfig(
        d_model=128,
        n_heads=4,
        ffn_dim=512,
        enc_layers=4,
        dec_layers=4,
        cvae_layers=4,
        latent_dim=32,
        backbone_widths=(16, 32, 64, 128),
        backbone_blocks=(1, 1, 1, 1),
        # 45x80: the backbone's cost on 2 CPU cores falls by about 4x; a 2x3 map of 6 tokens.
        image_downscale=2,
        # Chosen on validation scenes (results/policy-sweep-chunk-cpu, docs/policy.md): chunk
        # 10 grasped cleanly more often than 30 (paired over 40 objects) and 60.
        chunk=10,
    ),
    # Sized for compile time (XLA's grows with the number of layers, and the tests compile the
    # train step): one layer of each transformer, one ResNet stage of one block on the frame
    # pooled by 5 (18x32 -> a 5x8 map, 40 image tokens). No dropout: on the CPU its random bits
    # add about a third to the train step's compile time (the "latent" reparameterisation still
    # exercises the per-step keys). Tests of dec_layer_used override dec_layers.
    "tiny": PolicyConfig(
        d_model=32,
        n_heads=2,
        ffn_dim=64,
        dropout=0.0,
        enc_layers=1,
        dec_layers=1,
        cvae_layers=1,
        latent_dim=8,
        chunk=4,
        backbone_widths=(8,),
        backbone_blocks=(1,),
        image_downscale=5,
        tactile_history=4,
    ),
}

POLICY_TRAIN_PRESETS: dict[str, PolicyTrainConfig] = {
    # GPU recipe of policy_design.md 4.3: batch 64, lr 1e-4 with warm-up and cosine, 50k steps.
    "paper": PolicyTrainConfig(),
    "cpu": PolicyTrainConfig(learning_rate=3e-4, batch_size=16, steps=1_500, warmup_steps=100),
    "tiny": PolicyTrainConfig(learning_rate=1e-3, batch_size=4, steps=100, warmup_steps=0),
}


def policy_preset(name: str, **overrides: Any) -> PolicyConfig:
    """The named PolicyConfig preset ("paper", "cpu", "tiny") with fields replaced by overrides."""
    if name not in POLICY_PRESETS:
        raise ValueError(f"unknown policy preset {name!r}; expected one of {tuple(POLICY_PRESETS)}")
    return dataclasses.replace(POLICY_PRESETS[name], **overrides)


def policy_train_preset(name: str, **overrides: Any) -> PolicyTrainConfig:
    """The named PolicyTrainConfig preset ("paper", "cpu", "tiny") with fields replaced."""
    if name not in POLICY_TRAIN_PRESETS:
        raise ValueError(
            f"unknown policy train preset {name!r}; expected one of {tuple(POLICY_TRAIN_PRESETS)}"
        )
    return dataclasses.replace(POLICY_TRAIN_PRESETS[name], **overrides)
