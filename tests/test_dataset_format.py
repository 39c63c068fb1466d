"""On-disk format: episode and objects-table round trips, refusal of bad input, atomic writes."""

import hashlib
import json

import h5py
import numpy as np
import pytest

from data_pipeline import dataset_format as F


def _episode(T=6, seed=0, **overrides):
    rng = np.random.default_rng(seed)
    arrays = {
        "rgb": rng.integers(0, 256, (T, 90, 160, 3), dtype=np.uint8),
        "tactile": rng.integers(0, 256, (T, 180, 40), dtype=np.uint8),
        "precontact_rgb": rng.integers(0, 256, (5, 90, 160, 3), dtype=np.uint8),
        "timestamps": np.arange(T) / 30.0 + 0.5,
        "attrs": {
            "episode_id": "mug-vertical-00",
            "object_id": "mug",
            "protocol": "vertical",
            "embodiment": "human",
            "trial": 0,
            "contact_index": 2,
            "fps": 30.0,
        },
    }
    arrays.update(overrides)
    return arrays


def test_episode_round_trip(tmp_path):
    episode = _episode(qpos=np.ones((6, 6), np.float32), action=np.zeros((6, 6), np.float32))
    episode["attrs"]["dropped"] = True
    path = F.episode_path(tmp_path, "mug-vertical-00")
    F.write_episode(path, **episode)
    back = F.read_episode(path)
    for name in ("rgb", "tactile", "precontact_rgb", "timestamps", "qpos", "action"):
        np.testing.assert_array_equal(back[name], episode[name])
        assert back[name].dtype == episode[name].dtype
    assert back["attrs"] == {**episode["attrs"], "format_version": 1}
    assert type(back["attrs"]["dropped"]) is bool and type(back["attrs"]["trial"]) is int
    with h5py.File(path) as f:  # ACT's key names for teleoperation data
        assert "observations/qpos" in f and "action" in f
    only = F.read_episode(path, fields=("tactile",))
    assert set(only) == {"tactile", "attrs"}
    assert set(F.read_episode(path, fields=())) == {"attrs"}
    assert F.list_episode_ids(tmp_path) == ["mug-vertical-00"]


BAD_INPUTS = [
    ({"rgb": np.zeros((6, 90, 161, 3), np.uint8)}, "/rgb", "shape"),
    ({"tactile": np.zeros((6, 180, 40), np.int16)}, "/tactile", "dtype"),
    ({"precontact_rgb": np.zeros((4, 90, 160, 3), np.uint8)}, "/precontact_rgb", "shape"),
    ({"timestamps": np.array([0, 1, 2, 2, 3, 4.0])}, "/timestamps", "increasing"),
    ({"timestamps": np.array([0, 1, np.nan, 3, 4, 5.0])}, "/timestamps", "non-finite"),
    ({"qpos": np.zeros((6, 7), np.float32)}, "/observations/qpos", "shape"),
]


@pytest.mark.parametrize("override,field,words", BAD_INPUTS)
def test_write_episode_refuses_bad_arrays(tmp_path, override, field, words):
    path = F.episode_path(tmp_path, "mug-vertical-00")
    with pytest.raises(F.DatasetError) as info:
        F.write_episode(path, **_episode(**override))
    assert any(
        p.file == "episodes/mug-vertical-00.hdf5" and p.field == field and words in p.message
        for p in info.value.problems
    ), info.value
    assert not path.exists() and not list(tmp_path.glob("episodes/*"))


