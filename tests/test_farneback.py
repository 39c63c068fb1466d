"""The JAX Farneback (`vitacphys_jax.farneback`) against OpenCV's `calcOpticalFlowFarneback` with
the training data's parameters, and the streaming predictor's device flow against its host flow.
(Parity on the simulated lab's own frames: tests/test_generate.py.)"""

import cv2
import jax
import numpy as np
import pytest
from farneback_parity import (
    SHIFTS,
    blob_pair,
    in_a_production_process,
    textured_pair,
)

from vitacphys_jax import farneback as fb
from vitacphys_jax import flow
from vitacphys_jax.deploy import predictor_stream as ps

P = flow.DEFAULT_FLOW


def test_levels_follow_opencvs_32_pixel_rule():
    # the wrist frame keeps two of its three levels; a pad is too small for any coarser one
    assert [k for k, _ in fb.level_shapes((90, 160), P.rgb)] == [1, 0]
    assert [k for k, _ in fb.level_shapes((60, 40), P.tactile)] == [0]
    assert [k for k, _ in fb.level_shapes((480, 640), P.rgb)] == [3, 2, 1, 0]


def test_wrist_and_pad_flow_equal_opencvs_to_float32_rounding():
    rows = in_a_production_process("t.parity()")
    assert len(rows) == 2 * len(SHIFTS)
    for row in rows:
        # measured: mean 1e-7 to 1e-6, max 1e-6 to 2e-5 pixels
        assert row["mean"] < 1e-4 and row["max"] < 2e-3, row
        assert row["largest_flow"] > 0.3, row  # a real field, not two zeros agreeing


def test_gray_is_opencvs_for_every_colour():
    grid = np.arange(0, 256, 3)
    colours = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), -1).reshape(-1, 1, 3)
    colours = colours.astype(np.uint8)
    want = cv2.cvtColor(colours, cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(np.asarray(fb.to_gray(colours)), want)


def test_modality_flows_equal_the_host_ones_in_float16():
    rgb = np.stack(textured_pair(90, 160, (1.5, 0.5), seed=1))
    rgb = np.stack([rgb, np.roll(rgb, 1, axis=0)], axis=-1)[..., [0, 1, 0]]  # three channels
    tactile = blob_pair((1.0, -1.5), seed=2)
    got_r = np.asarray(fb.rgb_pair_flow(rgb[0], rgb[1], P))
    got_t = np.asarray(fb.tactile_pair_flow(tactile[0], tactile[1], P))
    want_r = flow.rgb_pair_flow(flow.to_gray(rgb[0]), flow.to_gray(rgb[1]), P)
    want_t = flow.tactile_pair_flow(tactile[0], tactile[1], P)
    for got, want in ((got_r, want_r), (got_t, want_t)):
        assert got.dtype == want.dtype == np.float16 and got.shape == want.shape
        # float16 keeps 11 bits: where float32 rounding differs, the last bit may flip
        np.testing.assert_allclose(got.astype(np.float32), want.astype(np.float32), rtol=2e-3,
                                   atol=1e-4)  # fmt: skip
        assert np.mean(got == want) > 0.99
    assert np.abs(want_t.astype(np.float32)).max() > 0.3


def test_stream_device_flow_equals_the_host_flow_and_skips_rows():
    # a shift of a fraction of a pixel: see the parity test for whole pixels under the suite's
    # compile settings
    rgb = np.stack(textured_pair(90, 160, (1.3, 0.2), seed=3))
    rgb = np.repeat(rgb[..., None], 3, axis=-1)
    tactile = blob_pair((0.5, 1.0), seed=4)
    needed = np.array([True, False, True])
    args = (
        np.stack([rgb[0]] * 3),
        np.stack([rgb[1]] * 3),
        np.stack([tactile[0]] * 3),
        np.stack([tactile[1]] * 3),
        needed,
    )

    def pairs(backend):
        def one(a, b, x, y, n):
            return ps.pair_flow(a, b, x, y, n, P, backend=backend)

        return [np.asarray(v) for v in jax.jit(jax.vmap(one))(*args)]

    host, device = pairs("host"), pairs("device")
    for h, d in zip(host, device):
        assert not np.any(d[1]) and not np.any(h[1])
        np.testing.assert_allclose(d.astype(np.float32), h.astype(np.float32), rtol=2e-3, atol=1e-4)
        assert np.abs(h[0].astype(np.float32)).max() > 0.3
    with pytest.raises(ValueError, match="flow_backend must be one of"):
        ps.StreamConfig(stiffness_edges=tuple(range(9)), flow_backend="gpu")
    with pytest.raises(ValueError, match="only OpenCV's default flags"):
        fb.farneback(rgb[0, ..., 0], rgb[1, ..., 0], flow.FarnebackParams(flags=256))


def test_stream_with_device_flow_builds_the_windows_of_the_host_flow():
    # frames of a texture drifting by 0.7 px per frame and pads that touch from frame 3
    rgb = np.stack([np.stack(textured_pair(90, 160, (0.7 * t, 0.0), seed=5))[1] for t in range(9)])
    rgb = np.repeat(rgb[..., None], 3, axis=-1)
    tactile = np.stack([blob_pair((0.0, 0.4 * t), seed=6)[1] for t in range(9)])
    tactile[:3] = 0
    windows = {}
    for backend in ("host", "device"):
        config = ps.StreamConfig(stiffness_edges=tuple(range(9)), flow_backend=backend)
        advance = jax.jit(lambda s, f, config=config: ps.advance(s, f, config))
        state = ps.init(*ps.no_text(4), config)
        for t in range(9):
            state = advance(state, ps.Frame(rgb[t], tactile[t], np.float32(t / 30)))
        assert int(state.onset.onset) == 3
        windows[backend] = jax.device_get(ps.window(state))
    for key in ("rgb_flow", "tactile_flow"):
        host, device = (windows[b][key].astype(np.float32) for b in ("host", "device"))
        assert np.abs(host).max() > 0.3, key
        np.testing.assert_allclose(device, host, rtol=2e-3, atol=1e-4, err_msg=key)


@pytest.mark.parametrize(
    "ksize, sigma",
    [(1, 0.0), (3, 0.0), (5, 0.0), (7, 0.0), (9, 0.0), (11, 0.0), (3, 0.5), (7, 1.5), (19, 3.5)],
)
def test_gaussian_taps_are_opencvs(ksize, sigma):
    want = cv2.getGaussianKernel(ksize, sigma, cv2.CV_32F)[:, 0]
    np.testing.assert_allclose(fb.gaussian_kernel(ksize, sigma), want, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize(
    "src, dst",
    [((90, 160), (45, 80)), ((45, 80), (90, 160)), ((11, 20), (22, 40)), ((60, 40), (23, 17))],
)
def test_bilinear_resize_is_opencvs(src, dst):
    x = np.random.default_rng(0).random((*src, 2)).astype(np.float32)
    want = cv2.resize(x, dst[::-1], interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(np.asarray(fb.resize_linear(x, *dst)), want, rtol=1e-5, atol=1e-6)
