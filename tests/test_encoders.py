"""ResNet-18 matches the reference architecture; streams fold time and drop the first frame."""

import functools

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax.encoders import ModalityEncoder, ResNet, downscale


def _count(tree):
    return sum(int(np.prod(x.shape)) for x in jax.tree.leaves(tree))


def test_resnet18_parameter_count_matches_torchvision():
    # torchvision resnet18 has 11,689,512 parameters, of which the 1000-way fc is 512*1000 + 1000;
    # without it 11,176,512 (conv kernels and batch-norm scales/biases, 1x1 downsampling shortcuts).
    net = ResNet((64, 128, 256, 512), (2, 2, 2, 2))
    x = jax.ShapeDtypeStruct((2, 224, 224, 3), jnp.float32)
    variables = jax.eval_shape(lambda: net.init(jax.random.key(0), jnp.zeros(x.shape), False))
    assert _count(variables["params"]) == 11_689_512 - 513_000
    out = jax.eval_shape(lambda v: net.apply(v, jnp.zeros((2, 90, 160, 3)), False), variables)
    assert out.shape == (2, 512)


def test_downscale_is_block_average():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 3, 6, 4, 2)).astype(np.float32)
    got = np.asarray(downscale(jnp.asarray(x), 2))
    want = np.zeros((2, 3, 3, 2, 2), np.float32)
    for i in range(3):
        for j in range(2):
            want[:, :, i, j] = x[:, :, 2 * i : 2 * i + 2, 2 * j : 2 * j + 2].mean(axis=(2, 3))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)


def test_modality_encoder_ignores_the_first_frame_content():
    enc = ModalityEncoder(True, True, (4,), (1,), stream_dim=6, model_dim=5, downscale=5)
    rng = np.random.default_rng(0)
    frames = jnp.asarray(rng.integers(0, 256, size=(2, 15, 180, 40, 1)), jnp.uint8)
    flow = jnp.asarray(rng.normal(size=(2, 14, 180, 40, 2)), jnp.float16)
    variables = jax.jit(functools.partial(enc.init, train=False))(jax.random.key(0), frames, flow)
    apply = jax.jit(functools.partial(enc.apply, train=False))
    out = apply(variables, frames, flow)
    assert out.shape == (2, 14, 5) and out.dtype == jnp.float32
    np.testing.assert_array_equal(apply(variables, frames.at[:, 0].set(0), flow), out)
    assert not np.allclose(apply(variables, frames.at[:, 1].set(0), flow), out)
    # the GRU is causal: changing the last flow only changes the last step
    moved = apply(variables, frames, flow.at[:, -1].add(3.0))
    np.testing.assert_array_equal(moved[:, :-1], out[:, :-1])
    assert not np.allclose(moved[:, -1], out[:, -1])


def test_removed_stream_has_no_parameters():
    enc = ModalityEncoder(False, True, (4, 8), (1, 1), stream_dim=6, model_dim=5, downscale=5)
    flow = jnp.zeros((1, 14, 180, 40, 2), jnp.float16)
    variables = jax.eval_shape(lambda: enc.init(jax.random.key(0), None, flow, False))
    assert set(variables["params"]) == {"motion", "proj", "gru"}


def _numpy_gru(p, x_BxTxD):
    """Cho et al. 2014 GRU, h0 = 0, in Flax's parameterisation (biases on the input side, and on
    the candidate's hidden side)."""

    def dense(name, v):
        return v @ np.asarray(p[name]["kernel"]) + np.asarray(p[name].get("bias", 0.0))

    sigmoid = lambda v: 1.0 / (1.0 + np.exp(-v))
    h = np.zeros((x_BxTxD.shape[0], np.asarray(p["hn"]["kernel"]).shape[0]))
    states = []
    for t in range(x_BxTxD.shape[1]):
        x = x_BxTxD[:, t]
        r = sigmoid(dense("ir", x) + dense("hr", h))
        z = sigmoid(dense("iz", x) + dense("hz", h))
        n = np.tanh(dense("in", x) + r * dense("hn", h))
        h = (1.0 - z) * n + z * h
        states.append(h)
    return np.stack(states, axis=1)


def test_gru_matches_numpy_recurrence_looped_or_unrolled():
    rng = np.random.default_rng(1)
    flow = jnp.asarray(rng.normal(size=(2, 14, 180, 40, 2)), jnp.float16)
    outs, captured = [], {}
    for unroll in (1, 14):
        enc = ModalityEncoder(
            False, True, (4,), (1,), stream_dim=6, model_dim=5, downscale=5, rnn_unroll=unroll
        )
        variables = enc.init(jax.random.key(0), None, flow, False)
        out, state = enc.apply(
            variables, None, flow, False, capture_intermediates=lambda m, _: m.name == "proj"
        )
        outs.append(np.asarray(out))
        captured = state["intermediates"]["proj"]["__call__"][0]
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-6, atol=1e-6)
    want = _numpy_gru(variables["params"]["gru"], np.asarray(captured, np.float64))
    np.testing.assert_allclose(outs[0], want, rtol=1e-5, atol=1e-5)


