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


def load_tokenizer(transformer_dir: str | pathlib.Path) -> tokenizers.Tokenizer:
    """The folder's ``tokenizer.json``; or, for older folders, a BERT WordPiece from ``vocab.txt``.

    The returned tokenizer has truncation and padding switched off: `tokenize` sets both per call,
    so the folder's own defaults (all-MiniLM-L6-v2 ships a fixed 128) never leak in.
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
        tok = _wordpiece_from_vocab(transformer_dir / "vocab.txt", lowercase)
    else:
        raise FileNotFoundError(
            f"{transformer_dir}: neither tokenizer.json nor vocab.txt found (needed to tokenise)"
        )
    tok.no_truncation()
    tok.no_padding()
    return tok


def _wordpiece_from_vocab(vocab: pathlib.Path, lowercase: bool) -> tokenizers.Tokenizer:
    # The same pipeline Hugging Face's BertTokenizerFast builds from a vocab file.
    tok = tokenizers.Tokenizer(tokenizers.models.WordPiece.from_file(str(vocab), unk_token="[UNK]"))
    tok.normalizer = tokenizers.normalizers.BertNormalizer(lowercase=lowercase)
    tok.pre_tokenizer = tokenizers.pre_tokenizers.BertPreTokenizer()
    cls_id, sep_id = tok.token_to_id("[CLS]"), tok.token_to_id("[SEP]")
    if cls_id is None or sep_id is None:
        raise ValueError(f"{vocab}: vocabulary lacks [CLS] or [SEP]")
    tok.post_processor = tokenizers.processors.BertProcessing(("[SEP]", sep_id), ("[CLS]", cls_id))
    tok.decoder = tokenizers.decoders.WordPiece()
    return tok


def pad_id(tok: tokenizers.Tokenizer) -> int:
    """Id of the [PAD] token (0 in every BERT vocabulary we know, but read it, do not assume)."""
    for token in ("[PAD]", "<pad>"):
        tid = tok.token_to_id(token)
        if tid is not None:
            return int(tid)
    return 0


def tokenize(
    tok: tokenizers.Tokenizer,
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
    # tokenizers mutates its own truncation state; set it for this call only.
    tok.enable_truncation(max_length=max_tokens)
    try:
        encodings = tok.encode_batch(prepared)
    finally:
        tok.no_truncation()
    for i, enc in enumerate(encodings):
        length = len(enc.ids)
        ids_NxL[i, :length] = enc.ids
        mask_NxL[i, :length] = np.asarray(enc.attention_mask, bool)
        type_NxL[i, :length] = enc.type_ids
    return ids_NxL, mask_NxL, type_NxL
