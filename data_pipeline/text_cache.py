"""Cached pre-contact descriptions and frozen-encoder text features, next to the dataset.

Layout (docs/text_prior.md)::

  DIR/cache/text/descriptions-<describer>.jsonl      {"episode_id", "describer", "text"} per line
  DIR/cache/text/<describer>-<encoder>/features.npy  (N, 257, D) float16: F_sent then 256 tokens
  DIR/cache/text/<describer>-<encoder>/mask.npy      (N, 257) bool, True where a row is real
  DIR/cache/text/<describer>-<encoder>/episode_ids.json   the N episode ids, row order
  DIR/cache/text/<describer>-<encoder>/index.json    encoder fingerprint, per-row text hashes,
                                                     sha256 of the three files above (written last)

Descriptions are appended one line per episode as they are produced (flushed and synced), so an
interrupted run of a slow or paid describer keeps everything it got; a torn last line is dropped
and the file rewritten atomically on the next run. Feature files are written atomically, every
``save_every_s`` seconds and at the end; ``index.json`` goes last and carries the other files'
checksums, so a crash between writes is detected and the features are recomputed rather than
trusted. Rows are recomputed when their description changed or the encoder (weights, pooling,
lengths) differs from the one that wrote them.

CLI: ``python -m data_pipeline.text_cache DIR [--describer scene|vlm] [--encoder FOLDER]``.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import pathlib
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed

import numpy as np
from tqdm import tqdm

from data_pipeline import dataset_format as fmt
from data_pipeline.describers import (
    Describer,
    check_describer_name,
    make_describer,
    objects_by_id,
    read_precontact_view,
)

CACHE_SUBDIR = pathlib.Path("cache") / "text"
CACHE_VERSION = 1
CHUNK_BATCHES = 8  # encoder batches between chances to save (and to resume from)


def text_cache_dir(dataset_dir: str | os.PathLike) -> pathlib.Path:
    return pathlib.Path(dataset_dir) / CACHE_SUBDIR


def descriptions_path(dataset_dir: str | os.PathLike, describer: str) -> pathlib.Path:
    return text_cache_dir(dataset_dir) / f"descriptions-{check_describer_name(describer)}.jsonl"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _resolve(describer: str | Describer) -> Describer:
    resolved = make_describer(describer) if isinstance(describer, str) else describer
    if not isinstance(resolved, Describer):
        raise TypeError(f"{describer!r} does not implement the Describer protocol")
    check_describer_name(resolved.name)
    return resolved


def read_descriptions(path: str | os.PathLike) -> tuple[dict[str, str], bool]:
    """Descriptions by episode id, and whether the file needs repair (a torn last line).

    A malformed line anywhere but at the end is corruption, not an interruption: ValueError names
    the file and line.
    """
    path = pathlib.Path(path)
    if not path.exists():
        return {}, False
    raw = path.read_bytes()
    lines = raw.split(b"\n")
    torn = bool(lines[-1])  # a complete file ends with "\n", leaving an empty last piece
    texts: dict[str, str] = {}
    for number, line in enumerate(lines[:-1], start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            episode_id, text = record["episode_id"], record["text"]
            if not isinstance(episode_id, str) or not isinstance(text, str):
                raise TypeError("episode_id and text must be strings")
        except (json.JSONDecodeError, KeyError, TypeError, UnicodeDecodeError) as err:
            raise ValueError(f"{path}: line {number}: not a description record ({err})") from None
        texts[episode_id] = text  # a later line for the same episode replaces an earlier one
    return texts, torn


def _rewrite_descriptions(path: pathlib.Path, name: str, texts: dict[str, str]) -> None:
    body = "".join(
        json.dumps({"episode_id": e, "describer": name, "text": t}, ensure_ascii=False) + "\n"
        for e, t in texts.items()
    )
    fmt.atomic_write_bytes(path, body.encode("utf-8"))


def ensure_descriptions(
    dataset_dir: str | os.PathLike,
    episode_ids: Sequence[str],
    describer: str | Describer = "scene",
    *,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, str]:
    """Descriptions of ``episode_ids``, describing (and caching) the missing ones.

    ``workers`` > 1 describes that many episodes concurrently (threads): worth it for a remote
    VLM, where each call waits seconds on the network. Records are appended as they arrive.
    """
    if workers < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    d = _resolve(describer)
    path = descriptions_path(dataset_dir, d.name)
    texts, torn = read_descriptions(path)
    if torn:
        _rewrite_descriptions(path, d.name, texts)
    missing = list(dict.fromkeys(e for e in episode_ids if e not in texts))
    if not missing:
        return {e: texts[e] for e in episode_ids}
    objects = objects_by_id(dataset_dir)

    def describe(episode_id: str) -> str:
        text = d.describe(read_precontact_view(dataset_dir, episode_id, objects))
        if not isinstance(text, str) or not text.strip():
            raise ValueError(f"describer {d.name!r} gave no text for episode {episode_id}")
        return text

    path.parent.mkdir(parents=True, exist_ok=True)
    pool = ThreadPoolExecutor(workers) if workers > 1 else None
    try:
        if pool is None:
            results = ((e, describe(e)) for e in missing)
        else:
            futures = {pool.submit(describe, e): e for e in missing}
            results = ((futures[f], f.result()) for f in as_completed(futures))
        with open(path, "a", encoding="utf-8") as f:
            bar = tqdm(
                results, total=len(missing), desc=f"describe ({d.name})", disable=not progress
            )
            for episode_id, text in bar:
                record = {"episode_id": episode_id, "describer": d.name, "text": text}
                f.write(json.dumps(record, ensure_ascii=False) + "\n")
                f.flush()
                os.fsync(f.fileno())
                texts[episode_id] = text
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    return {e: texts[e] for e in episode_ids}


def encoder_fingerprint(
    encoder_dir: str | os.PathLike | None = None, num_tokens: int = 256
) -> dict:
    """What determines the features, read from the folder without loading the weights."""
    from vitacphys_jax.text.weights import (
        default_encoder_dir,
        encoder_name,
        read_sentence_transformer,
    )

    folder = default_encoder_dir() if encoder_dir is None else pathlib.Path(encoder_dir)
    spec = read_sentence_transformer(folder)
    name = encoder_name(encoder_dir)
    return {
        "version": CACHE_VERSION,
        "encoder": name,
        "weights_sha256": fmt.sha256_file(spec.transformer_dir / "model.safetensors"),
        "dim": spec.bert.hidden_size,
        "num_tokens": num_tokens,
        "max_tokens": min(num_tokens, spec.max_seq_length),
        "pooling": spec.pooling,
        "normalize": spec.normalize,
        "dtype": "float16",
    }


def _npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def _save_features(folder, fingerprint, ids, text_hashes, features, mask) -> None:
    blobs = {
        "features.npy": _npy_bytes(features),
        "mask.npy": _npy_bytes(mask),
        "episode_ids.json": json.dumps(ids).encode("utf-8"),
    }
    for name, blob in blobs.items():
        fmt.atomic_write_bytes(folder / name, blob)
    index = {
        "fingerprint": fingerprint,
        "text_sha256": text_hashes,
        "files_sha256": {name: _sha256(blob) for name, blob in blobs.items()},
    }
    fmt.atomic_write_bytes(folder / "index.json", json.dumps(index, indent=1).encode("utf-8"))


def _load_features(folder: pathlib.Path, fingerprint: dict):
    """(ids, text_hashes, features, mask) of a consistent cache from this encoder, else None."""
    try:
        index = json.loads((folder / "index.json").read_text(encoding="utf-8"))
        if index.get("fingerprint") != fingerprint:
            return None
        for name, digest in index["files_sha256"].items():
            if fmt.sha256_file(folder / name) != digest:
                return None
        ids = json.loads((folder / "episode_ids.json").read_text(encoding="utf-8"))
        features = np.load(folder / "features.npy", allow_pickle=False)
        mask = np.load(folder / "mask.npy", allow_pickle=False)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    width, dim = 1 + fingerprint["num_tokens"], fingerprint["dim"]
    n = len(ids)
    if (
        features.shape != (n, width, dim)
        or mask.shape != (n, width)
        or len(index["text_sha256"]) != n
    ):
        return None
    return ids, list(index["text_sha256"]), features, mask


def _ensure(
    dataset_dir,
    episode_ids,
    describer,
    encoder_dir,
    *,
    batch_size,
    length_buckets,
    workers,
    progress,
    save_every_s,
):
    # Imported here: jax loads only when features are needed (and tests can swap encode_texts).
    from vitacphys_jax.text.encoder import encode_texts, load_text_encoder

    if batch_size < 1:
        raise ValueError(f"batch_size={batch_size} must be >= 1")
    t0 = time.perf_counter()
    d = _resolve(describer)
    before, _ = read_descriptions(descriptions_path(dataset_dir, d.name))
    texts = ensure_descriptions(dataset_dir, episode_ids, d, workers=workers, progress=progress)
    fingerprint = encoder_fingerprint(encoder_dir)
    folder = text_cache_dir(dataset_dir) / f"{d.name}-{fingerprint['encoder']}"
    cached = _load_features(folder, fingerprint)
    ids, hashes, feats, masks = cached if cached else ([], [], None, None)
    want = {e: _sha256(t.encode("utf-8")) for e, t in texts.items()}
    row = {e: i for i, e in enumerate(ids)}
    todo = [e for e in want if e not in row or hashes[row[e]] != want[e]]
    todo_set = set(todo)
    keep = [i for i, e in enumerate(ids) if e not in todo_set]
    ids, hashes = [ids[i] for i in keep], [hashes[i] for i in keep]
    width, dim = 1 + fingerprint["num_tokens"], fingerprint["dim"]
    feats = feats[keep] if feats is not None else np.zeros((0, width, dim), np.float16)
    masks = masks[keep] if masks is not None else np.zeros((0, width), bool)
    device = "-"
    if todo:
        import jax

        device = str(jax.devices()[0])
        encoder = load_text_encoder(encoder_dir)
        if (encoder.dim, encoder.num_tokens) != (dim, fingerprint["num_tokens"]):
            raise RuntimeError("encoder folder changed while the cache was being built")
        new_f, new_m, new_ids = [], [], []
        last_save = time.perf_counter()
        chunk = CHUNK_BATCHES * batch_size
        with tqdm(
            total=len(todo), desc=f"encode ({fingerprint['encoder']})", disable=not progress
        ) as bar:
            for start in range(0, len(todo), chunk):
                part = todo[start : start + chunk]
                done = bar.n
                f32, m = encode_texts(
                    encoder,
                    [texts[e] for e in part],
                    batch_size=batch_size,
                    length_buckets=length_buckets,
                    on_batch=lambda k, done=done: bar.update(done + k - bar.n),
                )
                new_f.append(f32.astype(np.float16))
                new_m.append(m)
                new_ids += part
                if time.perf_counter() - last_save > save_every_s or start + chunk >= len(todo):
                    feats = np.concatenate([feats, *new_f])
                    masks = np.concatenate([masks, *new_m])
                    ids, hashes = ids + new_ids, hashes + [want[e] for e in new_ids]
                    new_f, new_m, new_ids = [], [], []
                    _save_features(folder, fingerprint, ids, hashes, feats, masks)
                    last_save = time.perf_counter()
    order = {e: i for i, e in enumerate(ids)}
    rows = np.asarray([order[e] for e in episode_ids], np.int64)
    stats = {
        "episodes": len(episode_ids),
        "described now": len([e for e in texts if e not in before]),
        "encoded now": len(todo),
        "D": dim,
        "features": str(folder),
        "device": device,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    return feats[rows], masks[rows], stats


def ensure_text_features(
    dataset_dir: str | os.PathLike,
    episode_ids: Sequence[str],
    describer: str | Describer = "scene",
    encoder_dir: str | os.PathLike | None = None,
    batch_size: int = 32,
    *,
    length_buckets: Sequence[int] | None = None,
    workers: int = 1,
    progress: bool = True,
    save_every_s: float = 60.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Text features of ``episode_ids``, computing and caching whatever is missing.

    Args:
      dataset_dir: the dataset folder.
      episode_ids: N episode ids; the output rows follow this order.
      describer: ``"scene"`` (default for simulated data), ``"vlm"`` (configured from the
        environment) or a `Describer` instance.
      encoder_dir: a sentence-transformers folder; None is the bundled all-MiniLM-L6-v2 (D = 384).
      batch_size: texts per encoder forward pass.
      length_buckets: optional padded lengths for the encoder (see `encode_texts`).
      workers: concurrent describer calls (see `ensure_descriptions`).
      progress: show progress bars.
      save_every_s: write partial features at most this often while encoding.

    Returns:
      features (N, 257, D) float16 and mask (N, 257) bool.
    """
    feats, masks, _ = _ensure(
        dataset_dir,
        list(episode_ids),
        describer,
        encoder_dir,
        batch_size=batch_size,
        length_buckets=length_buckets,
        workers=workers,
        progress=progress,
        save_every_s=save_every_s,
    )
    return feats, masks


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m data_pipeline.text_cache",
        description="Describe every episode's pre-contact frames and cache frozen text features.",
    )
    parser.add_argument("dataset_dir", type=pathlib.Path)
    parser.add_argument("--describer", default="scene", choices=("scene", "vlm"))
    parser.add_argument(
        "--encoder",
        type=pathlib.Path,
        default=None,
        help="sentence-transformers folder (default: bundled all-MiniLM-L6-v2)",
    )
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument(
        "--length-buckets",
        default=None,
        help="comma-separated padded lengths, e.g. 64,128,256 (default: 256 only)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=1,
        help="concurrent describer calls (useful for --describer vlm)",
    )
    parser.add_argument("--episodes", nargs="*", default=None, help="episode ids (default: all)")
    args = parser.parse_args(argv)
    episode_ids = args.episodes or fmt.list_episode_ids(args.dataset_dir)
    if not episode_ids:
        parser.error(f"{args.dataset_dir}: no episodes under {fmt.EPISODES_DIR}/")
    buckets = [int(x) for x in args.length_buckets.split(",")] if args.length_buckets else None
    _, _, stats = _ensure(
        args.dataset_dir,
        episode_ids,
        args.describer,
        args.encoder,
        batch_size=args.batch_size,
        length_buckets=buckets,
        workers=args.workers,
        progress=True,
        save_every_s=60.0,
    )
    from rich.console import Console
    from rich.table import Table

    table = Table(title="text cache")
    table.add_column("item")
    table.add_column("value")
    for key, value in stats.items():
        table.add_row(key, str(value))
    Console().print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
