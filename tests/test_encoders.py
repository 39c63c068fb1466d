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
