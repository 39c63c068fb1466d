"""The validator catches each listed defect with a message naming the file and the field."""

import csv
import shutil

import h5py
import numpy as np
import pytest

from data_pipeline import validate as V
from data_pipeline.dataset_format import DatasetError, episode_path, list_episode_ids
from data_pipeline.loader import load_dataset
from data_pipeline.synthetic import SyntheticConfig, write_synthetic_dataset

CONFIG = SyntheticConfig(n_categories=2, objects_per_category=3, n_ood_pairs=1, n_frames=8)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clean")
    write_synthetic_dataset(folder, CONFIG)
    return folder


@pytest.fixture
def copy(clean, tmp_path):
    target = tmp_path / "data"
    shutil.copytree(clean, target)
    return target


def _edit_objects(folder, edit):
    with open(folder / "objects.csv", newline="") as f:
        reader = csv.DictReader(f)
        columns, rows = reader.fieldnames, list(reader)
    rows = edit(rows)
    with open(folder / "objects.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)


def _rewrite_dataset(folder, episode_id, name, value):
    with h5py.File(episode_path(folder, episode_id), "a") as f:
        del f[name]
        f.create_dataset(name, data=value)


def _has(problems, file, field, words=""):
    return any(p.file == file and p.field == field and words in p.message for p in problems)


def test_clean_dataset_is_valid_and_cli_exits_zero(clean, capsys):
    assert V.validate_dataset(clean) == []
    assert V.main([str(clean)]) == 0
    assert "valid" in capsys.readouterr().out


def test_missing_and_extra_objects(copy):
    first = list_episode_ids(copy)[0]
    first_object = first.split("-")[0]
    for episode_id in list_episode_ids(copy):
        if episode_id.startswith(first_object):
            episode_path(copy, episode_id).unlink()
    last_object = list_episode_ids(copy)[-1].split("-")[0]
    _edit_objects(copy, lambda rows: [r for r in rows if r["object_id"] != last_object])
    problems = V.validate_dataset(copy)
    assert _has(problems, "objects.csv", f"object {first_object}", "missing object")
    assert _has(problems, f"episodes/{first}.hdf5", "file", "listed in manifest.json but missing")
    extra = [p for p in problems if p.field == "@object_id"]
    assert extra and all("extra object" in p.message and last_object in p.message for p in extra)


@pytest.mark.parametrize(
    "name,value,field,words",
    [
        ("rgb", np.zeros((8, 90, 160), np.uint8), "/rgb", "shape"),
        ("tactile", np.zeros((8, 180, 40), np.float32), "/tactile", "dtype"),
        ("timestamps", np.array([0, 1, 2, np.nan, 4, 5, 6, 7.0]), "/timestamps", "non-finite"),
        ("timestamps", np.zeros(8), "/timestamps", "increasing"),
    ],
)
def test_wrong_arrays(copy, name, value, field, words):
    episode_id = list_episode_ids(copy)[3]
    _rewrite_dataset(copy, episode_id, name, value)
    problems = V.validate_dataset(copy)
    assert _has(problems, f"episodes/{episode_id}.hdf5", field, words), problems
    assert _has(problems, f"episodes/{episode_id}.hdf5", "sha256", "checksum mismatch")


def test_contact_index_out_of_range_and_missing_attr(copy):
    a, b = list_episode_ids(copy)[:2]
    with h5py.File(episode_path(copy, a), "a") as f:
        f.attrs["contact_index"] = 8
    with h5py.File(episode_path(copy, b), "a") as f:
        del f.attrs["protocol"]
    problems = V.validate_dataset(copy, checksums=False)
    assert _has(problems, f"episodes/{a}.hdf5", "@contact_index", "out of range")
    assert _has(problems, f"episodes/{b}.hdf5", "@protocol", "missing attribute")


def test_truncated_hdf5(copy):
    episode_id = list_episode_ids(copy)[5]
    path = episode_path(copy, episode_id)
    path.write_bytes(path.read_bytes()[:20000])
    problems = V.validate_dataset(copy)
    assert any(
        p.file == f"episodes/{episode_id}.hdf5" and "cannot" in p.message for p in problems
    ), problems


def test_object_values_missing_label_and_small_category(copy):
    def edit(rows):
        rows[0]["friction_mean"] = ""
        rows[1]["mass_g_mean"] = "-3"
        rows[2]["stiffness_n_per_mm_std"] = "nan"
        rows[3]["category"] = "lonely"
        return rows

    _edit_objects(copy, edit)
    problems = V.validate_dataset(copy)
    assert _has(problems, "objects.csv", "row 1.friction_mean", "missing value")
    assert _has(problems, "objects.csv", "row 2.mass_g_mean", "out of range")
    assert _has(problems, "objects.csv", "row 3.stiffness_n_per_mm_std", "not finite")
    assert _has(problems, "objects.csv", "category lonely", "at least 3")
    assert _has(problems, "objects.csv", "sha256", "checksum mismatch")
    assert _has(problems, "ontology.json", "objects_sha256", "different objects.csv")


def test_manifest_extra_file_and_counts(copy):
    source = episode_path(copy, list_episode_ids(copy)[0])
    shutil.copy(source, episode_path(copy, "stray-episode"))
    problems = V.validate_dataset(copy)
    assert _has(problems, "episodes/stray-episode.hdf5", "file", "not listed in manifest.json")
    assert _has(problems, "manifest.json", "counts.episodes")
    assert _has(problems, "episodes/stray-episode.hdf5", "@episode_id", "differs from file stem")
    (copy / "manifest.json").unlink()
    assert _has(V.validate_dataset(copy), "manifest.json", "file", "missing")


def test_cli_and_loader_report_every_problem(copy, capsys):
    ids = list_episode_ids(copy)
    for episode_id in ids[:2]:
        with h5py.File(episode_path(copy, episode_id), "a") as f:
            f.attrs["contact_index"] = 99
    assert V.main([str(copy)]) == 1
    out = capsys.readouterr().out
    for episode_id in ids[:2]:
        assert f"episodes/{episode_id}.hdf5: @contact_index: 99 out of range" in out
    with pytest.raises(DatasetError) as info:
        load_dataset(copy, progress=False)
    assert sorted(map(str, info.value.problems)) == sorted(map(str, V.validate_dataset(copy)))


def spy_on_pools(monkeypatch):
    """The pools `validate_dataset` starts (None for inline), recorded as they are made."""
    pools = []

    def spawn_pool(processes, **kwargs):
        pools.append(real(processes, **kwargs))
        return pools[-1]

    real = V.spawn_pool
    monkeypatch.setattr(V, "spawn_pool", spawn_pool)
    return pools


def test_worker_processes_find_the_same_problems_in_the_same_order(copy, monkeypatch):
    ids = list_episode_ids(copy)
    truncated = episode_path(copy, ids[5])
    truncated.write_bytes(truncated.read_bytes()[:20000])
    _rewrite_dataset(copy, ids[3], "timestamps", np.zeros(8))  # also a checksum mismatch
    with h5py.File(episode_path(copy, ids[1]), "a") as f:
        del f.attrs["protocol"]
    pools = spy_on_pools(monkeypatch)
    inline = V.validate_dataset(copy, processes=0)
    fields = {p.field for p in inline}
    assert {"/timestamps", "sha256", "@protocol"} <= fields, inline
    assert any(p.file == f"episodes/{ids[5]}.hdf5" and "cannot" in p.message for p in inline)
    assert V.validate_dataset(copy, processes=2) == inline
    assert pools[0] is None and pools[1] is not None  # inline, then a real pool
