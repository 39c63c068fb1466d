"""ONNX export of the predictor and of the grasping policy's network, and onnxruntime inference
(paper: both networks run as ONNX on the rig, 9 ms and 10 ms per inference on a Jetson Orin).

Needs the `deploy` extra (onnx, onnxruntime) and jax2onnx, the exporter; see docs/deployment.md
for why jax2onnx is installed apart from the extra.

How a function is exported: it is traced to a jaxpr with JAX (the variables become constants,
i.e. ONNX initializers), and jax2onnx converts that jaxpr's primitives (`lax.conv_general_dilated`,
`dot_general`, `scan`, ...). Converting the jaxpr rather than the Flax modules sidesteps
jax2onnx's Flax-level plugins: they replace `flax.linen.max_pool` and friends during tracing by
versions that accept keyword arguments and "SAME"/"VALID" padding only (the ResNet calls
`nn.max_pool(x, (3, 3), (2, 2), padding=((1, 1), (1, 1)))`), and `flax.linen.RNN`'s scan fails
under their shape patches. Two rewrites happen while the jaxpr is replayed: calls (`jit`,
custom_jvp/vjp) are inlined, and a max pool over the middle two axes of an NHWC tensor,
which jax2onnx would emit as a 4-D ONNX MaxPool that onnxruntime does not run, becomes the same
pool over an `(N*C, H, W)` view (a 3-D MaxPool, same values).

    model = export_predictor(predict, variables, model_cfg)        # one window, batch 1
    predict_onnx = onnx_predict(model)                             # predict(variables, batch)
    cached = OnnxFeaturePredict(export_feature_predictor(predict, variables, model_cfg), model_cfg)
    state = predictor_stream.init(text, text_mask, config, cached)  # the stream's feature cache
    model = export_policy(params, batch_stats, policy_cfg, example)  # actions (1, k, A)
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jex_core

from vitacphys_jax.batch_spec import NUM_FLOWS, batch_spec, required_input_keys

PREDICTOR_OUTPUTS = (
    "mass_class",
    "friction_class",
    "mass_probs",
    "friction_probs",
    "stiffness",
    "stiffness_normalized",
)
POLICY_OUTPUTS = ("actions",)
OPSET = 21


def _require(name: str):
    try:
        return __import__(name)
    except ImportError as error:
        raise ImportError(
            f"ONNX export and inference need {name!r}: pip install -e '.[deploy]' and then "
            f"pip install --no-deps jax2onnx onnx-ir (docs/deployment.md)"
        ) from error


# ---------------------------------------------------------------------------- jaxpr replay


def _nhwc_max_pool_as_3d(x, window, strides, padding):
    """reduce_window max over axes 1, 2 of `(N, H, W, C)` as the same pool of `(N*C, H, W)`."""
    n, h, w, c = x.shape
    y = jnp.transpose(x, (0, 3, 1, 2)).reshape(n * c, h, w)
    y = lax.reduce_window(
        y,
        jnp.array(-jnp.inf, y.dtype),
        lax.max,
        (1, window[1], window[2]),
        (1, strides[1], strides[2]),
        ((0, 0), tuple(padding[1]), tuple(padding[2])),
    )
    return jnp.transpose(y.reshape(n, c, *y.shape[1:]), (0, 2, 3, 1))


def _is_nhwc_pool(eqn) -> bool:
    p = eqn.params
    ones = all(d == 1 for d in (*p["base_dilation"], *p["window_dilation"]))
    return (
        eqn.invars[0].aval.ndim == 4
        and ones
        and p["window_dimensions"][0] == p["window_dimensions"][3] == 1
        and p["window_strides"][0] == p["window_strides"][3] == 1
        and tuple(p["padding"][0]) == tuple(p["padding"][3]) == (0, 0)
    )


_INLINED = {"jit": "jaxpr", "pjit": "jaxpr", "custom_jvp_call": "call_jaxpr",
            "custom_vjp_call": "call_jaxpr", "closed_call": "call_jaxpr"}


def _replay(jaxpr, consts, *args):
    """Evaluate a jaxpr equation by equation (what `jax.core.eval_jaxpr` does), inlining calls
    and rewriting NHWC max pools (see the module docstring)."""
    env: dict = {}

    def read(v):
        return v.val if isinstance(v, jex_core.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        invals = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        sub = eqn.params.get(_INLINED.get(name, ""), None)
        if sub is not None and hasattr(sub, "jaxpr"):
            n_in = len(sub.jaxpr.invars)
            outvals = _replay(sub.jaxpr, sub.consts, *invals[len(invals) - n_in :])
        elif name == "reduce_window_max" and _is_nhwc_pool(eqn):
            p = eqn.params
            outvals = [
                _nhwc_max_pool_as_3d(
                    invals[0], p["window_dimensions"], p["window_strides"], p["padding"]
                )
            ]
        else:
            ans = eqn.primitive.bind(*invals, **eqn.params)
            outvals = ans if eqn.primitive.multiple_results else [ans]
        for v, x in zip(eqn.outvars, outvals):
            env[v] = x
    return [read(v) for v in jaxpr.outvars]


def export_function(
    fn: Callable[..., Sequence[jax.Array]],
    example_args: Sequence[Any],
    *,
    input_names: Sequence[str],
    output_names: Sequence[str],
    model_name: str = "vitacphys",
    opset: int = OPSET,
):
    """An `onnx.ModelProto` of `fn(*args) -> tuple of arrays` at the example's shapes and dtypes.

    Whatever `fn` closes over (the variables) is stored in the model as initializers.
    """
    _require("onnx")
    to_onnx = _require("jax2onnx").to_onnx
    specs = [
        jax.ShapeDtypeStruct(tuple(x.shape), x.dtype) if hasattr(x, "dtype")
        else jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype)
        for x in example_args
    ]
    closed = jax.make_jaxpr(lambda *xs: tuple(fn(*xs)))(*specs)
    consts = [np.asarray(c) if isinstance(c, jax.Array) else c for c in closed.consts]

    def replayed(*xs):
        return tuple(_replay(closed.jaxpr, consts, *xs))

    # jax2onnx's serialiser warns about every scalar shape constant it leaves untyped
    logging.getLogger("onnx_ir.serde").setLevel(logging.ERROR)
    return to_onnx(
        replayed,
        specs,
        model_name=model_name,
        opset=opset,
        input_names=list(input_names),
        output_names=list(output_names),
    )


# ---------------------------------------------------------------------------- the networks


def predictor_input_names(model_cfg) -> tuple[str, ...]:
    """The batch keys the exported predictor takes (those its ablation reads)."""
    return required_input_keys(model_cfg)


def export_predictor(predict, variables: Mapping[str, Any], model_cfg, batch_size: int = 1):
    """The predictor `predict(variables, batch)` with its variables baked in, as ONNX.

    Inputs: the batch keys of `predictor_input_names(model_cfg)` at batch_size (rgb `(B, 15, 90,
    160, 3)` uint8, ..., text `(B, 257, D)` float16, text_mask `(B, 257)` bool). Outputs:
    PREDICTOR_OUTPUTS (classes `(B,)` int32, probabilities `(B, 3)` float32, stiffness and
    stiffness_normalized `(B,)` float32), as `make_predict`'s.
    """
    names = predictor_input_names(model_cfg)
    spec = batch_spec(model_cfg, batch_size)

    def fn(*xs):
        out = predict(variables, dict(zip(names, xs)))
        return tuple(out[k] for k in PREDICTOR_OUTPUTS)

    return export_function(
        fn,
        [spec[k] for k in names],
        input_names=names,
        output_names=PREDICTOR_OUTPUTS,
        model_name="vitacphys_predictor",
    )


def policy_input_names(policy_cfg) -> tuple[str, ...]:
    return (
        ("rgb", "proprio")
        + (("props",) if policy_cfg.uses_props else ())
        + (("tactile",) if policy_cfg.uses_tactile else ())
    )


def policy_example_batch(policy_cfg, batch_size: int = 1, seed: int = 0) -> dict[str, np.ndarray]:
    """Random inputs of the policy network's form (valid property indices; see `export_policy`)."""
    rng = np.random.default_rng(seed)
    b = batch_size
    batch = {
        "rgb": rng.integers(0, 256, (b, *policy_cfg.image_shape), dtype=np.uint8),
        "proprio": rng.standard_normal((b, policy_cfg.proprio_dim)).astype(np.float32),
        "props": np.stack(
            [rng.integers(0, n, b) for n in (2, 4, 11, 4)], axis=-1
        ).astype(np.int32),
        "tactile": rng.standard_normal(
            (b, policy_cfg.tactile_history, policy_cfg.tactile_dim)
        ).astype(np.float32),
    }
    return {k: batch[k] for k in policy_input_names(policy_cfg)}


