"""Cross-attention and the gated text branch against NumPy implementations of the formulas."""

import jax
import numpy as np

from vitacphys_jax.fusion import CrossAttention, GatedText


def _np_mha(p, q_in, kv_in, mask=None):
    """Multi-head attention written out: per-head projections, scaled dot products, softmax."""
    q = np.einsum("bqd,dhk->bqhk", q_in, p["query"]["kernel"]) + p["query"]["bias"]
    k = np.einsum("bld,dhk->blhk", kv_in, p["key"]["kernel"])
    v = np.einsum("bld,dhk->blhk", kv_in, p["value"]["kernel"]) + p["value"]["bias"]
    logits = np.einsum("bqhk,blhk->bhql", q, k) / np.sqrt(q.shape[-1])
    if mask is not None:
        logits = np.where(mask[:, None, None, :], logits, -np.inf)
    w = np.exp(logits - logits.max(axis=-1, keepdims=True))
    w = w / w.sum(axis=-1, keepdims=True)
    ctx = np.einsum("bhql,blhk->bqhk", w, v)
    out = np.einsum("bqhk,hko->bqo", ctx, p["out"]["kernel"]) + p["out"]["bias"]
    return out, w


def _np_params(variables):
    return jax.tree.map(lambda x: np.asarray(x, np.float64), variables["params"])


def test_cross_attention_matches_numpy():
    rng = np.random.default_rng(0)
    q_in = rng.normal(size=(2, 5, 6)).astype(np.float32)
    kv_in = rng.normal(size=(2, 7, 6)).astype(np.float32)
    attn = CrossAttention(num_heads=2, qkv_features=8, out_features=4)
    variables = attn.init(jax.random.key(0), q_in, kv_in)
    out, w = attn.apply(variables, q_in, kv_in)
    want_out, want_w = _np_mha(_np_params(variables), q_in, kv_in)
    assert out.shape == (2, 5, 4) and w.shape == (2, 2, 5, 7)
    np.testing.assert_allclose(out, want_out, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(w, want_w, rtol=1e-4, atol=1e-6)


def test_gated_text_matches_the_paper_equation():
    rng = np.random.default_rng(1)
    b, length, d, proj = 3, 9, 10, 8
    query = rng.normal(size=(b, 12)).astype(np.float32)
    text = rng.normal(size=(b, length, d)).astype(np.float32)
    mask = np.arange(length)[None, :] < np.array([[9], [4], [1]])
    module = GatedText(proj_dim=proj, num_heads=2)

    def run(mdl, text, query, mask):
        k, v = mdl.keys_values(text)
        return mdl(query, k, v, mask)

    variables = module.init(jax.random.key(0), text, query, mask, method=run)
    got = module.apply(variables, text, query, mask, method=run)
    p = _np_params(variables)
    # F_text = LN(W_text F_text)
    tok = text @ p["proj"]["kernel"] + p["proj"]["bias"]
    mu, var = tok.mean(-1, keepdims=True), tok.var(-1, keepdims=True)
    tok = (tok - mu) / np.sqrt(var + 1e-6) * p["norm"]["scale"] + p["norm"]["bias"]
    # CA = MHA(F_vt, F_text, F_text); gated = sigmoid(W_g CA) * CA
    ca, w = _np_mha(p["attention"], query[:, None, :], tok, mask)
    ca = ca[:, 0]
    gate = 1 / (1 + np.exp(-(ca @ p["gate"]["kernel"] + p["gate"]["bias"])))
    np.testing.assert_allclose(got["gated"], gate * ca, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got["gate"], gate, rtol=1e-4, atol=1e-6)
    # masked tokens get exactly zero weight, and changing them changes nothing
    assert np.all(
        np.asarray(got["attention"])[~np.broadcast_to(mask[:, None, None, :], w.shape)] == 0
    )
    noisy = np.where(mask[:, :, None], text, 100.0 * rng.normal(size=text.shape)).astype(np.float32)
    again = module.apply(variables, noisy, query, mask, method=run)
    np.testing.assert_allclose(again["gated"], got["gated"], rtol=1e-6, atol=1e-6)
