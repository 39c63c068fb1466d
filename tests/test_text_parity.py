"""Parity with the sentence-transformers library running the same model folder.

The project's default install has no PyTorch, so this test is skipped there. To run it, use an
environment with sentence-transformers (and PyTorch) installed next to this project's
dependencies; set VITACPHYS_PARITY_ENCODER_DIR to check another folder as well (e.g. a 768-d one).
"""

from __future__ import annotations

import os
import pathlib

import numpy as np
import pytest

st = pytest.importorskip(
    "sentence_transformers",
    reason="sentence-transformers (and PyTorch) is not installed: the default install has no "
    "PyTorch; run this parity check in an environment that has it",
)

from test_text_bert import write_bert_folder

from vitacphys_jax.text import encode_texts, load_text_encoder
from vitacphys_jax.text.weights import default_encoder_dir

SENTENCES = [
    "A glossy red ceramic mug, about 9 cm tall, with a handle on the right.",
    "  Soft yellow SPONGE; it looks damp and very compressible.  ",
    "An aluminium can (330 ml), half full? Hard to tell: the wall is opaque.",
    "Café crème bottle — 2/3 full, matte label, 7×20 cm.",
    "",
    "rubber duck",
    # Longer than 256 tokens: exercises truncation at max_seq_length with [SEP] kept.
    " ".join(["The transparent plastic bottle shows water up to two thirds of its height."] * 25),
]


def _compare(folder: pathlib.Path, same_truncation: bool = True) -> tuple[float, float]:
    model = st.SentenceTransformer(str(folder), device="cpu")
    ours = load_text_encoder(folder)
    if same_truncation:
        assert model.max_seq_length == ours.max_tokens
    # Our features keep at most 256 tokens; a folder allowing more is compared at that length.
    model.max_seq_length = ours.max_tokens
    feats, mask = encode_texts(ours, SENTENCES, batch_size=4)
    want_sent = model.encode(SENTENCES, convert_to_numpy=True, batch_size=4)
    want_tok = model.encode(SENTENCES, output_value="token_embeddings", batch_size=4)
    sent_err = float(np.abs(feats[:, 0] - want_sent).max())
    tok_err = 0.0
    for i, tokens in enumerate(want_tok):
        tokens = tokens.detach().cpu().numpy()
        n = tokens.shape[0]
        assert mask[i, 1:].sum() == n, f"sentence {i}: {mask[i, 1:].sum()} tokens, expected {n}"
        tok_err = max(tok_err, float(np.abs(feats[i, 1 : 1 + n] - tokens).max()))
        assert not feats[i, 1 + n :].any()
    return sent_err, tok_err


def test_minilm_matches_sentence_transformers():
    sent_err, tok_err = _compare(default_encoder_dir())
    print(f"all-MiniLM-L6-v2: max |diff| sentence {sent_err:.2e}, tokens {tok_err:.2e}")
    assert sent_err < 1e-4 and tok_err < 1e-4


def test_random_768d_bert_folder_matches_sentence_transformers(tmp_path):
    folder = tmp_path / "bert768"
    write_bert_folder(folder, hidden=768, layers=2, heads=12, intermediate=1024, normalize=False)
    sent_err, tok_err = _compare(folder)
    print(f"random 768-d BERT: max |diff| sentence {sent_err:.2e}, tokens {tok_err:.2e}")
    assert sent_err < 1e-4 and tok_err < 1e-4


@pytest.mark.skipif(
    not os.environ.get("VITACPHYS_PARITY_ENCODER_DIR"),
    reason="set VITACPHYS_PARITY_ENCODER_DIR to a sentence-transformers folder to check it too",
)
def test_user_folder_matches_sentence_transformers():
    folder = pathlib.Path(os.environ["VITACPHYS_PARITY_ENCODER_DIR"])
    sent_err, tok_err = _compare(folder, same_truncation=False)
    print(f"user folder: max |diff| sentence {sent_err:.2e}, tokens {tok_err:.2e}")
    assert sent_err < 1e-4 and tok_err < 1e-4
