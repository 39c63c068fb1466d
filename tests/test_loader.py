"""Loading a dataset onto the device: frames, flows, labels and text line up with the files."""

import jax
import numpy as np
import pytest
from test_validate import spy_on_pools

from data_pipeline import flow_cache as FC
from data_pipeline.dataset_format import (
    DatasetError,
    episode_path,
    read_episode,
    read_objects_table,
)
from data_pipeline.loader import load_dataset
from data_pipeline.ontology import read_ontology
from data_pipeline.synthetic import SyntheticConfig, write_synthetic_dataset
from vitacphys_jax import windows as W

CONFIG = SyntheticConfig(
    n_categories=2, objects_per_category=3, n_ood_pairs=1, n_frames=9, contact_max=4
)


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    folder = tmp_path_factory.mktemp("loader")
    write_synthetic_dataset(folder, CONFIG)
    return load_dataset(folder, text_dim=16, processes=0, progress=False)


def test_episode_table_and_labels(loaded):
    episodes, windows = loaded.episodes, loaded.windows
    assert len(episodes) == windows.length.shape[0] == 2 * CONFIG.n_objects
    assert list(episodes.episode_id) == sorted(episodes.episode_id)
    objects = {r["object_id"]: r for r in read_objects_table(loaded.dataset_dir)}
    ontology = read_ontology(loaded.dataset_dir)
    for i, object_id in enumerate(episodes.object_id):
        row = objects[object_id]
        want_mass = sum(row["mass_g_mean"] >= b for b in ontology.mass_boundaries)
        want_friction = sum(row["friction_mean"] >= b for b in ontology.friction_boundaries)
        assert (
            int(windows.mass_class[i]) == want_mass
            and int(windows.friction_class[i]) == want_friction
        )
        assert float(windows.stiffness[i]) == np.float32(row["stiffness_n_per_mm_mean"])
    assert (
        windows.text.shape == (len(episodes), 257, 16) and not np.asarray(windows.text_mask).any()
    )


def test_gathered_windows_equal_the_files(loaded):
    folder = loaded.dataset_dir
    picks = [0, 5, len(loaded.episodes) - 1]
    out = W.all_windows(loaded.windows, picks, batch_size=4)
    batch = jax.tree.map(np.asarray, jax.jit(W.gather)(loaded.windows, out["episode"], out["t"]))
    for i in np.flatnonzero(out["weight"] > 0):
        e, t = int(out["episode"][i]), int(out["t"][i])
        episode = read_episode(episode_path(folder, loaded.episodes.episode_id[e]))
        c = episode["attrs"]["contact_index"]
        sampled = [max(t - 28 + 2 * j, c) for j in range(15)]
        np.testing.assert_array_equal(batch["rgb"][i], episode["rgb"][sampled])
        np.testing.assert_array_equal(batch["tactile"][i, ..., 0], episode["tactile"][sampled])
        pairs, rgb_flow, tactile_flow = FC.compute_episode_flow(
            episode["rgb"], episode["tactile"], c
        )
        index = {tuple(map(int, p)): k for k, p in enumerate(pairs)}
        for j in range(14):
            a, b = sampled[j], sampled[j + 1]
            want = np.zeros_like(rgb_flow[0]) if a == b else rgb_flow[index[(a, b)]]
            np.testing.assert_array_equal(batch["rgb_flow"][i, j], want)
            want = np.zeros_like(tactile_flow[0]) if a == b else tactile_flow[index[(a, b)]]
            np.testing.assert_array_equal(batch["tactile_flow"][i, j], want)


def test_text_features_and_splits(loaded):
    n = len(loaded.episodes)
    text = np.random.default_rng(0).normal(size=(n, 257, 8)).astype(np.float16)
    again = load_dataset(
        loaded.dataset_dir, text=text, checksums=False, build_flow=False, progress=False
    )
    np.testing.assert_array_equal(np.asarray(again.windows.text), text)
    assert np.asarray(again.windows.text_mask).all()
    with pytest.raises(DatasetError, match="text features"):
        load_dataset(loaded.dataset_dir, text=text[:-1], build_flow=False, progress=False)
    split = loaded.split("held_out_object", seed=0)
    assert not set(split.test_objects) & set(split.train_objects)
    ood = {r["object_id"] for r in loaded.objects if r.get("ood_pair")}
    assert len(ood) == 2
    assert not ood & {loaded.episodes.object_id[i] for i in split.train}


def test_reading_in_worker_processes_loads_the_same_arrays(loaded, monkeypatch):
    pools = spy_on_pools(monkeypatch)
    again = load_dataset(
        loaded.dataset_dir, text_dim=16, build_flow=False, read_processes=2, progress=False
    )
    assert len(pools) == 1 and pools[0] is not None  # the episodes came through workers
    assert again.episodes.episode_id == loaded.episodes.episode_id
    for name in ("rgb", "tactile", "rgb_flow", "tactile_flow", "length", "contact"):
        np.testing.assert_array_equal(
            np.asarray(getattr(again.windows, name)), np.asarray(getattr(loaded.windows, name))
        )
