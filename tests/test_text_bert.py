"""The Flax BERT encoder against an independent float64 numpy implementation.

The numpy reference below works directly on Hugging Face-named tensors (``weight`` is (out, in),
as PyTorch stores it), so comparing it with the Flax module also checks the safetensors-to-Flax
conversion in `vitacphys_jax.text.weights`. `write_bert_folder` builds small random
sentence-transformers folders for this file and the other text tests.
"""

from __future__ import annotations

import json
import math
import pathlib

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from safetensors import safe_open
from safetensors.numpy import save_file
from scipy.special import erf

from vitacphys_jax.text import bert
from vitacphys_jax.text.bert import BertConfig, BertEncoder
from vitacphys_jax.text.features import text_features
from vitacphys_jax.text.tokenizer import load_tokenizer, tokenize
from vitacphys_jax.text.weights import (
    default_encoder_dir,
    load_bert_params,
    read_sentence_transformer,
)

WORDS = [
    "the", "a", "an", "it", "is", "and", "of", "with", "red", "blue", "green", "mug", "cup",
    "bottle", "box", "can", "sponge", "toy", "soft", "hard", "heavy", "light", "object", "full",
    "half", "empty", "glossy", "matte", "plastic", "metal", "glass", "foam", "rubber", "small",
    "large", "looks", "surface", ",", ".", "##s", "##ed", "##ing", "##y",
]
VOCAB = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *WORDS]


# ------------------------------------------------------------------------------ numpy reference


def numpy_bert(w: dict, cfg: dict, ids_BxL: np.ndarray, mask_BxL: np.ndarray) -> np.ndarray:
    """Last hidden states (B, L, D) in float64, following the BERT paper / HF BertModel."""
    w = {k: np.asarray(v, np.float64) for k, v in w.items()}
    eps, heads = cfg["layer_norm_eps"], cfg["num_attention_heads"]
    b, length = ids_BxL.shape
    d = cfg["hidden_size"]
    hd = d // heads

    def ln(x, name):
        mu = x.mean(-1, keepdims=True)
        var = ((x - mu) ** 2).mean(-1, keepdims=True)
        return (x - mu) / np.sqrt(var + eps) * w[name + ".weight"] + w[name + ".bias"]

    def lin(x, name):
        return x @ w[name + ".weight"].T + w[name + ".bias"]

    x = (
        w["embeddings.word_embeddings.weight"][ids_BxL]
        + w["embeddings.position_embeddings.weight"][:length][None]
        + w["embeddings.token_type_embeddings.weight"][0]
    )
    x = ln(x, "embeddings.LayerNorm")
    bias = np.where(mask_BxL[:, None, None, :], 0.0, -1e30)
    for i in range(cfg["num_hidden_layers"]):
        p = f"encoder.layer.{i}."
        split = lambda t: t.reshape(b, length, heads, hd).transpose(0, 2, 1, 3)
        q = split(lin(x, p + "attention.self.query"))
        k = split(lin(x, p + "attention.self.key"))
        v = split(lin(x, p + "attention.self.value"))
        scores = q @ k.transpose(0, 1, 3, 2) / math.sqrt(hd) + bias
        scores = np.exp(scores - scores.max(-1, keepdims=True))
        probs = scores / scores.sum(-1, keepdims=True)
        ctx = (probs @ v).transpose(0, 2, 1, 3).reshape(b, length, d)
        a = ln(lin(ctx, p + "attention.output.dense") + x, p + "attention.output.LayerNorm")
        h = lin(a, p + "intermediate.dense")
        h = 0.5 * h * (1.0 + erf(h / math.sqrt(2.0)))
        x = ln(lin(h, p + "output.dense") + a, p + "output.LayerNorm")
    return x


