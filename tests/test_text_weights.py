"""Reading sentence-transformers folders: spec, weights, tokenizer, and errors for bad folders."""

from __future__ import annotations

import json
import shutil

import jax
import numpy as np
import pytest
from safetensors.numpy import save_file
from test_text_bert import VOCAB, numpy_bert, read_safetensors, write_bert_folder

from vitacphys_jax.text import bert
from vitacphys_jax.text.encoder import encode_texts, load_text_encoder
from vitacphys_jax.text.tokenizer import load_tokenizer, tokenize
from vitacphys_jax.text.weights import (
    default_encoder_dir,
    load_bert_params,
    read_sentence_transformer,
)


def test_default_folder_is_minilm_with_mean_pooling_and_normalize():
    spec = read_sentence_transformer(default_encoder_dir())
    assert spec.bert.hidden_size == 384 and spec.bert.num_layers == 6
    assert (spec.pooling, spec.normalize, spec.max_seq_length) == ("mean", True, 256)
    params = load_bert_params(spec.transformer_dir, spec.bert)
    want = jax.eval_shape(lambda: bert.init_params(spec.bert, jax.random.key(0)))
    assert jax.tree.structure(params) == jax.tree.structure(want)
    assert jax.tree.map(np.shape, params) == jax.tree.map(np.shape, want)


def test_vocab_txt_tokenizer_matches_tokenizer_json(tmp_path):
    """Older folders have only vocab.txt; the WordPiece built from it must tokenise identically."""
    src = default_encoder_dir()
    for name in ("vocab.txt", "tokenizer_config.json"):
        shutil.copy(src / name, tmp_path / name)
    texts = ["A Glossy RED mug, 9cm tall!", "Café crème — half-full bottle", "unaffable sponginess"]
    want = tokenize(load_tokenizer(src), texts, seq_len=24)
    got = tokenize(load_tokenizer(tmp_path), texts, seq_len=24)
    for w, g in zip(want, got):
        np.testing.assert_array_equal(w, g)
    assert want[1].sum() > 3 * 3  # real words, not just [CLS] [SEP]


def test_vocab_txt_is_read_as_the_wordpiece_file_reader_reads_it(tmp_path):
    """Hand-worked: trailing whitespace is dropped and a repeated token keeps its last line's id
    (as tokenizers' own `WordPiece.read_file` and BERT's loader do), so "ab" is id 4, not 2."""
    (tmp_path / "vocab.txt").write_text("[PAD]\n[CLS]\nab \n[SEP]\nab\n[UNK]\n##c\n")
    tok = load_tokenizer(tmp_path)
    ids, mask, _ = tokenize(tok, ["AB", "abc", "x"], seq_len=6)
    assert ids.tolist() == [[1, 4, 3, 0, 0, 0], [1, 4, 6, 3, 0, 0], [1, 5, 3, 0, 0, 0]]
    assert mask.sum(1).tolist() == [3, 4, 3]


def test_tokenize_truncates_keeping_sep_and_pads(tmp_path):
    tok = load_tokenizer(default_encoder_dir())
    ids, mask, types = tokenize(tok, ["mug " * 50, "mug"], seq_len=16, max_tokens=10)
    assert ids.shape == (2, 16) and ids.dtype == np.int32 and mask.dtype == bool
    assert mask.sum(1).tolist() == [10, 3]
    sep = tok.token_to_id("[SEP]")
    assert ids[0, 9] == sep and ids[1, 2] == sep and ids[0, 0] == tok.token_to_id("[CLS]")
    assert (ids[1, 3:] == 0).all() and not types.any()
    with pytest.raises(ValueError, match="max_tokens"):
        tokenize(tok, ["x"], seq_len=8, max_tokens=9)


def test_768d_folder_with_prefixed_keys_loads_and_matches_reference(tmp_path):
    """A BERT-family folder of the paper's width (768) works the same way as MiniLM."""
    cfg = write_bert_folder(
        tmp_path,
        hidden=768,
        layers=1,
        heads=12,
        intermediate=1024,
        prefix="bert.",
        normalize=False,
        pooling="cls",
    )
    encoder = load_text_encoder(tmp_path)
    assert encoder.dim == 768 and encoder.name == tmp_path.name and encoder.spec.pooling == "cls"
    texts = ["the red mug is full", "soft foam sponge"]
    feats, mask = encode_texts(encoder, texts, batch_size=2)
    assert feats.shape == (2, 257, 768) and mask.shape == (2, 257)
    ids, tmask, _ = tokenize(encoder.tokenizer, texts, seq_len=256)
    w = {k[len("bert.") :]: v for k, v in read_safetensors(tmp_path / "model.safetensors").items()}
    hidden = numpy_bert(w, cfg, ids[:, :8], tmask[:, :8])
    np.testing.assert_allclose(feats[:, 1:9][tmask[:, :8]], hidden[tmask[:, :8]], atol=1e-4)
    np.testing.assert_allclose(feats[:, 0], hidden[:, 0], atol=1e-4)  # cls pooling, no normalize


def _edit_json(path, **changes):
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


@pytest.fixture()
def folder(tmp_path):
    write_bert_folder(tmp_path, hidden=16, layers=1, heads=2, intermediate=16)
    return tmp_path


def test_non_bert_model_type_is_refused_naming_file_and_field(folder):
    _edit_json(folder / "config.json", model_type="roberta")
    with pytest.raises(ValueError, match=r"config\.json.*model_type.*roberta"):
        read_sentence_transformer(folder)


def test_unsupported_module_is_refused(folder):
    modules = json.loads((folder / "modules.json").read_text())
    modules.append(
        {"idx": 3, "name": "3", "path": "3_Dense", "type": "sentence_transformers.models.Dense"}
    )
    (folder / "modules.json").write_text(json.dumps(modules))
    with pytest.raises(ValueError, match=r"modules\.json.*Dense"):
        read_sentence_transformer(folder)


def test_ambiguous_pooling_is_refused(folder):
    _edit_json(folder / "1_Pooling" / "config.json", pooling_mode_max_tokens=True)
    with pytest.raises(ValueError, match=r"1_Pooling.*exactly one"):
        read_sentence_transformer(folder)


def test_missing_and_misshapen_tensors_are_named(folder):
    tensors = read_safetensors(folder / "model.safetensors")
    spec = read_sentence_transformer(folder)
    bad = dict(tensors)
    del bad["encoder.layer.0.output.dense.bias"]
    save_file(bad, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"missing tensors.*layer_0\.output\.bias"):
        load_bert_params(folder, spec.bert)
    bad = dict(tensors)
    bad["encoder.layer.0.attention.self.key.weight"] = np.zeros((16, 8), np.float32)
    save_file(bad, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"attention\.self\.key\.weight.*shape"):
        load_bert_params(folder, spec.bert)
    bad = dict(tensors)
    bad["encoder.layer.1.output.dense.bias"] = np.zeros((16,), np.float32)
    save_file(bad, str(folder / "model.safetensors"))
    with pytest.raises(ValueError, match=r"no place.*1 layers"):
        load_bert_params(folder, spec.bert)
    (folder / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match=r"model\.safetensors"):
        load_bert_params(folder, spec.bert)


def test_missing_folder_and_tokenizer_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a directory"):
        read_sentence_transformer(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="tokenizer.json nor vocab.txt"):
        load_tokenizer(tmp_path)


def test_bare_bert_folder_defaults_to_mean_pooling(folder):
    (folder / "modules.json").unlink()
    spec = read_sentence_transformer(folder)
    assert (spec.pooling, spec.normalize) == ("mean", False)
    assert len(VOCAB) == spec.bert.vocab_size