def export_policy(params, batch_stats, policy_cfg, example_batch: Mapping[str, Any]):
    """The policy network's eval-mode forward (`policy.objective.predict`: z = 0) as ONNX.

    example_batch: arrays of the inputs' shapes (rgb `(B, H, W, 3)` uint8, proprio `(B, P)`
    float32, props `(B, 4)` int32 for "phys", tactile `(B, H, F)` float32 for "vitacformer").
    Output: actions `(B, k, action_dim)` float32, normalised.
    """
    from vitacphys_jax.policy import objective

    names = policy_input_names(policy_cfg)

    def fn(*xs):
        return (objective.predict(params, batch_stats, dict(zip(names, xs)), policy_cfg),)

    return export_function(
        fn,
        [example_batch[k] for k in names],
        input_names=names,
        output_names=POLICY_OUTPUTS,
        model_name="vitacphys_policy",
    )


def save(model, path: str | Path) -> Path:
    onnx = _require("onnx")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


# ------------------------------------------------------------------------------- inference


def session(model, threads: int | None = None):
    """An onnxruntime CPU `InferenceSession` of a ModelProto or `.onnx` path; threads: intra-op
    threads (None: onnxruntime's default, all cores)."""
    ort = _require("onnxruntime")
    options = ort.SessionOptions()
    if threads is not None:
        options.intra_op_num_threads = int(threads)
        options.inter_op_num_threads = 1
    options.log_severity_level = 3  # the converter's unused shape constants are not news
    source = model if isinstance(model, (str, Path)) else model.SerializeToString()
    return ort.InferenceSession(str(source) if isinstance(source, Path) else source, options,
                                providers=["CPUExecutionProvider"])


