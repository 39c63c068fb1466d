"""Episode files written by worker processes equal those written inline; errors reach the caller."""

import multiprocessing
import pickle

import numpy as np
import pytest
from test_dataset_format import _episode as format_episode

from data_pipeline import dataset_format as F
from data_pipeline.dataset_layout import DatasetError, Problem
from data_pipeline.episode_writer import EpisodeWriter


def _episode(i):
    eid = f"mug-vertical-{i:02d}"
    episode = format_episode(seed=i)
    episode["attrs"] = {**episode["attrs"], "episode_id": eid, "trial": i}
    return eid, episode


def _write_all(folder, processes, n=7):
    # max_pending 2 makes the writer wait for old writes while submitting new ones
    with EpisodeWriter(processes, max_pending=2) as writer:
        for i in range(n):
            eid, episode = _episode(i)
            writer.submit(F.episode_path(folder, eid), **episode)
        if processes:  # the pool really runs: its workers are child processes of this one
            assert multiprocessing.active_children()
    return sorted((folder / "episodes").glob("*.hdf5"))


def test_workers_write_the_same_episodes_as_inline(tmp_path):
    (tmp_path / "inline" / "episodes").mkdir(parents=True)
    (tmp_path / "pool" / "episodes").mkdir(parents=True)
    inline = _write_all(tmp_path / "inline", 0)
    pooled = _write_all(tmp_path / "pool", 2)
    assert [p.name for p in inline] == [p.name for p in pooled] and len(pooled) == 7
    for a, b in zip(inline, pooled):
        x, y = F.read_episode(a), F.read_episode(b)
        assert x["attrs"] == y["attrs"]
        for name in ("rgb", "tactile", "precontact_rgb", "timestamps"):
            np.testing.assert_array_equal(x[name], y[name])
    assert not list((tmp_path / "pool" / "episodes").glob("*.tmp*"))  # no temporary left over


def test_a_bad_episode_fails_in_the_caller_with_the_validators_problems(tmp_path):
    (tmp_path / "episodes").mkdir()
    good_id, good = _episode(0)
    bad_id, bad = _episode(1)
    bad["tactile"] = bad["tactile"][:, :, :7]  # wrong width
    with pytest.raises(DatasetError) as info, EpisodeWriter(2) as writer:
        writer.submit(F.episode_path(tmp_path, good_id), **good)
        writer.submit(F.episode_path(tmp_path, bad_id), **bad)
    assert [p.field for p in info.value.problems] == ["/tactile"]
    assert f"{bad_id}.hdf5" in str(info.value)
    assert F.episode_path(tmp_path, good_id).exists()  # handed over before the error: written
    assert not F.episode_path(tmp_path, bad_id).exists()


def test_dataset_error_survives_pickling_with_its_problems():
    error = DatasetError([Problem("episodes/a.hdf5", "/rgb", "expected uint8")])
    back = pickle.loads(pickle.dumps(error))
    assert back.problems == error.problems and str(back) == str(error)


def test_negative_processes_are_refused():
    with pytest.raises(ValueError, match="processes"):
        EpisodeWriter(-1)
