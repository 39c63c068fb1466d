"""The streaming predictor of deployment: one 30 Hz frame in, the voted physical properties out.

The paper runs ViTacPhys online on the rig: a pre-contact text prior computed once, then, from
detected contact on, a prediction at every frame from the padded 30-frame queue (15 frames
sampled at stride 2, 14 flow fields), with cumulative temporal voting; the voted classes feed
the grasping policy's property token. Here that loop is a pure step,

    state = init(text_LD, text_mask_L, config, predict)
    state, outputs = update(variables, state, frame, predict=predict, config=config)

jittable (`make_step`) and vmappable over trials (state and frame with a leading axis,
variables shared): the same step drives a real rig, the replay of a recorded episode
(experiments/replay.py) and batched closed-loop rollouts.

Two paths give the same predictions; the state picks one (`init`'s predict):
- feature cache (a `FeaturePredict`: `inference.make_predict`'s or `load_predictor`'s predict,
  or `onnx_export.OnnxFeaturePredict`, the same two pieces on onnxruntime).
  Each tick brings one new frame and one new flow pair, and the model's per-step streams
  (a ResNet and a projection per frame or flow field, batch norms on running statistics) see
  one step at a time, so each frame and each pair is encoded once, at its tick, and its
  features are kept; the rest of the network (the joint projections, GRUs, attentions, text,
  heads) runs on the window's 14 + 14 cached steps. Per tick that is 1 frame and 1 pair through
  each modality's ResNets instead of 14 and 14.
- whole window (None, or a predict of windows only: `onnx_export.onnx_predict`, a jitted or
  wrapped function): the frame and flow rings, and `predict(variables, window(state))` every
  tick, every frame and flow of the window re-encoded.

Per frame (`Frame`: wrist RGB `(90, 160, 3)` uint8, the stacked tactile maps `(180, 40)` uint8,
a timestamp in float32 seconds):

1. contact: `vitacphys_jax.contact.update`, the detector the dataset generator applies offline;
   its onset frame is the contact index c (the frame at which it fires, never an earlier one).
2. queue: the window ending at frame t >= c is exactly `vitacphys_jax.windows`' offline one:
   sampled frames s_j = max(t - 28 + 2j, c), j = 0..14, and flow_j joining s_j and s_{j+1}:
   pair (a, a+2) for a = t - 28 + 2j >= c, (c, c+1) for a = c - 1, zero flow below. Every index
   is in [t - 28, t]. Whole window: the frame enters a 30-slot ring (frame i at slot i % 30).
   Feature cache: its content features (those of the model's content streams) enter a 30-slot
   feature ring at slot i % 30, from contact on (a window reads frames >= c only, so nothing
   is encoded before contact); the raw frame goes to a 2-slot ring, which is all the next flow
   pair reads (frame t-2, or c = t-1). The window's content steps are the features of s_1..s_14
   (the model never encodes s_0's content).
3. flow: only the newest pair is computed, (t-2, t) once t >= c + 2, (c, c+1) at t = c + 1; pair
   (e-2, e) stays in a 28-slot ring at slot e % 28 (a window reads pair ends t-26..t), (c, c+1)
   in its own slot: the flow fields (whole window) or their motion features (feature cache).
   With the cache, the zero flow's motion features (the window's steps before c + 1) are those
   encoded at the contact frame itself, which brings no pair: its flow is zero. With the cache
   only the flows the model's motion streams read are computed (`no_visual_flow`: the pads'
   pair only); without a motion stream, none.
   The flow is OpenCV's Farneback on the host (`vitacphys_jax.flow`, the same
   function and parameters as the training data's flow cache), called through
   `jax.pure_callback` with `vmap_method="broadcast_all"`: under vmap the host gets the whole
   batch of trials in one call and computes only the rows that need a pair this frame.
   That is the default (`StreamConfig.flow_backend="host"`): bit for bit the training data's
   flow, and one pair costs a few milliseconds on one CPU core (BENCHMARKS.md, "Deployment
   latency"), well inside a 33 ms tick. On an accelerator the callback is the tick's bottleneck
   (the frames go to the host and back), so `flow_backend="device"` computes the same
   algorithm in JAX inside the compiled step (`vitacphys_jax.farneback`, equal to OpenCV's to
   float32 rounding: tests/test_farneback.py).
4. prediction from contact on (skipped, under jit without vmap, before contact; under vmap it
   runs and is masked): feature cache, `predict.encode_step` on the new frame and pair, then
   `predict.from_features` on the window's gathered features (`window_features`); whole window,
   `predict(variables, window)` with a window batch of one.
5. voting over the frames since contact (cumulative, never reset within an episode), for the
   first `StreamConfig.vote_frames` of them (30: the windows the predictor was trained on):
   - mass and friction class: the majority of the per-frame classes; a tie goes to the tied class
     of the highest mean probability (then to the lower class);
   - stiffness N/mm: the geometric mean of the per-frame predictions (the mean of their logs:
     the model regresses log-stiffness, and the mean needs O(1) state over an unbounded stream,
     which a median does not);
   - stiffness bin (0..9, `StreamConfig.stiffness_edges`, the dataset ontology's quantile edges):
     the majority of the per-frame bins; a tie goes to the bin of the voted stiffness if it is
     among the tied, else to the lower bin;
   - probabilities: the mean of the per-frame probabilities.
   `outputs.props` is the policy's property token `[c, mass, stiffness bin, friction]`
   (`vitacphys_jax.policy.property_token.indices`: UNKNOWN before contact).

State per trial (what a vmapped closed loop multiplies by its batch): whole window, about 4 MB
(frames 1.5 MB, flows 2.5 MB float16); feature cache, 100 kB of raw frames and S features of
4 bytes (float32) in 30 slots per stream (28 + 2 for a motion stream), 250 kB for the `paper`
preset's four streams of S = 512.
The cached and window paths agree to float32 rounding (the parity tests:
tests/test_stream_feature_cache.py).

The text prior is an input of `init`: features `(257, D)` float16 and mask `(257,)` bool of the
pre-contact description, computed once before contact with the same machinery as the training
data (a describer on the five pre-contact frames, `data_pipeline.describers.make_describer`,
then `vitacphys_jax.text.encode_texts` with the run's encoder); see docs/deployment.md.

Bad input is refused on the host before the pure step runs: `check_frame(state, frame)` raises a
ValueError naming the field and what was expected (shape, dtype, NaN, a timestamp not after the
previous one); `make_checked_step` wraps a step with it. The state is an immutable pytree, so a
refused frame leaves it as it was.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import itertools
import os
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vitacphys_jax import contact, farneback
from vitacphys_jax.flow import DEFAULT_FLOW, FlowConfig, rgb_pair_flow, tactile_pair_flow, to_gray
from vitacphys_jax.ontology import N_CLASSES, N_STIFFNESS_BINS, classify
from vitacphys_jax.policy import property_token
from vitacphys_jax.windows import (
    N_FLOWS,
    N_SAMPLED,
    QUEUE_LEN,
    RGB_HW3,
    STRIDE,
    TACTILE_HW,
    TEXT_LEN,
)

FRAME_SLOTS = QUEUE_LEN  # frame i at slot i % 30; a window reads frames t-28..t
# Pair (e-2, e) at slot e % 28: a window reads pair ends t-26..t (27 of them).
FLOW_SLOTS = 2 * N_FLOWS
# With the feature cache the raw frames serve the flow alone: the new pair starts at t-2 or, at
# t = c+1, at c = t-1, so frames t-2 and t-1 are all it reads.
CACHED_FRAME_SLOTS = STRIDE
RGB_FLOW_SHAPE = (*RGB_HW3[:2], 2)
TACTILE_FLOW_SHAPE = (*TACTILE_HW, 2)
PREDICTION_KEYS = ("mass_class", "friction_class", "mass_probs", "friction_probs", "stiffness")

Predict = Callable[[Any, Mapping[str, jax.Array]], Mapping[str, jax.Array]]


@runtime_checkable
class FeaturePredict(Protocol):
    """A predict that the stream can cache per-step features for
    (`vitacphys_jax.inference.ModelPredict`, what `make_predict` and `load_predictor` give).

    streams: the stream names (`ModelConfig.streams`); feature_dim: S; feature_dtype: their
    dtype. encode_step(variables, step) -> {stream: (B, S)} for the streams whose input is in
    step (rgb `(B, 90, 160, 3)`, tactile `(B, 180, 40, 1)` uint8, rgb_flow `(B, 90, 160, 2)`,
    tactile_flow `(B, 180, 40, 2)`); from_features(variables, {stream: (B, 14, S)}, text
    `(B, 257, D)`, text_mask `(B, 257)`) -> the predictions of `predict(variables, window)`.
    """

    streams: tuple[str, ...]
    feature_dim: int
    feature_dtype: Any

    def __call__(self, variables: Any, batch: Mapping[str, jax.Array]) -> Mapping: ...

    def encode_step(self, variables: Any, step: Mapping[str, jax.Array]) -> Mapping: ...

    def from_features(
        self, variables: Any, stream_features: Mapping, text: Any, text_mask: Any
    ) -> Mapping: ...


@dataclasses.dataclass(frozen=True)
class StreamConfig:
    """stiffness_edges: the 9 interior stiffness bin edges in N/mm (the dataset's
    `Ontology.stiffness_edges`). contact: the onset detector. flow: the Farneback parameters
    (the training data's, `vitacphys_jax.flow.DEFAULT_FLOW`). vote_frames: how many frames from
    contact on vote (None: every frame while the stream runs). flow_backend: "host" (OpenCV
    through a host callback, bit for bit the training data's flow) or "device"
    (`vitacphys_jax.farneback`, the same algorithm in JAX inside the compiled step; equal to
    OpenCV's to float32 rounding, so a float16 field differs in its last bit in rare pixels).

    Why a vote horizon: the predictor is trained on windows that end within the 30 frames after
    contact (each episode keeps 30 post-contact frames), so a window ending later - the lift and
    the 5-s hold of a whole grasping trial - is an input it never saw, and over a trial of 240
    frames those would cast seven votes in eight. From frame c + vote_frames on, the per-frame
    prediction still runs and is reported, but the vote stays as it was.
    """

    stiffness_edges: tuple[float, ...]
    contact: contact.ContactConfig = dataclasses.field(default_factory=contact.ContactConfig)
    flow: FlowConfig = DEFAULT_FLOW
    vote_frames: int | None = QUEUE_LEN
    flow_backend: str = "host"

    def __post_init__(self):
        if self.flow_backend not in FLOW_BACKENDS:
            raise ValueError(
                f"StreamConfig: flow_backend must be one of {FLOW_BACKENDS}, got "
                f"{self.flow_backend!r}"
            )
        if self.vote_frames is not None and (
            not isinstance(self.vote_frames, int) or self.vote_frames < 1
        ):
            raise ValueError(
                f"StreamConfig: vote_frames must be a positive number of frames or None, got "
                f"{self.vote_frames!r}"
            )
        edges = tuple(float(e) for e in self.stiffness_edges)
        if len(edges) != N_STIFFNESS_BINS - 1 or any(a > b for a, b in itertools.pairwise(edges)):
            raise ValueError(
                f"StreamConfig: stiffness_edges must be {N_STIFFNESS_BINS - 1} non-decreasing "
                f"values in N/mm, got {self.stiffness_edges}"
            )
        object.__setattr__(self, "stiffness_edges", edges)

    @classmethod
    def from_ontology(cls, ontology, **fields) -> StreamConfig:
        """The config of a dataset's `vitacphys_jax.ontology.Ontology`."""
        return cls(stiffness_edges=tuple(ontology.stiffness_edges), **fields)


class Frame(NamedTuple):
    """One 30 Hz frame: rgb `(90, 160, 3)` uint8, tactile `(180, 40)` uint8 (thumb, index,
    middle stacked on H), timestamp `()` float32 seconds (increasing; relative to the episode's
    start, so that float32 keeps millisecond resolution). Leading axes for vmapped trials."""

    rgb: Any
    tactile: Any
    timestamp: Any


@struct.dataclass
class FeatureRings:
    """The cached stream's per-step encoder features, S = feature_dim wide in the model's
    compute dtype, by stream name (the model's content streams in `content`, motion streams in
    the other three; a removed stream has no entry).

    content `(30, S)`: frame i's content features at slot i % 30 (written from contact on: a
    window reads frames >= c only). motion `(28, S)`: pair (e-2, e)'s motion features at slot
    e % 28; motion_first `(S,)`: pair (c, c+1)'s; motion_zero `(S,)`: a zero flow field's (the
    steps of a window before c+1), encoded at the contact frame, which brings no pair.
    """

    content: dict[str, jax.Array]
    motion: dict[str, jax.Array]
    motion_first: dict[str, jax.Array]
    motion_zero: dict[str, jax.Array]


@struct.dataclass
class StreamState:
    """Everything the step carries. Frame, flow and feature rings as in the module docstring.

    onset: the contact detector's state (onset.t = frames seen, onset.onset = c or -1).
    text `(257, D)` float16, text_mask `(257,)` bool;
    mass_votes, friction_votes `(3,)`, bin_votes `(10,)` int32; mass_prob_sum,
    friction_prob_sum `(3,)` float32; log_stiffness_sum `()` float32; n_votes `()` int32;
    last_timestamp `()` float32 (-inf before the first frame).

    Without the feature cache (`features` None): rgb_ring `(30, 90, 160, 3)` uint8,
    tactile_ring `(30, 180, 40)` uint8 (frame i at slot i % 30); rgb_flow_ring
    `(28, 90, 160, 2)`, tactile_flow_ring `(28, 180, 40, 2)` float16 (pair (e-2, e) at slot
    e % 28); rgb_flow_first `(90, 160, 2)`, tactile_flow_first `(180, 40, 2)` float16 (pair
    (c, c+1)).
    With it (`features` a `FeatureRings`): rgb_ring `(2, 90, 160, 3)`, tactile_ring
    `(2, 180, 40)` uint8 (frames t-2 and t-1, for the next flow pair); the flow rings None.
    """

    onset: contact.OnsetState
    rgb_ring: jax.Array
    tactile_ring: jax.Array
    rgb_flow_ring: jax.Array | None
    tactile_flow_ring: jax.Array | None
    rgb_flow_first: jax.Array | None
    tactile_flow_first: jax.Array | None
    features: FeatureRings | None
    text: jax.Array
    text_mask: jax.Array
    mass_votes: jax.Array
    friction_votes: jax.Array
    bin_votes: jax.Array
    mass_prob_sum: jax.Array
    friction_prob_sum: jax.Array
    log_stiffness_sum: jax.Array
    n_votes: jax.Array
    last_timestamp: jax.Array


class StreamOutputs(NamedTuple):
    """What a step returns (leading axes as the state's).

    frame_index, contact_index (-1 before contact), n_votes `()` int32; in_contact, valid `()`
    bool (valid: a prediction was made this frame, i.e. in contact); timestamp `()` float32.
    This frame's prediction (zeros before contact): mass_class, friction_class, stiffness_bin
    `()` int32, stiffness `()` float32 N/mm, mass_probs, friction_probs `(3,)` float32.
    Voted over the frames since contact: voted_mass_class, voted_friction_class,
    voted_stiffness_bin `()` int32, voted_stiffness `()` float32 N/mm (NaN before contact),
    voted_mass_probs, voted_friction_probs `(3,)` float32 (means of the per-frame ones).
    props `(4,)` int32: the policy's property token [contact, mass, stiffness bin, friction].
    """

    frame_index: jax.Array
    contact_index: jax.Array
    n_votes: jax.Array
    in_contact: jax.Array
    valid: jax.Array
    timestamp: jax.Array
    mass_class: jax.Array
    friction_class: jax.Array
    stiffness_bin: jax.Array
    stiffness: jax.Array
    mass_probs: jax.Array
    friction_probs: jax.Array
    voted_mass_class: jax.Array
    voted_friction_class: jax.Array
    voted_stiffness_bin: jax.Array
    voted_stiffness: jax.Array
    voted_mass_probs: jax.Array
    voted_friction_probs: jax.Array
    props: jax.Array


# ------------------------------------------------------------------------------------ state


def init(text_LD, text_mask_L, config: StreamConfig, predict: Predict | None = None) -> StreamState:
    """The state before an episode's first frame.

    text_LD `(257, D)` float16 and text_mask_L `(257,)` bool: the episode's pre-contact text
    features (see the module docstring); for a model without text, zeros and a mask of False.
    predict: the predict the state will be stepped with. A `FeaturePredict` (`make_predict`'s,
    `load_predictor`'s) gets the feature cache: the state keeps per-step encoder features and
    the step encodes each frame and flow pair once. None, or a predict of whole windows only
    (`onnx_export.onnx_predict`, a wrapped or jitted function), gets the frame and flow rings,
    and every step runs the predict on the whole window.
    """
    text_LD = jnp.asarray(text_LD, jnp.float16)
    text_mask_L = jnp.asarray(text_mask_L, bool)
    if text_LD.ndim != 2 or text_LD.shape[0] != TEXT_LEN or text_mask_L.shape != (TEXT_LEN,):
        raise ValueError(
            f"text must be ({TEXT_LEN}, D) and text_mask ({TEXT_LEN},), got "
            f"{tuple(text_LD.shape)} and {tuple(text_mask_L.shape)}"
        )
    common = {
        "onset": contact.init(config.contact),
        "text": text_LD,
        "text_mask": text_mask_L,
        "mass_votes": jnp.zeros((N_CLASSES,), jnp.int32),
        "friction_votes": jnp.zeros((N_CLASSES,), jnp.int32),
        "bin_votes": jnp.zeros((N_STIFFNESS_BINS,), jnp.int32),
        "mass_prob_sum": jnp.zeros((N_CLASSES,), jnp.float32),
        "friction_prob_sum": jnp.zeros((N_CLASSES,), jnp.float32),
        "log_stiffness_sum": jnp.zeros((), jnp.float32),
        "n_votes": jnp.zeros((), jnp.int32),
        "last_timestamp": jnp.full((), -jnp.inf, jnp.float32),
    }
    if isinstance(predict, FeaturePredict):
        _check_cacheable(predict)

        content, motion = _split_streams(predict)

        def zeros(streams, *lead):
            shape = (*lead, predict.feature_dim)
            return {s: jnp.zeros(shape, predict.feature_dtype) for s in streams}

        return StreamState(
            rgb_ring=jnp.zeros((CACHED_FRAME_SLOTS, *RGB_HW3), jnp.uint8),
            tactile_ring=jnp.zeros((CACHED_FRAME_SLOTS, *TACTILE_HW), jnp.uint8),
            rgb_flow_ring=None,
            tactile_flow_ring=None,
            rgb_flow_first=None,
            tactile_flow_first=None,
            features=FeatureRings(
                content=zeros(content, FRAME_SLOTS),
                motion=zeros(motion, FLOW_SLOTS),
                motion_first=zeros(motion),
                motion_zero=zeros(motion),
            ),
            **common,
        )
    return StreamState(
        rgb_ring=jnp.zeros((FRAME_SLOTS, *RGB_HW3), jnp.uint8),
        tactile_ring=jnp.zeros((FRAME_SLOTS, *TACTILE_HW), jnp.uint8),
        rgb_flow_ring=jnp.zeros((FLOW_SLOTS, *RGB_FLOW_SHAPE), jnp.float16),
        tactile_flow_ring=jnp.zeros((FLOW_SLOTS, *TACTILE_FLOW_SHAPE), jnp.float16),
        rgb_flow_first=jnp.zeros(RGB_FLOW_SHAPE, jnp.float16),
        tactile_flow_first=jnp.zeros(TACTILE_FLOW_SHAPE, jnp.float16),
        features=None,
        **common,
    )


def _split_streams(predict: FeaturePredict) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(content streams, motion streams) of the predict's model."""
    content = tuple(s for s in predict.streams if s.endswith("_content"))
    motion = tuple(s for s in predict.streams if s.endswith("_motion"))
    return content, motion


def _check_cacheable(predict: FeaturePredict) -> None:
    """Refuse a model whose steps the stream cannot encode from its frames."""
    cfg = getattr(predict, "model_cfg", None)
    if cfg is not None and cfg.pooled_inputs:
        # The stream holds full-size frames; pooled_inputs is a training loop's setting.
        raise ValueError(
            "the stream feeds full-size frames, and this model config has pooled_inputs=True "
            "(a training setting): stream dataclasses.replace(model_cfg, pooled_inputs=False), "
            "the same parameters"
        )


# ------------------------------------------------------------------------------ host flow


FLOW_KINDS = ("rgb", "tactile")
MOTION_STREAM_OF = {"rgb": "visual_motion", "tactile": "tactile_motion"}  # the stream each feeds
FLOW_BACKENDS = ("host", "device")


def _host_pair_flow(
    prev_rgb, next_rgb, prev_tactile, next_tactile, needed, *, config, kinds=FLOW_KINDS
):
    """NumPy side of `pair_flow`: rows where `needed` get Farneback of the `kinds` asked for,
    the others zeros."""
    needed = np.asarray(needed, bool)
    lead = needed.shape
    rgb_flow = np.zeros((*lead, *RGB_FLOW_SHAPE), np.float16)
    tactile_flow = np.zeros((*lead, *TACTILE_FLOW_SHAPE), np.float16)
    prev_rgb = np.asarray(prev_rgb).reshape(-1, *RGB_HW3)
    next_rgb = np.asarray(next_rgb).reshape(-1, *RGB_HW3)
    prev_tactile = np.asarray(prev_tactile).reshape(-1, *TACTILE_HW)
    next_tactile = np.asarray(next_tactile).reshape(-1, *TACTILE_HW)
    rgb_rows = rgb_flow.reshape(-1, *RGB_FLOW_SHAPE)
    tactile_rows = tactile_flow.reshape(-1, *TACTILE_FLOW_SHAPE)

    def one_row(i):
        if "rgb" in kinds:
            rgb_rows[i] = rgb_pair_flow(to_gray(prev_rgb[i]), to_gray(next_rgb[i]), config)
        if "tactile" in kinds:
            tactile_rows[i] = tactile_pair_flow(prev_tactile[i], next_tactile[i], config)

    rows = np.flatnonzero(needed.reshape(-1))
    if len(rows) > 1:
        # Under vmap this call carries every trial's pair of the frame (256 in a closed-loop
        # batch, about 1 s on one core); OpenCV releases the GIL, so threads spread the rows over
        # the host's cores. Each row writes only its own slices: the result does not depend on
        # the order in which they finish.
        list(_flow_threads().map(one_row, rows))
    else:
        for i in rows:
            one_row(i)
    return rgb_flow, tactile_flow


@functools.lru_cache(maxsize=1)
def _flow_threads() -> concurrent.futures.ThreadPoolExecutor:
    """One pool per process for the host flow, as wide as the cores this process may use."""
    return concurrent.futures.ThreadPoolExecutor(
        max_workers=len(os.sched_getaffinity(0)), thread_name_prefix="stream-flow"
    )


def pair_flow(
    prev_rgb,
    next_rgb,
    prev_tactile,
    next_tactile,
    needed,
    config: FlowConfig,
    *,
    host=None,
    kinds: tuple[str, ...] = FLOW_KINDS,
    backend: str = "host",
):
    """Farneback flow of one frame pair per trial, on the host or the device (jittable,
    vmappable).

    prev_rgb, next_rgb `(..., 90, 160, 3)` uint8; prev_tactile, next_tactile `(..., 180, 40)`
    uint8; needed `(...)` bool (rows without a pair this frame get zeros, uncomputed).
    Returns rgb_flow `(..., 90, 160, 2)` and tactile_flow `(..., 180, 40, 2)` float16, equal to
    `data_pipeline.flow_cache.compute_episode_flow`'s for the same frames. host: the NumPy
    function called with the batch (default `_host_pair_flow`; tests wrap it to count calls).
    kinds: the flows computed, of FLOW_KINDS ("rgb", "tactile"); the other comes back zero (a
    model without a visual motion stream needs no wrist-image Farneback). backend: "host"
    (OpenCV, see the module docstring) or "device" (`vitacphys_jax.farneback`; `host` unused).
    """
    lead = jnp.shape(needed)
    shapes = (
        jax.ShapeDtypeStruct((*lead, *RGB_FLOW_SHAPE), jnp.float16),
        jax.ShapeDtypeStruct((*lead, *TACTILE_FLOW_SHAPE), jnp.float16),
    )
    unknown = set(kinds) - set(FLOW_KINDS)
    if unknown:
        raise ValueError(f"pair_flow: kinds {sorted(unknown)} not in {FLOW_KINDS}")
    if backend not in FLOW_BACKENDS:
        raise ValueError(f"pair_flow: backend {backend!r} not in {FLOW_BACKENDS}")
    if backend == "device":
        return _device_pair_flow(
            prev_rgb, next_rgb, prev_tactile, next_tactile, needed, config, tuple(kinds)
        )
    return jax.pure_callback(
        functools.partial(host or _host_pair_flow, config=config, kinds=tuple(kinds)),
        shapes,
        prev_rgb,
        next_rgb,
        prev_tactile,
        next_tactile,
        needed,
        vmap_method="broadcast_all",
    )


def _device_pair_flow(prev_rgb, next_rgb, prev_tactile, next_tactile, needed, config, kinds):
    """`pair_flow` on the device: per trial a `lax.cond` on `needed` (a select under vmap,
    where every trial of the batch computes its pair)."""
    zero_rgb = jnp.zeros(RGB_FLOW_SHAPE, jnp.float16)
    zero_tactile = jnp.zeros(TACTILE_FLOW_SHAPE, jnp.float16)

    def one(a, b, x, y, n):
        def compute():
            rf = farneback.rgb_pair_flow(a, b, config) if "rgb" in kinds else zero_rgb
            tf = farneback.tactile_pair_flow(x, y, config) if "tactile" in kinds else zero_tactile
            return rf, tf

        return jax.lax.cond(n, compute, lambda: (zero_rgb, zero_tactile))

    fn = one
    for _ in jnp.shape(needed):
        fn = jax.vmap(fn)
    return fn(prev_rgb, next_rgb, prev_tactile, next_tactile, jnp.asarray(needed, bool))


# --------------------------------------------------------------------------- pure steps


class _Taken(NamedTuple):
    """What `_take_frame` hands on: the frame as the step's dtypes, the newest flow pair
    (None when not computed; zeros in rows without a pair) and which pair it is."""

    rgb: jax.Array
    tactile: jax.Array
    rgb_flow: jax.Array | None
    tactile_flow: jax.Array | None
    stride_pair: jax.Array
    first_pair: jax.Array


def _take_frame(
    state: StreamState, frame: Frame, config: StreamConfig, *, flows=FLOW_KINDS
) -> tuple[StreamState, _Taken]:
    """The frame into the contact detector and the raw frame ring, and the newest flow pair on
    the host (the `flows` of FLOW_KINDS; none: no host call). The flow and feature rings are the
    caller's."""
    rgb = jnp.asarray(frame.rgb, jnp.uint8)
    tactile = jnp.asarray(frame.tactile, jnp.uint8)
    onset, in_contact = contact.update(state.onset, tactile, config.contact)
    t, c = state.onset.t, onset.onset
    # The newest pair ends at t: (t-2, t) once it lies after contact, (c, c+1) at t = c + 1.
    stride_pair = in_contact & (t - STRIDE >= c)
    first_pair = in_contact & (t == c + 1)
    slots = state.rgb_ring.shape[0]  # 30, or 2 with the feature cache
    prev = jnp.where(stride_pair, t - STRIDE, c) % slots
    rgb_flow = tactile_flow = None
    if flows:
        rgb_flow, tactile_flow = pair_flow(
            state.rgb_ring[prev],
            rgb,
            state.tactile_ring[prev],
            tactile,
            stride_pair | first_pair,
            config.flow,
            kinds=tuple(flows),
            backend=config.flow_backend,
        )
    state = state.replace(
        onset=onset,
        rgb_ring=state.rgb_ring.at[t % slots].set(rgb),
        tactile_ring=state.tactile_ring.at[t % slots].set(tactile),
        last_timestamp=jnp.asarray(frame.timestamp, jnp.float32),
    )
    return state, _Taken(rgb, tactile, rgb_flow, tactile_flow, stride_pair, first_pair)


def advance(state: StreamState, frame: Frame, config: StreamConfig) -> StreamState:
    """Take one frame into the queue, the contact detector and the flow rings (no prediction).
    For a state without the feature cache (a cached state's rings are written by `update`,
    which has the model)."""
    if state.features is not None:
        raise ValueError(
            "advance takes a state without the feature cache (its rings need the model): step a "
            "feature-cache state with update, or init it without predict"
        )
    t = state.onset.t
    state, new = _take_frame(state, frame, config)
    slot = t % FLOW_SLOTS
    return state.replace(
        rgb_flow_ring=state.rgb_flow_ring.at[slot].set(
            jnp.where(new.stride_pair, new.rgb_flow, state.rgb_flow_ring[slot])
        ),
        tactile_flow_ring=state.tactile_flow_ring.at[slot].set(
            jnp.where(new.stride_pair, new.tactile_flow, state.tactile_flow_ring[slot])
        ),
        rgb_flow_first=jnp.where(new.first_pair, new.rgb_flow, state.rgb_flow_first),
        tactile_flow_first=jnp.where(new.first_pair, new.tactile_flow, state.tactile_flow_first),
    )


def _window_indices(t, c):
    """The window ending at frame t >= c: sampled frames s_j = max(t - 28 + 2j, c) `(15,)` and
    the flow starts a_k = t - 28 + 2k `(14,)` (the module docstring's index rules)."""
    j = jnp.arange(N_SAMPLED, dtype=jnp.int32)
    frames_J = jnp.maximum(t - (QUEUE_LEN - STRIDE) + STRIDE * j, c)
    a_K = t - (QUEUE_LEN - STRIDE) + STRIDE * j[:N_FLOWS]
    return frames_J, a_K


def _window_pairs(ring, first, zero, a_K, c):
    """Flow step k of the window, from a pair ring (slot e % 28 holds pair (e-2, e)): pair
    (a, a+2) for a_k >= c, the (c, c+1) pair `first` for a_k = c - 1, `zero` below. Works on
    flow fields and on their features alike: ring `(28, ...)`, first and zero `(...)` ->
    `(14, ...)`."""
    stride_K = ring[(a_K + STRIDE) % FLOW_SLOTS]
    lead = (slice(None),) + (None,) * (ring.ndim - 1)
    pick, at_first = (a_K >= c)[lead], (a_K == c - 1)[lead]
    return jnp.where(pick, stride_K, jnp.where(at_first, first[None], zero[None]))


def window(state: StreamState) -> dict[str, jax.Array]:
    """The window ending at the newest frame, as a batch of one (docs/architecture.md's keys
    rgb, tactile, rgb_flow, tactile_flow, text, text_mask). Meaningful once in contact (before,
    it is built as if contact were at the newest frame). For a state without the feature cache
    (a cached state keeps no frame window)."""
    if state.features is not None:
        raise ValueError(
            "a feature-cache state keeps features, not frames: window needs a state made by "
            "init without a FeaturePredict"
        )
    t = state.onset.t - 1
    c = jnp.where(state.onset.onset >= 0, state.onset.onset, t)
    frames_J, a_K = _window_indices(t, c)
    frames_J = frames_J % FRAME_SLOTS

    def flows(ring, first):
        return _window_pairs(ring, first, jnp.zeros_like(first), a_K, c)

    return {
        "rgb": state.rgb_ring[frames_J][None],
        "tactile": state.tactile_ring[frames_J][None, ..., None],
        "rgb_flow": flows(state.rgb_flow_ring, state.rgb_flow_first)[None],
        "tactile_flow": flows(state.tactile_flow_ring, state.tactile_flow_first)[None],
        "text": state.text[None],
        "text_mask": state.text_mask[None],
    }


def _write_features(rings: FeatureRings, new_S, t, c, new: _Taken) -> FeatureRings:
    """Frame t's content features into slot t % 30, and its pair's motion features where the
    pair goes: slot t % 28 for (t-2, t), `motion_first` for (c, c+1), `motion_zero` at t = c
    (no pair, so the encoded flow is zero). new_S: {stream: (S,)}."""
    slot = t % FLOW_SLOTS

    def into_ring(ring, x):
        return ring.at[slot].set(jnp.where(new.stride_pair, x, ring[slot]))

    return FeatureRings(
        content={s: r.at[t % FRAME_SLOTS].set(new_S[s]) for s, r in rings.content.items()},
        motion={s: into_ring(r, new_S[s]) for s, r in rings.motion.items()},
        motion_first={
            s: jnp.where(new.first_pair, new_S[s], x) for s, x in rings.motion_first.items()
        },
        motion_zero={s: jnp.where(t == c, new_S[s], x) for s, x in rings.motion_zero.items()},
    )


def window_features(rings: FeatureRings, t, c) -> dict[str, jax.Array]:
    """The stream features of the window ending at frame t >= c, as a batch of one:
    {stream: (1, 14, S)}, content of sampled frames s_1..s_14, motion of its 14 flow steps, by
    the index rules of `window`."""
    frames_J, a_K = _window_indices(t, c)
    content_K = frames_J[1:] % FRAME_SLOTS  # the first sampled frame's content is never read
    out = {s: ring[content_K][None] for s, ring in rings.content.items()}
    for s, ring in rings.motion.items():
        out[s] = _window_pairs(ring, rings.motion_first[s], rings.motion_zero[s], a_K, c)[None]
    return out


def _vote(votes, mean_probs):
    """Majority class; ties to the highest mean probability, then to the lower index. Mean
    probabilities lie in [0, 1], so half of them never outweighs one vote."""
    return jnp.argmax(votes.astype(jnp.float32) + 0.5 * mean_probs).astype(jnp.int32)


def update(
    variables: Any,
    state: StreamState,
    frame: Frame,
    *,
    predict: Predict,
    config: StreamConfig,
) -> tuple[StreamState, StreamOutputs]:
    """One frame: the queue, and from contact on a prediction of the window and the vote.

    predict: `predict(variables, batch) -> {"mass_class", "friction_class" (1,) int32,
    "mass_probs", "friction_probs" (1, 3), "stiffness" (1,) N/mm, ...}`
    (`vitacphys_jax.inference.make_predict` or `onnx_export.onnx_predict`).
    The state picks the path (`init`): with the feature cache, the new frame and flow pair are
    encoded (`predict.encode_step`) and the rest of the network runs on the window's cached
    features (`predict.from_features`), which needs a `FeaturePredict`; without it, `advance`
    and `predict(variables, window(state))`.
    """
    if state.features is None:
        state = advance(state, frame, config)
        in_contact = state.onset.onset >= 0
        batch = window(state)

        def run():
            return _first_row(predict(variables, batch))

        pred = _unless_before_contact(in_contact, run)
    else:
        state, in_contact, pred = _cached_prediction(variables, state, frame, predict, config)
    return _vote_and_report(state, in_contact, pred, config)


def _first_row(predictions: Mapping[str, jax.Array]) -> dict[str, jax.Array]:
    """The prediction keys of a batch of one, as the step's dtypes."""
    dtypes = {k: jnp.int32 if k.endswith("_class") else jnp.float32 for k in PREDICTION_KEYS}
    return {k: jnp.asarray(predictions[k])[0].astype(dtypes[k]) for k in PREDICTION_KEYS}


def _unless_before_contact(in_contact, run, skip=None):
    """`run()` in contact, before it `skip(shapes of run's result)` (default: zeros of those
    shapes); a real skip under jit without vmap."""
    shapes = jax.eval_shape(run)
    return jax.lax.cond(in_contact, run, lambda: (skip or _zeros_like)(shapes))


def _zeros_like(shapes):
    return jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), shapes)


def _cached_prediction(variables, state: StreamState, frame: Frame, predict, config):
    """The feature-cache path of `update`: (state, in_contact, this frame's prediction)."""
    if not isinstance(predict, FeaturePredict):
        raise TypeError(
            f"this state holds the feature cache, which needs a FeaturePredict (make_predict's); "
            f"got {type(predict).__name__}: init the state without predict for a predict of "
            "whole windows (e.g. onnx_export.onnx_predict)"
        )
    _, motion_streams = _split_streams(predict)
    # Only the flows the model's motion streams read are computed; without one, no host call.
    flows = tuple(k for k, stream in MOTION_STREAM_OF.items() if stream in motion_streams)
    state, new = _take_frame(state, frame, config, flows=flows)
    t, c = state.onset.t - 1, state.onset.onset
    in_contact = c >= 0
    step = {"rgb": new.rgb[None], "tactile": new.tactile[None, ..., None]}
    if motion_streams:
        # Zero where no pair ends at t (the host leaves those rows zero; this keeps the zero-flow
        # features at t = c correct whatever computes the flow).
        has_pair = new.stride_pair | new.first_pair
        step["rgb_flow"] = jnp.where(has_pair, new.rgb_flow, 0)[None]
        step["tactile_flow"] = jnp.where(has_pair, new.tactile_flow, 0)[None]

    def run():
        # The encoders run on this frame and this pair only: the other 13 steps of each stream
        # come from the rings, written when their frames and pairs were new.
        encoded = predict.encode_step(variables, step)
        rings = _write_features(state.features, {s: x[0] for s, x in encoded.items()}, t, c, new)
        out = predict.from_features(
            variables, window_features(rings, t, c), state.text[None], state.text_mask[None]
        )
        return rings, _first_row(out)

    # Before contact nothing is encoded (a window reads frames >= c only) and the rings stay.
    rings, pred = _unless_before_contact(
        in_contact, run, lambda shapes: (state.features, _zeros_like(shapes[1]))
    )
    return state.replace(features=rings), in_contact, pred


def _vote_and_report(state: StreamState, in_contact, pred, config: StreamConfig):
    """This frame's prediction into the vote; (state, outputs)."""
    edges = jnp.asarray(config.stiffness_edges, jnp.float32)
    stiffness_bin = classify(pred["stiffness"], edges)
    voting = in_contact
    if config.vote_frames is not None:  # frame t = onset.t - 1 votes while t - c < vote_frames
        voting &= state.onset.t - 1 - state.onset.onset < config.vote_frames
    vote = voting.astype(jnp.int32)
    log_stiffness = jnp.where(voting, jnp.log(jnp.maximum(pred["stiffness"], 1e-30)), 0.0)
    state = state.replace(
        mass_votes=state.mass_votes
        + vote * jax.nn.one_hot(pred["mass_class"], N_CLASSES, dtype=jnp.int32),
        friction_votes=state.friction_votes
        + vote * jax.nn.one_hot(pred["friction_class"], N_CLASSES, dtype=jnp.int32),
        bin_votes=state.bin_votes
        + vote * jax.nn.one_hot(stiffness_bin, N_STIFFNESS_BINS, dtype=jnp.int32),
        mass_prob_sum=state.mass_prob_sum + vote * pred["mass_probs"],
        friction_prob_sum=state.friction_prob_sum + vote * pred["friction_probs"],
        log_stiffness_sum=state.log_stiffness_sum + log_stiffness,
        n_votes=state.n_votes + vote,
    )
    n = jnp.maximum(state.n_votes, 1).astype(jnp.float32)
    voted_mass_probs = state.mass_prob_sum / n
    voted_friction_probs = state.friction_prob_sum / n
    voted_stiffness = jnp.where(state.n_votes > 0, jnp.exp(state.log_stiffness_sum / n), jnp.nan)
    median_bin = jax.nn.one_hot(classify(voted_stiffness, edges), N_STIFFNESS_BINS)
    voted_bin = jnp.argmax(state.bin_votes.astype(jnp.float32) + 0.5 * median_bin)
    voted_mass = _vote(state.mass_votes, voted_mass_probs)
    voted_friction = _vote(state.friction_votes, voted_friction_probs)
    outputs = StreamOutputs(
        frame_index=state.onset.t - 1,
        contact_index=state.onset.onset,
        n_votes=state.n_votes,
        in_contact=in_contact,
        valid=in_contact,
        timestamp=state.last_timestamp,
        mass_class=pred["mass_class"],
        friction_class=pred["friction_class"],
        stiffness_bin=stiffness_bin,
        stiffness=pred["stiffness"],
        mass_probs=pred["mass_probs"],
        friction_probs=pred["friction_probs"],
        voted_mass_class=voted_mass,
        voted_friction_class=voted_friction,
        voted_stiffness_bin=voted_bin.astype(jnp.int32),
        voted_stiffness=voted_stiffness,
        voted_mass_probs=voted_mass_probs,
        voted_friction_probs=voted_friction_probs,
        props=property_token.indices(in_contact, voted_mass, voted_bin, voted_friction),
    )
    return state, outputs


def make_step(predict: Predict, config: StreamConfig, *, jit: bool = True, vmapped: bool = False):
    """`step(variables, state, frame) -> (state, outputs)`: `update` with predict and config
    bound, jitted (state donated: its rings are updated in place). With vmapped, state and frame
    carry a leading trial axis and the variables are shared."""
    step = functools.partial(update, predict=predict, config=config)
    if vmapped:
        step = jax.vmap(step, in_axes=(None, 0, 0))
    return jax.jit(step, donate_argnums=(1,)) if jit else step


# ------------------------------------------------------------------------- host-side checks


def _batch_shape(state: StreamState) -> tuple[int, ...]:
    return tuple(np.shape(state.onset.t))


def check_frame(state: StreamState, frame: Frame) -> Frame:
    """Refuse a bad frame before the pure step sees it (host-side; raises ValueError naming the
    field and what was expected). Returns the frame as NumPy arrays of the step's dtypes.

    Checked: rgb `(*B, 90, 160, 3)` uint8 and tactile `(*B, 180, 40)` uint8 (B: the state's
    trial axes), no NaN in either (a float array is refused), a finite timestamp `B`-shaped,
    strictly after the previous frame's (compared in float32, the state's precision).
    """
    lead = _batch_shape(state)
    checked = {}
    for name, shape in (("rgb", RGB_HW3), ("tactile", TACTILE_HW)):
        value = np.asarray(getattr(frame, name))
        want = (*lead, *shape)
        if value.shape != want:
            raise ValueError(f"frame.{name}: shape {value.shape}, expected {want} uint8")
        if value.dtype.kind == "f" and np.isnan(value).any():
            raise ValueError(f"frame.{name}: contains NaN; expected {want} uint8 readings")
        if value.dtype != np.uint8:
            raise ValueError(f"frame.{name}: dtype {value.dtype}, expected uint8 of shape {want}")
        checked[name] = value
    timestamp = np.asarray(frame.timestamp, np.float64)
    if timestamp.shape != lead:
        raise ValueError(f"frame.timestamp: shape {timestamp.shape}, expected {lead} (seconds)")
    if not np.all(np.isfinite(timestamp)):
        raise ValueError(f"frame.timestamp: {timestamp}, expected finite seconds")
    timestamp32 = timestamp.astype(np.float32)
    last = np.asarray(state.last_timestamp, np.float32)
    behind = timestamp32 <= last
    if np.any(behind):
        i = np.unravel_index(int(np.argmax(behind)), behind.shape) if behind.ndim else ()
        raise ValueError(
            f"frame.timestamp: {float(timestamp32[i])} s is not after the previous frame's "
            f"{float(last[i])} s; expected increasing timestamps"
        )
    return Frame(rgb=checked["rgb"], tactile=checked["tactile"], timestamp=timestamp32)


def make_checked_step(step):
    """`step` behind `check_frame`: a refused frame raises before anything runs."""

    def checked_step(variables, state, frame):
        return step(variables, state, check_frame(state, frame))

    return checked_step


def no_text(text_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Zero text features `(257, D)` float16 and an all-False mask: for a model without the
    text prior, or a rig without a describer (the model then sees no description)."""
    return np.zeros((TEXT_LEN, text_dim), np.float16), np.zeros((TEXT_LEN,), bool)


def outputs_to_host(outputs: StreamOutputs) -> dict[str, Any]:
    """Outputs as Python scalars and lists (for printing and JSON)."""
    host = jax.device_get(outputs)
    return {k: np.asarray(v).tolist() for k, v in host._asdict().items()}