def run_session(sess, inputs: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """One onnxruntime call; inputs by name (extra keys are ignored)."""
    feed = {i.name: np.asarray(inputs[i.name]) for i in sess.get_inputs()}
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(names, feed)))


def _host_run(*arrays, sess, names, ranks, outputs):
    lead = arrays[0].shape[: arrays[0].ndim - ranks[0]]
    rows = int(np.prod(lead, dtype=np.int64))
    flat = [np.asarray(a).reshape(rows, *a.shape[len(lead):]) for a in arrays]
    outs = [run_session(sess, dict(zip(names, (f[i] for f in flat)))) for i in range(rows)]
    return tuple(
        np.stack([o[k] for o in outs]).reshape(*lead, *outs[0][k].shape) for k in outputs
    )


_ONNX_DTYPES = {"tensor(float)": jnp.float32, "tensor(int32)": jnp.int32,
                "tensor(int64)": jnp.int64, "tensor(float16)": jnp.float16}


def _session_function(sess, outputs: Sequence[str]):
    """`f(inputs) -> {output: array}`: one onnxruntime session through `jax.pure_callback`
    (jittable; under vmap the host runs the rows one by one, the exported batch size)."""
    names = tuple(i.name for i in sess.get_inputs())
    out_meta = {o.name: o for o in sess.get_outputs()}
    in_ranks = tuple(len(i.shape) for i in sess.get_inputs())
    host = functools.partial(_host_run, sess=sess, names=names, ranks=in_ranks, outputs=outputs)

    def f(inputs: Mapping[str, Any]) -> dict:
        args = [inputs[k] for k in names]
        lead = jnp.shape(args[0])[: jnp.ndim(args[0]) - in_ranks[0]]
        shapes = tuple(
            jax.ShapeDtypeStruct((*lead, *out_meta[k].shape), _ONNX_DTYPES[out_meta[k].type])
            for k in outputs
        )
        return dict(zip(outputs, jax.pure_callback(host, shapes, *args,
                                                    vmap_method="broadcast_all")))

    return f


def onnx_predict(model, threads: int | None = None):
    """`predict(variables, batch) -> predictions` running an exported predictor in onnxruntime,
    through `jax.pure_callback` (jittable; under vmap the host runs the trials one by one, the
    exported batch size). The variables are ignored: they are in the model."""
    run = _session_function(session(model, threads), PREDICTOR_OUTPUTS)

    def predict(variables, batch):
        del variables
        return run(batch)

    return predict