def read_safetensors(path: pathlib.Path) -> dict:
    with safe_open(str(path), framework="np") as f:
        return {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (a file handle, not a dict)


# ------------------------------------------------------------------------------ random folders


def write_bert_folder(
    path: pathlib.Path,
    *,
    hidden: int = 32,
    layers: int = 2,
    heads: int = 4,
    intermediate: int = 48,
    max_positions: int = 300,
    seed: int = 0,
    pooling: str = "mean",
    normalize: bool = True,
    max_seq_length: int = 256,
    prefix: str = "",
) -> dict:
    """A random BERT sentence-transformers folder (vocab.txt tokenizer); returns config.json."""
    rng = np.random.default_rng(seed)
    path.mkdir(parents=True, exist_ok=True)
    cfg = {
        "model_type": "bert",
        "architectures": ["BertModel"],
        "vocab_size": len(VOCAB),
        "hidden_size": hidden,
        "num_hidden_layers": layers,
        "num_attention_heads": heads,
        "intermediate_size": intermediate,
        "max_position_embeddings": max_positions,
        "type_vocab_size": 2,
        "layer_norm_eps": 1e-12,
        "hidden_act": "gelu",
        "hidden_dropout_prob": 0.1,
        "attention_probs_dropout_prob": 0.1,
        "pad_token_id": 0,
        "position_embedding_type": "absolute",
    }
    normal = lambda *shape, s=0.3: rng.normal(0.0, s, shape).astype(np.float32)
    t = {
        "embeddings.word_embeddings.weight": normal(len(VOCAB), hidden, s=1.0),
        "embeddings.position_embeddings.weight": normal(max_positions, hidden, s=0.5),
        "embeddings.token_type_embeddings.weight": normal(2, hidden, s=0.5),
        "embeddings.LayerNorm.weight": 1.0 + normal(hidden, s=0.1),
        "embeddings.LayerNorm.bias": normal(hidden, s=0.1),
        "embeddings.position_ids": np.arange(max_positions, dtype=np.int64)[None],
        "pooler.dense.weight": normal(hidden, hidden),
        "pooler.dense.bias": normal(hidden),
    }
    scale = 1.0 / math.sqrt(hidden)
    for i in range(layers):
        p = f"encoder.layer.{i}."
        for name in (
            "attention.self.query",
            "attention.self.key",
            "attention.self.value",
            "attention.output.dense",
        ):
            t[p + name + ".weight"] = normal(hidden, hidden, s=2 * scale)
            t[p + name + ".bias"] = normal(hidden, s=0.1)
        t[p + "intermediate.dense.weight"] = normal(intermediate, hidden, s=2 * scale)
        t[p + "intermediate.dense.bias"] = normal(intermediate, s=0.1)
        t[p + "output.dense.weight"] = normal(hidden, intermediate, s=2 / math.sqrt(intermediate))
        t[p + "output.dense.bias"] = normal(hidden, s=0.1)
        for ln in ("attention.output.LayerNorm", "output.LayerNorm"):
            t[p + ln + ".weight"] = 1.0 + normal(hidden, s=0.1)
            t[p + ln + ".bias"] = normal(hidden, s=0.1)
    save_file({prefix + k: v for k, v in t.items()}, str(path / "model.safetensors"))
    (path / "config.json").write_text(json.dumps(cfg))
    (path / "vocab.txt").write_text("\n".join(VOCAB) + "\n")
    (path / "tokenizer_config.json").write_text(
        json.dumps(
            {
                "do_lower_case": True,
                "tokenizer_class": "BertTokenizer",
                "model_max_length": max_seq_length,
            }
        )
    )
    (path / "special_tokens_map.json").write_text(
        json.dumps(
            {
                "unk_token": "[UNK]",
                "sep_token": "[SEP]",
                "pad_token": "[PAD]",
                "cls_token": "[CLS]",
                "mask_token": "[MASK]",
            }
        )
    )
    (path / "sentence_bert_config.json").write_text(
        json.dumps({"max_seq_length": max_seq_length, "do_lower_case": False})
    )
    modules = [
        {"idx": 0, "name": "0", "path": "", "type": "sentence_transformers.models.Transformer"},
        {
            "idx": 1,
            "name": "1",
            "path": "1_Pooling",
            "type": "sentence_transformers.models.Pooling",
        },
    ]
    if normalize:
        modules.append(
            {
                "idx": 2,
                "name": "2",
                "path": "2_Normalize",
                "type": "sentence_transformers.models.Normalize",
            }
        )
    (path / "modules.json").write_text(json.dumps(modules))
    (path / "1_Pooling").mkdir(exist_ok=True)
    flags = {
        "mean": "pooling_mode_mean_tokens",
        "cls": "pooling_mode_cls_token",
        "max": "pooling_mode_max_tokens",
        "mean_sqrt_len": "pooling_mode_mean_sqrt_len_tokens",
    }
    pool_cfg = {
        "word_embedding_dimension": hidden,
        **{f: f == flags[pooling] for f in flags.values()},
    }
    (path / "1_Pooling" / "config.json").write_text(json.dumps(pool_cfg))
    return cfg


@pytest.fixture(scope="module")
def tiny_folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("tiny_bert")
    return path, write_bert_folder(path)


def _random_batch(rng, vocab_size, lengths, seq_len):
    ids = np.zeros((len(lengths), seq_len), np.int32)
    mask = np.zeros((len(lengths), seq_len), bool)
    for i, n in enumerate(lengths):
        ids[i, :n] = rng.integers(5, vocab_size, n)
        ids[i, 0], ids[i, n - 1] = 2, 3
        mask[i, :n] = True
    return ids, mask


def test_flax_encoder_matches_numpy_reference(tiny_folder):
    path, cfg = tiny_folder
    spec = read_sentence_transformer(path)
    params = load_bert_params(path, spec.bert)
    ids, mask = _random_batch(np.random.default_rng(1), cfg["vocab_size"], [3, 9, 16], 16)
    got = np.asarray(jax.jit(BertEncoder(spec.bert).apply)({"params": params}, ids, mask))
    want = numpy_bert(read_safetensors(path / "model.safetensors"), cfg, ids, mask)
    chex.assert_shape(got, (3, 16, cfg["hidden_size"]))
    np.testing.assert_allclose(got[mask], want[mask], atol=2e-5, rtol=0)
    # The reference is not trivially close to its own input: layers change the states.
    assert np.abs(want[mask]).max() > 0.5


def test_real_tokens_do_not_depend_on_padding_or_batch_mates(tiny_folder):
    path, cfg = tiny_folder
    spec = read_sentence_transformer(path)
    params = load_bert_params(path, spec.bert)
    ids, mask = _random_batch(np.random.default_rng(2), cfg["vocab_size"], [7, 12], 12)
    apply = jax.jit(lambda i, m: BertEncoder(spec.bert).apply({"params": params}, i, m))
    both = np.asarray(apply(ids, mask))
    alone_padded = np.asarray(
        apply(np.pad(ids[:1], ((0, 0), (0, 20))), np.pad(mask[:1], ((0, 0), (0, 20))))
    )
    np.testing.assert_allclose(both[0, :7], alone_padded[0, :7], atol=1e-5)
    # A padded key must be invisible: changing a padded id does not move real tokens.
    ids2 = ids.copy()
    ids2[0, 10] = 7
    np.testing.assert_allclose(np.asarray(apply(ids2, mask))[0, :7], both[0, :7], atol=1e-6)


def test_minilm_text_features_match_numpy_reference():
    folder = default_encoder_dir()
    spec = read_sentence_transformer(folder)
    params = load_bert_params(spec.transformer_dir, spec.bert)
    tok = load_tokenizer(spec.transformer_dir)
    texts = ["A glossy red ceramic mug, about 9 cm tall.", "Soft yellow foam sponge."]
    ids, mask, types = tokenize(tok, texts, seq_len=32)
    feats, fmask = text_features(
        params, ids, mask, types, config=spec.bert, pooling="mean", normalize=True, num_tokens=32
    )
    cfg = json.loads((folder / "config.json").read_text())
    hidden = numpy_bert(read_safetensors(folder / "model.safetensors"), cfg, ids, mask)
    feats, fmask = np.asarray(feats), np.asarray(fmask)
    np.testing.assert_array_equal(fmask[:, 1:], mask)
    np.testing.assert_allclose(feats[:, 1:][mask], hidden[mask], atol=1e-4)
    sent = (hidden * mask[..., None]).sum(1) / mask.sum(1, keepdims=True)
    sent /= np.linalg.norm(sent, axis=1, keepdims=True)
    np.testing.assert_allclose(feats[:, 0], sent, atol=1e-5)


def test_bf16_compute_stays_close_to_float32(tiny_folder):
    path, cfg = tiny_folder
    spec = read_sentence_transformer(path)
    params = load_bert_params(path, spec.bert)
    ids, mask = _random_batch(np.random.default_rng(3), cfg["vocab_size"], [10], 10)
    f32 = np.asarray(jax.jit(BertEncoder(spec.bert).apply)({"params": params}, ids, mask))
    bf16_cfg = BertConfig(**{**spec.bert.__dict__, "dtype": "bfloat16"})
    bf16 = np.asarray(jax.jit(BertEncoder(bf16_cfg).apply)({"params": params}, ids, mask))
    assert bf16.dtype == np.float32
    assert np.abs(bf16 - f32).max() < 0.15 * np.abs(f32).max()


@pytest.mark.parametrize(
    "field, value",
    [
        ("hidden_size", 30),
        ("num_layers", 0),
        ("hidden_act", "swish"),
        ("dtype", "int8"),
        ("layer_norm_eps", 0.0),
        ("vocab_size", 2.5),
    ],
)
def test_config_rejects_bad_values_naming_them(field, value):
    with pytest.raises(ValueError, match=field if field != "hidden_size" else "divisible"):
        BertConfig(**{**bert.TINY.__dict__, field: value})


def test_encoder_rejects_sequences_longer_than_positions():
    too_long = jnp.zeros((1, bert.TINY.max_position_embeddings + 1), jnp.int32)
    with pytest.raises(ValueError, match="max_position_embeddings"):
        BertEncoder(bert.TINY).init(jax.random.key(0), too_long, jnp.ones_like(too_long, bool))
