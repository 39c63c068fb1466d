"""The synthetic dataset is valid and seeded; its signals and labels follow object properties."""

import numpy as np
import pytest

from data_pipeline.dataset_format import (
    episode_path,
    list_episode_ids,
    read_episode,
    read_objects_table,
)
from data_pipeline.synthetic import SyntheticConfig, write_synthetic_dataset
from data_pipeline.validate import validate_dataset

CONFIG = SyntheticConfig(n_categories=2, objects_per_category=3, n_ood_pairs=1, n_frames=8)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("syn_a"), tmp_path_factory.mktemp("syn_b")
    write_synthetic_dataset(a, CONFIG)
    write_synthetic_dataset(b, CONFIG)
    return a, b


def test_valid_and_deterministic(pair):
    a, b = pair
    assert validate_dataset(a) == []
    assert (a / "objects.csv").read_bytes() == (b / "objects.csv").read_bytes()
    assert list_episode_ids(a) == list_episode_ids(b)
    for episode_id in list_episode_ids(a)[:3]:
        x, y = read_episode(episode_path(a, episode_id)), read_episode(episode_path(b, episode_id))
        for key in ("rgb", "tactile", "precontact_rgb"):
            np.testing.assert_array_equal(x[key], y[key])


def test_measured_labels_track_truth_and_ood_pairs(pair):
    rows = read_objects_table(pair[0])
    for row in rows:
        assert row["mass_g_mean"] == pytest.approx(row["sim_mass_g"], rel=0.02, abs=0.2)
        assert row["friction_mean"] == pytest.approx(row["sim_friction"], rel=0.05)
        assert row["stiffness_n_per_mm_mean"] == pytest.approx(
            row["sim_stiffness_n_per_mm"], rel=0.1
        )
    twins = [r for r in rows if r["ood_pair"] == "pair0"]
    assert len(twins) == 2 and twins[0]["category"] == twins[1]["category"]
    assert [twins[0][f"colour_{c}"] for c in "rgb"] == [twins[1][f"colour_{c}"] for c in "rgb"]
    assert twins[1]["sim_mass_g"] == pytest.approx(4 * twins[0]["sim_mass_g"])


def test_tactile_pressure_grows_with_mass_over_friction(pair):
    folder = pair[0]
    rows = {r["object_id"]: r for r in read_objects_table(folder)}
    load, pressure = [], []
    for episode_id in list_episode_ids(folder):
        episode = read_episode(episode_path(folder, episode_id), fields=("tactile",))
        row = rows[episode["attrs"]["object_id"]]
        load.append(row["sim_mass_g"] / row["sim_friction"])
        pressure.append(episode["tactile"][-1].astype(np.float64).max())
        assert not episode["tactile"][
            : episode["attrs"]["contact_index"]
        ].any()  # silent before contact
    rho = np.corrcoef(np.argsort(np.argsort(load)), np.argsort(np.argsort(pressure)))[0, 1]
    assert rho > 0.5