@pytest.mark.parametrize(
    "attrs,field",
    [
        ({"contact_index": 6}, "@contact_index"),
        ({"contact_index": -1}, "@contact_index"),
        ({"protocol": "spinning"}, "@protocol"),
        ({"embodiment": "alien"}, "@embodiment"),
        ({"trial": "first"}, "@trial"),
        ({"episode_id": "other"}, "@episode_id"),
        ({"fps": 0.0}, "@fps"),
    ],
)
def test_write_episode_refuses_bad_attrs(tmp_path, attrs, field):
    episode = _episode()
    episode["attrs"].update(attrs)
    with pytest.raises(F.DatasetError) as info:
        F.write_episode(F.episode_path(tmp_path, "mug-vertical-00"), **episode)
    assert [p.field for p in info.value.problems] == [field]
    episode = _episode()
    del episode["attrs"]["object_id"]
    with pytest.raises(F.DatasetError, match="@object_id: missing attribute"):
        F.write_episode(F.episode_path(tmp_path, "mug-vertical-00"), **episode)


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    path = F.episode_path(tmp_path, "mug-vertical-00")
    original = h5py.Group.create_dataset

    def fail_on_tactile(self, name, *args, **kwargs):
        if name == "tactile":
            raise OSError("disk full")
        return original(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", fail_on_tactile)
    with pytest.raises(OSError, match="disk full"):
        F.write_episode(path, **_episode())
    assert list((tmp_path / "episodes").iterdir()) == []


def test_truncated_episode_is_reported(tmp_path):
    path = F.episode_path(tmp_path, "mug-vertical-00")
    F.write_episode(path, **_episode())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(F.DatasetError, match="episodes/mug-vertical-00.hdf5"):
        F.read_episode(path)


def _object_row(i, **extra):
    return {
        "object_id": f"o{i}",
        "name": f"object, {i}",
        "category": "cup",
        "mass_g_mean": 0.1 + i / 3,
        "mass_g_std": 1e-17,
        "stiffness_n_per_mm_mean": 2.0,
        "stiffness_n_per_mm_std": 0.0,
        "friction_mean": 0.5,
        "friction_std": 0.1,
        **extra,
    }


def test_objects_table_round_trip(tmp_path):
    rows = [
        _object_row(0, colour="red", hue=0.25, ood_pair="p"),
        _object_row(1, hue=None, sim_mass_g=3.5),
    ]
    F.write_objects_table(tmp_path, rows)
    header = (tmp_path / "objects.csv").read_text().splitlines()[0].split(",")
    assert header[: len(F.REQUIRED_COLUMNS)] == list(F.REQUIRED_COLUMNS)
    back = F.read_objects_table(tmp_path)
    assert back[0]["mass_g_mean"] == rows[0]["mass_g_mean"] and back[0]["mass_g_std"] == 1e-17
    assert (
        back[0]["name"] == "object, 0" and back[0]["colour"] == "red" and back[1]["colour"] is None
    )
    assert back[0]["hue"] == 0.25 and back[1]["hue"] is None and back[1]["sim_mass_g"] == 3.5
    assert (
        back[0]["ood_pair"] == "p" and back[1]["ood_pair"] is None and back[0]["sim_mass_g"] is None
    )


def test_objects_table_errors(tmp_path):
    with pytest.raises(F.DatasetError, match="row 2.object_id: duplicate"):
        F.write_objects_table(tmp_path, [_object_row(0), _object_row(0)])
    with pytest.raises(F.DatasetError, match="row 1.friction_std: missing value"):
        F.write_objects_table(tmp_path, [_object_row(0, friction_std=None)])
    F.write_objects_table(tmp_path, [_object_row(0)])
    text = (tmp_path / "objects.csv").read_text().replace(",0.1,1e-17,", ",heavy,1e-17,")
    (tmp_path / "objects.csv").write_text(text)
    with pytest.raises(F.DatasetError, match="row 1.mass_g_mean: 'heavy' is not a number"):
        F.read_objects_table(tmp_path)


def test_manifest_counts_and_checksums(tmp_path):
    F.write_objects_table(tmp_path, [_object_row(0)])
    F.write_episode(F.episode_path(tmp_path, "mug-vertical-00"), **_episode())
    manifest = F.write_manifest(tmp_path)
    assert json.loads((tmp_path / "manifest.json").read_text()) == manifest
    assert manifest["format"] == "vitacphys-dataset" and manifest["format_version"] == 1
    assert manifest["counts"] == {"objects": 1, "episodes": 1}
    for name, digest in manifest["files"].items():
        assert digest == hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
    assert set(manifest["files"]) == {"objects.csv", "episodes/mug-vertical-00.hdf5"}
    with pytest.raises(ValueError, match="episode_id"):
        F.episode_path(tmp_path, "../escape")


def test_content_digest_sees_the_data_not_the_file_bytes(tmp_path):
    from data_pipeline.content_digest import content_digest, main

    def dataset(folder, compression, **episode):
        F.write_objects_table(folder, [_object_row(0)])
        for i in range(2):
            eid = f"mug-vertical-0{i}"
            attrs = {**_episode()["attrs"], "episode_id": eid, "trial": i}
            F.write_episode(
                F.episode_path(folder, eid),
                **_episode(seed=i, attrs=attrs, **episode),
                compression=compression,
            )
        return F.write_manifest(folder)

    gz, raw = dataset(tmp_path / "gz", "gzip"), dataset(tmp_path / "raw", None)
    name = "episodes/mug-vertical-00.hdf5"
    assert gz["files"][name] != raw["files"][name]  # the bytes differ, the data does not
    d = content_digest(tmp_path / "gz", processes=0)
    assert d == content_digest(tmp_path / "raw", processes=0) == content_digest(tmp_path / "gz", 2)
    assert d["episodes"] == 2 and len(d["sha256"]) == 64

    tactile = _episode()["tactile"].copy()
    tactile[3, 100, 20] ^= 1  # one bit of one taxel in one frame
    dataset(tmp_path / "bit", "gzip", tactile=tactile)
    dataset(tmp_path / "qpos", "gzip", qpos=np.zeros((6, 6), np.float32))
    dataset(tmp_path / "csv", "gzip")
    assert content_digest(tmp_path / "bit", 0) != d and content_digest(tmp_path / "qpos", 0) != d
    F.write_objects_table(tmp_path / "csv", [_object_row(0, friction_std=0.2)])
    assert content_digest(tmp_path / "csv", 0) != d

    # The whole is sha256 over objects.csv's digest and then each episode's, in sorted id order.
    whole = hashlib.sha256(bytes.fromhex(d["objects_sha256"]))
    for episode_id in sorted(d["per_episode"]):
        whole.update(bytes.fromhex(d["per_episode"][episode_id]))
    assert whole.hexdigest() == d["sha256"]
    objects_bytes = (tmp_path / "gz" / "objects.csv").read_bytes()
    assert d["objects_sha256"] == hashlib.sha256(objects_bytes).hexdigest()

    (tmp_path / "gz" / "objects.csv").unlink()
    with pytest.raises(F.DatasetError, match="objects.csv: file: missing"):
        content_digest(tmp_path / "gz", 0)
    assert main([str(tmp_path / "raw"), "--processes", "0"]) == 0


def test_content_digest_names_the_episodes_that_differ(tmp_path, capsys):
    from data_pipeline.content_digest import main

    def dataset(folder, tactile_of_trial_1=None, n=3):
        F.write_objects_table(folder, [_object_row(0)])
        for i in range(n):
            eid = f"mug-vertical-0{i}"
            attrs = {**_episode()["attrs"], "episode_id": eid, "trial": i}
            changed = i == 1 and tactile_of_trial_1 is not None
            extra = {"tactile": tactile_of_trial_1} if changed else {}
            F.write_episode(F.episode_path(folder, eid), **_episode(seed=i, attrs=attrs, **extra))

    tactile = _episode(seed=1)["tactile"].copy()
    tactile[0, 0, 0] ^= 1
    dataset(tmp_path / "a")
    dataset(tmp_path / "b", tactile_of_trial_1=tactile)
    dataset(tmp_path / "c", n=2)
    listing = tmp_path / "a.json"
    assert main([str(tmp_path / "a"), "--processes", "0", "--write", str(listing)]) == 0
    written = json.loads(listing.read_text())
    assert sorted(written["per_episode"]) == [f"mug-vertical-0{i}" for i in range(3)]
    capsys.readouterr()

    # Against a folder and against the file written on "another machine": the same answer.
    for other in (tmp_path / "a", listing):
        assert main([str(tmp_path / "a"), "--processes", "0", "--against", str(other)]) == 0
        assert "same content" in capsys.readouterr().out
    for other in (tmp_path / "a", listing):
        assert main([str(tmp_path / "b"), "--processes", "0", "--against", str(other)]) == 1
        out = capsys.readouterr().out
        assert "objects.csv: same" in out and "episodes that differ: 1 of the 3 in both" in out
        assert "  mug-vertical-01" in out and "mug-vertical-00" not in out.split("against")[1]
    assert main([str(tmp_path / "c"), "--processes", "0", "--against", str(listing)]) == 1
    out = capsys.readouterr().out
    assert "episodes that differ: 0 of the 2 in both" in out
    assert "only in the other: 1 (first: mug-vertical-02)" in out
    F.write_objects_table(tmp_path / "c", [_object_row(0, friction_std=0.2)])
    assert main([str(tmp_path / "c"), "--processes", "0", "--against", str(listing)]) == 1
    assert "objects.csv: differs" in capsys.readouterr().out

    listing.write_text(json.dumps({"sha256": "x"}))
    assert main([str(tmp_path / "a"), "--processes", "0", "--against", str(listing)]) == 1
    err = capsys.readouterr().err
    assert f"{listing}: per_episode: missing (expected a file written by --write)" in err
