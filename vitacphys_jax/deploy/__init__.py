"""Deployment: the streaming predictor (`predictor_stream`), ONNX export of the predictor and
the policy network and onnxruntime inference (`onnx_export`, needs the `deploy` extra).
See docs/deployment.md."""

from vitacphys_jax.deploy.predictor_stream import (
    FeaturePredict,
    FeatureRings,
    Frame,
    StreamConfig,
    StreamOutputs,
    StreamState,
    advance,
    check_frame,
    init,
    make_checked_step,
    make_step,
    no_text,
    pair_flow,
    update,
    window,
    window_features,
)

__all__ = [
    "FeaturePredict",
    "FeatureRings",
    "Frame",
    "StreamConfig",
    "StreamOutputs",
    "StreamState",
    "advance",
    "check_frame",
    "init",
    "make_checked_step",
    "make_step",
    "no_text",
    "pair_flow",
    "update",
    "window",
    "window_features",
]