def _step_keys(model_cfg) -> tuple[str, ...]:
    """The per-step inputs the model's streams read, in the batch's order."""
    from vitacphys_jax.predictor import STREAM_INPUTS

    wanted = {STREAM_INPUTS[s] for s in model_cfg.streams}
    return tuple(k for k in ("rgb", "rgb_flow", "tactile", "tactile_flow") if k in wanted)


def export_feature_predictor(predict, variables: Mapping[str, Any], model_cfg):
    """The predictor in the two pieces the streaming predictor caches with, as two ONNX models
    with the variables baked in: (encode_step, from_features).

    encode_step: one frame and flow pair, batch 1 (inputs `_step_keys`: rgb `(1, 90, 160, 3)`,
    tactile `(1, 180, 40, 1)` uint8, rgb_flow `(1, 90, 160, 2)`, tactile_flow `(1, 180, 40, 2)`
    as the batch's flows) -> one output per stream of `model_cfg.streams`, `(1, S)`.
    from_features: the window's stream features `(1, 14, S)` per stream (and text `(1, 257, D)`,
    text_mask `(1, 257)` with text) -> PREDICTOR_OUTPUTS, as `export_predictor`'s.
    """
    streams = tuple(model_cfg.streams)
    spec = batch_spec(model_cfg, 1)
    keys = _step_keys(model_cfg)

    def encode(*xs):
        out = predict.encode_step(variables, dict(zip(keys, xs)))
        return tuple(out[s] for s in streams)

    step_specs = [jax.ShapeDtypeStruct((1, *spec[k].shape[2:]), spec[k].dtype) for k in keys]
    encode_model = export_function(
        encode, step_specs, input_names=keys, output_names=streams,
        model_name="vitacphys_encode_step",
    )  # fmt: skip
    text_keys = tuple(k for k in ("text", "text_mask") if k in required_input_keys(model_cfg))
    feature = jax.ShapeDtypeStruct((1, NUM_FLOWS, predict.feature_dim), predict.feature_dtype)

    def rest(*xs):
        feats = dict(zip(streams, xs[: len(streams)]))
        text = dict(zip(text_keys, xs[len(streams):]))
        out = predict.from_features(variables, feats, text.get("text"), text.get("text_mask"))
        return tuple(out[k] for k in PREDICTOR_OUTPUTS)

    rest_model = export_function(
        rest, [feature] * len(streams) + [spec[k] for k in text_keys],
        input_names=streams + text_keys, output_names=PREDICTOR_OUTPUTS,
        model_name="vitacphys_from_features",
    )  # fmt: skip
    return encode_model, rest_model


class OnnxFeaturePredict:
    """The streaming predictor's `FeaturePredict` on onnxruntime: `export_feature_predictor`'s
    two models through `jax.pure_callback`, so that the ONNX stream caches per-step features as
    the JAX one does. The variables are ignored (they are in the models); whole windows are
    `onnx_predict(export_predictor(...))`'s."""

    def __init__(self, models, model_cfg, threads: int | None = None):
        encode_model, rest_model = models
        self.streams = tuple(model_cfg.streams)
        self.feature_dim = model_cfg.stream_dim
        if model_cfg.compute_dtype != "float32":
            raise ValueError(
                f"compute_dtype={model_cfg.compute_dtype!r}: the ONNX feature predictor is "
                "exported in float32 only"
            )
        self.feature_dtype = jnp.float32
        self.model_cfg = model_cfg
        self._encode = _session_function(session(encode_model, threads), self.streams)
        self._rest = _session_function(session(rest_model, threads), PREDICTOR_OUTPUTS)

    def __call__(self, variables, batch):
        raise TypeError(
            "OnnxFeaturePredict runs the stream's cached pieces only; for whole windows use "
            "onnx_predict(export_predictor(...))"
        )

    def encode_step(self, variables, step):
        del variables
        return self._encode(step)

    def from_features(self, variables, stream_features, text=None, text_mask=None):
        del variables
        inputs = dict(stream_features)
        if text is not None:
            inputs.update(text=text, text_mask=text_mask)
        return self._rest(inputs)
