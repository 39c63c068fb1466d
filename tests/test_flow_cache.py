"""Flow cache: pairs and values, per-pad tactile flow, resume after interruption, atomicity."""

import shutil

import cv2
import h5py
import numpy as np
import pytest

from data_pipeline import flow_cache as FC
from data_pipeline.dataset_format import (
    episode_path,
    list_episode_ids,
    read_episode,
    write_manifest,
)
from data_pipeline.synthetic import SyntheticConfig, write_synthetic_dataset
from vitacphys_jax.windows import flow_pairs

CONFIG = SyntheticConfig(n_categories=1, objects_per_category=3, n_ood_pairs=0, n_frames=7)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("flow")
    write_synthetic_dataset(folder, CONFIG)
    return folder


@pytest.fixture
def fresh(dataset, tmp_path):
    target = tmp_path / "data"
    shutil.copytree(dataset, target, ignore=shutil.ignore_patterns("cache"))
    return target


def _cached(folder, config=FC.DEFAULT_FLOW):
    return sorted(p.name for p in FC.cache_dir(folder, config).iterdir())


def test_shift_gives_the_expected_flow_and_pads_do_not_bleed():
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (120, 220)).astype(np.uint8), (0, 0), 2.0)
    rgb = np.stack(
        [np.repeat(texture[10:100, 10 + s : 170 + s, None], 3, axis=2) for s in (0, 1, 2)]
    )
    pad = cv2.GaussianBlur(rng.integers(0, 256, (80, 60)).astype(np.uint8), (0, 0), 1.5)
    tactile = np.zeros((3, 180, 40), np.uint8)
    for i, s in enumerate((0, 1, 2)):
        tactile[i, :60] = pad[
            5 + s : 65 + s, 10:50
        ]  # only the thumb pad moves (down by 1 px/frame)
        tactile[i, 60:120] = pad[5:65, 10:50]  # index pad static and textured
    pairs, rgb_flow, tactile_flow = FC.compute_episode_flow(rgb, tactile, 0)
    np.testing.assert_array_equal(pairs, [(0, 2), (0, 1)])
    assert rgb_flow.dtype == np.float16 and rgb_flow.shape == (2, 90, 160, 2)
    inner = (slice(20, 70), slice(30, 130))
    # frame content moves left by the crop shift: 2 px for pair (0, 2), 1 px for (0, 1)
    assert np.median(rgb_flow[0][inner][..., 0]) == pytest.approx(-2.0, abs=0.15)
    assert np.median(rgb_flow[1][inner][..., 0]) == pytest.approx(-1.0, abs=0.1)
    assert np.abs(np.median(rgb_flow[0][inner][..., 1])) < 0.1
    assert np.median(tactile_flow[0, 15:45, 10:30, 1]) == pytest.approx(-2.0, abs=0.2)
    # The index pad's flow must not depend on what the thumb pad does (OpenCV's Farneback is not
    # exactly zero on identical images near borders, so compare with a static thumb instead).
    still = tactile.copy()
    still[:, :60] = tactile[0, :60]
    _, _, flow_still = FC.compute_episode_flow(rgb, still, 0)
    np.testing.assert_array_equal(tactile_flow[:, 60:], flow_still[:, 60:])
    stacked = FC.FlowConfig(tactile_per_pad=False)
    _, _, moving_stacked = FC.compute_episode_flow(rgb, tactile, 0, stacked)
    _, _, still_stacked = FC.compute_episode_flow(rgb, still, 0, stacked)
    leak = np.abs(
        moving_stacked[0, 60:70].astype(np.float32) - still_stacked[0, 60:70].astype(np.float32)
    )
    assert (
        leak.max() > 0.1
    )  # computed on the stacked image, thumb motion does bleed into the index pad


def test_build_matches_direct_computation_and_skips_when_done(fresh):
    summary = FC.build_flow_cache(fresh, processes=0, progress=False)
    ids = list_episode_ids(fresh)
    assert summary["computed"] == len(ids) and summary["skipped"] == 0
    for episode_id in ids[:2]:
        episode = read_episode(episode_path(fresh, episode_id))
        c = episode["attrs"]["contact_index"]
        pairs, rgb_flow, tactile_flow = FC.compute_episode_flow(
            episode["rgb"], episode["tactile"], c
        )
        np.testing.assert_array_equal(pairs, flow_pairs(7, c))
        got = FC.read_episode_flow(fresh, episode_id, length=7, contact=c)
        np.testing.assert_array_equal(got[0], rgb_flow)
        np.testing.assert_array_equal(got[1], tactile_flow)
    again = FC.build_flow_cache(fresh, processes=0, progress=False)
    assert again["computed"] == 0 and again["skipped"] == len(ids)


def test_resume_after_interruption_never_exposes_partial_files(fresh, monkeypatch):
    ids = list_episode_ids(fresh)
    calls = {"n": 0}
    original_write = FC.write_flow_file

    def crash_while_writing_the_third(path, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # die half way through writing a file

            def broken_create(self, name, *a, **k):
                if name == "tactile_flow":
                    raise KeyboardInterrupt("killed")
                return original_create(self, name, *a, **k)

            monkeypatch.setattr(h5py.Group, "create_dataset", broken_create)
        return original_write(path, *args, **kwargs)

    original_create = h5py.Group.create_dataset
    monkeypatch.setattr(FC, "write_flow_file", crash_while_writing_the_third)
    with pytest.raises(KeyboardInterrupt):
        FC.build_flow_cache(fresh, processes=0, progress=False)
    monkeypatch.undo()
    files = _cached(fresh)
    assert files == sorted(
        ["params.json", *(f"{e}.hdf5" for e in ids[:2])]
    )  # no temp, no partial file
    resumed = FC.build_flow_cache(fresh, processes=0, progress=False)
    assert resumed["computed"] == len(ids) - 2 and resumed["skipped"] == 2
    reference = fresh.parent / "reference"
    shutil.copytree(fresh, reference, ignore=shutil.ignore_patterns("cache"))
    FC.build_flow_cache(reference, processes=2, progress=False)  # also checks the process pool
    for episode_id in ids:
        c = read_episode(episode_path(fresh, episode_id), fields=())["attrs"]["contact_index"]
        a = FC.read_episode_flow(fresh, episode_id, length=7, contact=c)
        b = FC.read_episode_flow(reference, episode_id, length=7, contact=c)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_changed_parameters_or_episode_invalidate(fresh):
    FC.build_flow_cache(fresh, processes=0, progress=False)
    other = FC.FlowConfig(rgb=FC.FarnebackParams(winsize=21))
    assert other.key() != FC.DEFAULT_FLOW.key()
    assert FC.FlowConfig(tactile_per_pad=False).key() != FC.DEFAULT_FLOW.key()
    assert FC.build_flow_cache(fresh, other, processes=0, progress=False)["computed"] == len(
        list_episode_ids(fresh)
    )
    episode_id = list_episode_ids(fresh)[0]
    with h5py.File(episode_path(fresh, episode_id), "a") as f:
        f.attrs["trial"] = 7  # any rewrite of an episode changes its checksum
    write_manifest(fresh)
    assert FC.build_flow_cache(fresh, processes=0, progress=False)["computed"] == 1
    with pytest.raises(ValueError, match="poly_n"):
        FC.FarnebackParams(poly_n=6)