def test_space_to_depth_stem_equals_the_strided_convolution():
    from vitacphys_jax.encoders import stem_space_to_depth

    rng = np.random.default_rng(2)
    for shape in [(3, 90, 160, 3), (2, 36, 8, 1), (1, 18, 32, 2)]:
        x = rng.normal(size=shape).astype(np.float32)
        k = rng.normal(size=(7, 7, shape[-1], 5)).astype(np.float32)
        want = jax.lax.conv_general_dilated(
            x,
            k,
            (2, 2),
            ((3, 3), (3, 3)),
            dimension_numbers=("NHWC", "HWIO", "NHWC"),
            precision="highest",
        )
        # Hand-rolled reference on one output pixel (row 1, col 2): the 7x7 window at 2*1-3, 2*2-3.
        xp = np.pad(x, ((0, 0), (3, 3), (3, 3), (0, 0)))
        pixel = np.einsum("nhwc,hwcf->nf", xp[:, 2:9, 4:11], k)
        got = jax.jit(lambda a, b: stem_space_to_depth(a, b))(x, k)
        assert got.shape == want.shape == (shape[0], shape[1] // 2, shape[2] // 2, 5)
        np.testing.assert_allclose(np.asarray(want)[:, 1, 2], pixel, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_stem_forms_share_parameters_and_outputs():
    from vitacphys_jax.encoders import Stem

    x = jnp.asarray(np.random.default_rng(3).normal(size=(2, 90, 160, 3)), jnp.float32)
    direct, folded = Stem(8), Stem(8, space_to_depth=True)
    variables = direct.init(jax.random.key(0), x)
    assert jax.tree.map(jnp.shape, variables) == jax.tree.map(
        jnp.shape, folded.init(jax.random.key(0), x)
    )
    np.testing.assert_allclose(
        folded.apply(variables, x), direct.apply(variables, x), rtol=1e-4, atol=1e-4
    )
    # odd sizes fall back to the strided convolution
    odd = x[:, :89]
    assert (
        folded.apply(variables, odd).shape == direct.apply(variables, odd).shape == (2, 45, 80, 8)
    )


def test_speed_settings_compute_the_same_encoder():
    # config.EXECUTION_FIELDS together, in training mode: same outputs, same parameter gradients.
    rng = np.random.default_rng(5)
    frames = jnp.asarray(rng.integers(0, 256, size=(2, 15, 180, 40, 1)), jnp.uint8)
    flow = jnp.asarray(rng.normal(size=(2, 14, 180, 40, 2)), jnp.float32)
    sizes = {"widths": (4, 8), "blocks": (1, 1), "stream_dim": 6, "model_dim": 5, "downscale": 5}
    plain = ModalityEncoder(True, True, **sizes)
    fast = ModalityEncoder(
        True,
        True,
        **sizes,
        rnn_unroll=14,
        space_to_depth_stem=True,
        max_pool_by_slices=True,
        fused_batch_norm=True,
        max_pool_block_gradient=True,
    )
    variables = plain.init(jax.random.key(0), frames, flow, False)

    def loss(model, params):
        out, _ = model.apply(
            {**variables, "params": params}, frames, flow, True, mutable=["batch_stats"]
        )
        return jnp.sum(jnp.sin(out)), out

    def value_and_grad(model):
        # jitted: one compile is quicker than the unrolled recurrences run op by op
        return jax.jit(jax.value_and_grad(functools.partial(loss, model), has_aux=True))

    (_, out0), g0 = value_and_grad(plain)(variables["params"])
    (_, out1), g1 = value_and_grad(fast)(variables["params"])
    np.testing.assert_allclose(out1, out0, rtol=1e-4, atol=1e-5)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g0)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5)

    # pooled_inputs: the frames / 255 and the flow pooled beforehand (in NumPy here: 5 x 5 block
    # means, the flow also / 5) give the plain encoder's outputs and gradients on the full ones
    def np_pool(x):
        n, t, h, w, c = x.shape
        return x.reshape(n, t, h // 5, 5, w // 5, 5, c).mean(axis=(3, 5)).astype(np.float32)

    pooled = ModalityEncoder(True, True, **sizes, pooled_inputs=True)
    frames_p = jnp.asarray(np_pool(np.asarray(frames, np.float64) / 255.0))
    flow_p = jnp.asarray(np_pool(np.asarray(flow, np.float64)) / 5)

    def pooled_loss(params):
        out, _ = pooled.apply(
            {**variables, "params": params}, frames_p, flow_p, True, mutable=["batch_stats"]
        )
        return jnp.sum(jnp.sin(out)), out

    (_, out2), g2 = jax.jit(jax.value_and_grad(pooled_loss, has_aux=True))(variables["params"])
    np.testing.assert_allclose(out2, out0, rtol=1e-4, atol=1e-5)
    for a, b in zip(jax.tree.leaves(g2), jax.tree.leaves(g0)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5)
