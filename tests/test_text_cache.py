"""The description and text-feature cache: layout, order, reuse, resume and staleness."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_describers import make_dataset

import vitacphys_jax.text.encoder as encoder_module
from data_pipeline import dataset_format as fmt
from data_pipeline import text_cache
from data_pipeline.describers import read_precontact_view
from data_pipeline.scene_describer import SceneDescriber
from vitacphys_jax.text import encode_texts, load_text_encoder


class CountingDescriber:
    """Scene texts, counting calls; raises after ``fail_after`` calls (a simulated interruption)."""

    def __init__(self, name="count", fail_after=None):
        self.name, self.calls, self.fail_after = name, [], fail_after

    def describe(self, view):
        if self.fail_after is not None and len(self.calls) >= self.fail_after:
            raise KeyboardInterrupt
        self.calls.append(view.episode_id)
        return SceneDescriber().describe(view)


@pytest.fixture(scope="module")
def minilm():
    return load_text_encoder()


@pytest.fixture()
def root(tmp_path):
    make_dataset(tmp_path)
    return tmp_path


@pytest.fixture()
def encode_calls(monkeypatch):
    """Record the texts of every encode_texts call the cache makes (still encoding them)."""
    calls = []

    def spy(encoder, texts, **kw):
        calls.append(list(texts))
        return encode_texts(encoder, texts, **kw)

    monkeypatch.setattr(encoder_module, "encode_texts", spy)
    return calls


def _ensure(root, ids, describer, **kw):
    return text_cache.ensure_text_features(root, ids, describer, batch_size=2, progress=False, **kw)


def test_layout_order_and_values(root, minilm, encode_calls):
    ids = fmt.list_episode_ids(root)
    feats, mask = _ensure(root, ids[::-1], "scene")
    assert feats.shape == (4, 257, 384) and feats.dtype == np.float16 and mask.dtype == bool
    cache = root / "cache" / "text"
    lines = (cache / "descriptions-scene.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert sorted(r["episode_id"] for r in records) == ids
    assert all(r["describer"] == "scene" and r["text"] for r in records)
    folder = cache / "scene-all-MiniLM-L6-v2"
    assert {p.name for p in folder.iterdir()} == {
        "features.npy",
        "mask.npy",
        "episode_ids.json",
        "index.json",
    }
    texts = {r["episode_id"]: r["text"] for r in records}
    want_f, want_m = encode_texts(minilm, [texts[e] for e in ids[::-1]], batch_size=4)
    np.testing.assert_array_equal(mask, want_m)
    np.testing.assert_allclose(feats.astype(np.float32), want_f, atol=2e-3, rtol=2e-3)
    on_disk = np.load(folder / "features.npy")
    disk_ids = json.loads((folder / "episode_ids.json").read_text())
    assert on_disk.dtype == np.float16 and sorted(disk_ids) == ids
    np.testing.assert_array_equal(on_disk[disk_ids.index(ids[0])], feats[-1])
    # A second call, in another order and with a repeat, is served from the cache.
    encode_calls.clear()
    again_f, again_m = _ensure(root, [ids[1], ids[0], ids[1]], "scene")
    assert encode_calls == []
    np.testing.assert_array_equal(again_f, feats[[2, 3, 2]])
    np.testing.assert_array_equal(again_m, mask[[2, 3, 2]])


def test_descriptions_resume_after_interruption_and_torn_line(root, encode_calls):
    ids = fmt.list_episode_ids(root)
    first = CountingDescriber(fail_after=2)
    with pytest.raises(KeyboardInterrupt):
        text_cache.ensure_descriptions(root, ids, first, progress=False)
    path = text_cache.descriptions_path(root, "count")
    assert len(path.read_text().splitlines()) == 2
    with open(path, "ab") as f:  # a write cut short by the interruption
        f.write(b'{"episode_id": "' + ids[2].encode() + b'", "descr')
    second = CountingDescriber()
    texts = text_cache.ensure_descriptions(root, ids, second, progress=False)
    assert second.calls == ids[2:] and list(texts) == ids
    records = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["episode_id"] for r in records] == ids
    third = CountingDescriber()
    _ensure(root, ids, third)
    assert third.calls == []


def test_concurrent_describing_records_every_episode_once(root):
    ids = fmt.list_episode_ids(root)
    d = CountingDescriber()
    texts = text_cache.ensure_descriptions(root, ids, d, workers=3, progress=False)
    assert sorted(d.calls) == ids and list(texts) == ids
    lines = text_cache.descriptions_path(root, "count").read_text().splitlines()
    assert sorted(json.loads(line)["episode_id"] for line in lines) == ids
    assert texts == {e: SceneDescriber().describe(read_precontact_view(root, e)) for e in ids}
    with pytest.raises(ValueError, match="workers"):
        text_cache.ensure_descriptions(root, ids, d, workers=0)
    with pytest.raises(ValueError, match="batch_size"):
        text_cache.ensure_text_features(root, ids, d, batch_size=0, progress=False)


def test_corrupt_description_file_is_refused_naming_the_line(root):
    path = text_cache.descriptions_path(root, "scene")
    path.parent.mkdir(parents=True)
    path.write_text(
        '{"episode_id": "a", "text": "x"}\nnot json\n{"episode_id": "b", "text": "y"}\n'
    )
    with pytest.raises(ValueError, match=r"descriptions-scene\.jsonl: line 2"):
        text_cache.ensure_descriptions(root, ["a"], "scene", progress=False)


def test_changed_description_and_corrupt_files_are_recomputed(root, encode_calls):
    ids = fmt.list_episode_ids(root)
    _ensure(root, ids, "scene")
    path = text_cache.descriptions_path(root, "scene")
    with open(path, "a") as f:  # a later line replaces the earlier description of ids[1]
        f.write(
            json.dumps({"episode_id": ids[1], "describer": "scene", "text": "A green cup."}) + "\n"
        )
    encode_calls.clear()
    feats, _ = _ensure(root, ids, "scene")
    assert encode_calls == [["A green cup."]]
    folder = root / "cache" / "text" / "scene-all-MiniLM-L6-v2"
    raw = bytearray((folder / "features.npy").read_bytes())
    raw[-1] ^= 0xFF
    (folder / "features.npy").write_bytes(bytes(raw))
    encode_calls.clear()
    again, _ = _ensure(root, ids, "scene")
    assert sorted(text for call in encode_calls for text in call) == sorted(
        text_cache.read_descriptions(path)[0][e] for e in ids
    )
    np.testing.assert_allclose(again.astype(np.float32), feats.astype(np.float32), atol=2e-3)


def test_interrupted_encoding_keeps_finished_chunks(root, monkeypatch):
    ids = fmt.list_episode_ids(root)
    monkeypatch.setattr(text_cache, "CHUNK_BATCHES", 1)
    calls = []

    def flaky(encoder, texts, **kw):
        if len(calls) == 1:
            raise KeyboardInterrupt
        calls.append(list(texts))
        return encode_texts(encoder, texts, **kw)

    monkeypatch.setattr(encoder_module, "encode_texts", flaky)
    with pytest.raises(KeyboardInterrupt):
        _ensure(root, ids, "scene", save_every_s=0.0)
    folder = root / "cache" / "text" / "scene-all-MiniLM-L6-v2"
    assert json.loads((folder / "episode_ids.json").read_text()) == ids[:2]
    calls.clear()
    monkeypatch.setattr(
        encoder_module,
        "encode_texts",
        lambda e, t, **kw: (calls.append(list(t)), encode_texts(e, t, **kw))[1],
    )
    feats, mask = _ensure(root, ids, "scene")
    texts = text_cache.read_descriptions(text_cache.descriptions_path(root, "scene"))[0]
    assert calls == [[texts[e] for e in ids[2:]]]
    assert feats.shape == (4, 257, 384) and mask[:, 0].all()


def test_cli_builds_the_cache_and_prints_a_summary(root, capsys):
    assert text_cache.main([str(root), "--batch-size", "2"]) == 0
    out = capsys.readouterr().out
    assert "encoded now" in out and "4" in out
    folder = root / "cache" / "text" / "scene-all-MiniLM-L6-v2"
    assert len(json.loads((folder / "episode_ids.json").read_text())) == 4
