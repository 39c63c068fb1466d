"""F_text assembly, pooling and batched encoding with the bundled all-MiniLM-L6-v2."""

from __future__ import annotations

import chex
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.text import NUM_TOKENS, encode_texts, load_text_encoder
from vitacphys_jax.text.features import assemble_text_features, l2_normalize, pool_sentence

TEXTS = [
    "A glossy red ceramic mug, about nine centimetres tall.",
    "A shiny crimson porcelain cup roughly nine centimetres high.",
    "A soft yellow foam sponge that looks very compressible.",
    "",
    " ".join(["An opaque aluminium can with a ring pull on top."] * 40),  # > 256 tokens
]


@pytest.fixture(scope="module")
def encoder():
    return load_text_encoder()


@pytest.fixture(scope="module")
def encoded(encoder):
    return encode_texts(encoder, TEXTS, batch_size=8)


def _np_pool(tokens, mask, mode):
    m = mask.astype(np.float64)[..., None]
    if mode == "cls":
        return tokens[:, 0]
    if mode == "max":
        return np.stack([t[mk].max(0) for t, mk in zip(tokens, mask)])
    s = (tokens * m).sum(1)
    return s / m.sum(1) if mode == "mean" else s / np.sqrt(m.sum(1))


@pytest.mark.parametrize("mode", ["mean", "cls", "max", "mean_sqrt_len"])
def test_pooling_matches_numpy(mode):
    rng = np.random.default_rng(0)
    tokens = rng.normal(size=(3, 6, 5)).astype(np.float32)
    mask = np.array([[1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1], [1, 0, 0, 0, 0, 0]], bool)
    got = np.asarray(pool_sentence(jnp.asarray(tokens), jnp.asarray(mask), mode))
    np.testing.assert_allclose(got, _np_pool(tokens, mask, mode), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="pooling mode"):
        pool_sentence(jnp.asarray(tokens), jnp.asarray(mask), "weighted")


def test_l2_normalize_matches_numpy_and_keeps_zero_rows():
    x = np.array([[3.0, 4.0], [0.0, 0.0]], np.float32)
    np.testing.assert_allclose(np.asarray(l2_normalize(jnp.asarray(x))), [[0.6, 0.8], [0.0, 0.0]])


def test_assemble_pads_with_zeros_and_truncates():
    rng = np.random.default_rng(1)
    tokens = rng.normal(size=(2, 5, 3)).astype(np.float32)
    mask = np.array([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], bool)
    sent = rng.normal(size=(2, 3)).astype(np.float32)
    feats, fmask = assemble_text_features(
        jnp.asarray(sent), jnp.asarray(tokens), jnp.asarray(mask), 8
    )
    feats, fmask = np.asarray(feats), np.asarray(fmask)
    chex.assert_shape(feats, (2, 9, 3))
    np.testing.assert_array_equal(feats[:, 0], sent)
    np.testing.assert_array_equal(feats[0, 1:4], tokens[0, :3])
    assert not feats[0, 4:].any() and not feats[1, 6:].any()
    assert fmask.tolist() == [[True] * 4 + [False] * 5, [True] * 6 + [False] * 3]
    feats, fmask = assemble_text_features(
        jnp.asarray(sent), jnp.asarray(tokens), jnp.asarray(mask), 2
    )
    assert feats.shape == (2, 3, 3) and np.asarray(fmask).all()


def test_encoded_shapes_masks_and_truncation(encoded, encoder):
    feats, mask = encoded
    assert encoder.dim == 384 and encoder.max_tokens == 256
    chex.assert_shape(feats, (len(TEXTS), NUM_TOKENS + 1, 384))
    assert feats.dtype == np.float32 and mask.dtype == bool
    lengths = mask.sum(1)
    assert lengths[3] == 3  # sentence slot + [CLS] + [SEP] for the empty string
    assert lengths[4] == NUM_TOKENS + 1  # the long text fills every slot
    for i, n in enumerate(lengths):
        assert mask[i, :n].all() and not mask[i, n:].any()
        assert not feats[i, n:].any()
    assert np.isfinite(feats).all()


def test_sentence_slot_is_normalised_mean_of_token_slots(encoded):
    """F_sent is the folder's pooling (mean + Normalize) of exactly the F_word rows it stores."""
    feats, mask = encoded
    tok, m = feats[:, 1:].astype(np.float64), mask[:, 1:]
    mean = (tok * m[..., None]).sum(1) / m.sum(1, keepdims=True)
    want = mean / np.linalg.norm(mean, axis=1, keepdims=True)
    np.testing.assert_allclose(feats[:, 0], want, atol=2e-6)


def test_paraphrases_are_closer_than_unrelated_descriptions(encoded):
    sent = encoded[0][:, 0]
    cos = sent @ sent.T
    assert cos[0, 1] > 0.7 and cos[0, 1] > cos[0, 2] + 0.3


def test_results_do_not_depend_on_batching_or_length_buckets(encoded, encoder):
    feats, mask = encoded
    order = [4, 2, 0, 3, 1]
    f2, m2 = encode_texts(encoder, [TEXTS[i] for i in order], batch_size=2, length_buckets=(16, 64))
    np.testing.assert_array_equal(m2, mask[order])
    np.testing.assert_allclose(f2, feats[order], atol=2e-5)
    seen = []
    encode_texts(encoder, TEXTS[:3], batch_size=2, on_batch=seen.append)
    assert seen == [2, 3]
    empty_f, empty_m = encode_texts(encoder, [])
    assert empty_f.shape == (0, 257, 384) and empty_m.shape == (0, 257)
    with pytest.raises(ValueError, match="length_buckets"):
        encode_texts(encoder, ["x"], length_buckets=(300,))
