"""WordPiece tokenisation to fixed-length id arrays, with the ``tokenizers`` package.

Texts are prepared exactly as sentence-transformers prepares them (strip, optional lower-case,
truncation to the model's ``max_seq_length`` with [CLS]/[SEP] counted) and then padded to one fixed
length, so that the jitted encoder sees a single shape and compiles once.
"""

from __future__ import annotations

import json
import pathlib
from collections.abc import Sequence

import numpy as np
import tokenizers

# tokenizers 1.0 split the editable `Tokenizer` from the `CompiledTokenizer` that encodes, and
# takes truncation per call; 0.x encodes with the `Tokenizer` itself and keeps truncation as state.
_COMPILES = hasattr(tokenizers, "CompiledTokenizer")
Tokenizer = tokenizers.CompiledTokenizer if _COMPILES else tokenizers.Tokenizer

_BERT_SPECIALS = ("[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]")


def load_tokenizer(transformer_dir: str | pathlib.Path) -> Tokenizer:
    """The folder's ``tokenizer.json``; or, for older folders, a BERT WordPiece from ``vocab.txt``.

    The returned tokenizer has truncation and padding switched off: `tokenize` sets truncation per
    call, so the folder's own defaults (all-MiniLM-L6-v2 ships a fixed 128) never leak in. Works
    with tokenizers 0.19 and later, 1.x included; both give the same ids.
    """
    transformer_dir = pathlib.Path(transformer_dir)
    path = transformer_dir / "tokenizer.json"
    if path.exists():
        tok = tokenizers.Tokenizer.from_file(str(path))
    elif (transformer_dir / "vocab.txt").exists():
        lowercase = True
        cfg_path = transformer_dir / "tokenizer_config.json"
        if cfg_path.exists():
            lowercase = bool(
                json.loads(cfg_path.read_text(encoding="utf-8")).get("do_lower_case", True)
            )
        tok = tokenizers.Tokenizer.from_str(
            json.dumps(_bert_tokenizer_json(transformer_dir / "vocab.txt", lowercase))
        )
    else:
        raise FileNotFoundError(
            f"{transformer_dir}: neither tokenizer.json nor vocab.txt found (needed to tokenise)"
        )
    if _COMPILES:
        tok.truncation = None
        tok.padding = None
        return tok.compile()
    tok.no_truncation()
    tok.no_padding()
    return tok


def _bert_tokenizer_json(vocab_path: pathlib.Path, lowercase: bool) -> dict:
    """The pipeline Hugging Face's BertTokenizerFast builds from a vocab file, as the serialised
    form every tokenizers version reads (their Python builders differ between 0.x and 1.x)."""
    lines = vocab_path.read_text(encoding="utf-8").split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    # One token per line, trailing whitespace dropped; a repeated token keeps its last line's id,
    # as `WordPiece.from_file` and BERT's own vocab loader read the file.
    vocab = {}
    for i, line in enumerate(lines):
        vocab[line.rstrip()] = i
    missing = [t for t in ("[CLS]", "[SEP]") if t not in vocab]
    if missing:
        raise ValueError(f"{vocab_path}: vocabulary lacks {' and '.join(missing)}")

    def special(token: str) -> dict:
        return {"SpecialToken": {"id": token, "type_id": 0}}

    return {
        "version": "1.0",
        "truncation": None,
        "padding": None,
        "added_tokens": [
            {"id": vocab[t], "content": t, "special": True, "single_word": False,
             "lstrip": False, "rstrip": False, "normalized": False}
            for t in _BERT_SPECIALS if t in vocab
        ],
        "normalizer": {"type": "BertNormalizer", "clean_text": True,
                       "handle_chinese_chars": True, "strip_accents": None,
                       "lowercase": lowercase},
        "pre_tokenizer": {"type": "BertPreTokenizer"},
        "post_processor": {
            "type": "TemplateProcessing",
            "single": [special("[CLS]"), {"Sequence": {"id": "A", "type_id": 0}}, special("[SEP]")],
            "pair": [special("[CLS]"), {"Sequence": {"id": "A", "type_id": 0}}, special("[SEP]"),
                     {"Sequence": {"id": "B", "type_id": 1}},
                     {"SpecialToken": {"id": "[SEP]", "type_id": 1}}],
            "special_tokens": {
                t: {"id": t, "ids": [vocab[t]], "tokens": [t]} for t in ("[CLS]", "[SEP]")
            },
        },
        "decoder": {"type": "WordPiece", "prefix": "##", "cleanup": True},
        "model": {"type": "WordPiece", "unk_token": "[UNK]", "continuing_subword_prefix": "##",
                  "max_input_chars_per_word": 100, "vocab": vocab},
    }


def pad_id(tok: Tokenizer) -> int:
    """Id of the [PAD] token (0 in every BERT vocabulary we know, but read it, do not assume)."""
    for token in ("[PAD]", "<pad>"):
        tid = tok.token_to_id(token)
        if tid is not None:
            return int(tid)
    return 0


def _encode_batch(tok: Tokenizer, texts: list[str], max_tokens: int) -> list:
    if _COMPILES:
        return tok.encode_batch(texts, truncation=tokenizers.Truncation(max_length=max_tokens))
    # 0.x keeps truncation as the tokenizer's own state; set it for this call only.
    tok.enable_truncation(max_length=max_tokens)
    try:
        return tok.encode_batch(texts)
    finally:
        tok.no_truncation()


def tokenize(
    tok: Tokenizer,
    texts: Sequence[str],
    *,
    seq_len: int,
    max_tokens: int | None = None,
    lower_case: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tokenise ``texts`` to fixed-length arrays.

    Args:
      tok: from `load_tokenizer`.
      texts: N strings.
      seq_len: padded length L of the outputs.
      max_tokens: truncation length (special tokens included), at most ``seq_len``; defaults to it.
      lower_case: lower-case before tokenising (sentence-transformers' ``do_lower_case``).

    Returns:
      ids (N, L) int32, mask (N, L) bool (True for real tokens), type_ids (N, L) int32.
    """
    max_tokens = seq_len if max_tokens is None else max_tokens
    if not 2 <= max_tokens <= seq_len:
        raise ValueError(f"max_tokens={max_tokens} must lie in [2, seq_len={seq_len}]")
    for i, text in enumerate(texts):
        if not isinstance(text, str):
            raise TypeError(f"texts[{i}] is {type(text).__name__}, expected str")
    prepared = [t.strip().lower() if lower_case else t.strip() for t in texts]
    n = len(prepared)
    ids_NxL = np.full((n, seq_len), pad_id(tok), np.int32)
    mask_NxL = np.zeros((n, seq_len), bool)
    type_NxL = np.zeros((n, seq_len), np.int32)
    if n == 0:
        return ids_NxL, mask_NxL, type_NxL
    encodings = _encode_batch(tok, prepared, max_tokens)
    for i, enc in enumerate(encodings):
        length = len(enc.ids)
        ids_NxL[i, :length] = enc.ids
        mask_NxL[i, :length] = np.asarray(enc.attention_mask, bool)
        type_NxL[i, :length] = enc.type_ids
    return ids_NxL, mask_NxL, type_NxL
