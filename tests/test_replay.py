"""experiments/replay.py end to end on a tiny run folder: a minimal run that load_predictor reads
(config.json and one finished checkpoint of an initialised tiny model) and a synthetic episode;
the streamed per-frame predictions against `make_predict` on the episode's offline windows."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np

from data_pipeline.episode_file import read_episode
from data_pipeline.synthetic import PRESETS, write_synthetic_dataset
from experiments import replay
from tests.cli_helpers import run
from tests.test_predictor_stream import offline_batches
from vitacphys_jax import checkpoint
from vitacphys_jax.batch_spec import random_batch, required_input_keys
from vitacphys_jax.config import model_preset
from vitacphys_jax.inference import load_predictor
from vitacphys_jax.ontology import CLASS_NAMES
from vitacphys_jax.predictor import ViTacPhys


def tiny_run(folder, cfg):
    """The files of a finished one-epoch run of one seed (the seed axis of the train state)."""
    batch = random_batch(0, cfg, 1)
    v = ViTacPhys(cfg).init(jax.random.key(0), {k: batch[k] for k in required_input_keys(cfg)})

    def stack(tree):
        return jax.tree.map(lambda x: np.asarray(x)[None], tree)

    state = {
        "params": stack(v["params"]),
        "batch_stats": stack(v["batch_stats"]),
        "normalizer": {"mu": np.zeros(1, np.float32), "sigma": np.ones(1, np.float32)},
    }
    payload = {"model": dataclasses.asdict(cfg), "train": {"epochs": 1}, "seeds": [0]}
    folder.mkdir(parents=True)
    rows = {"rows": {"tiny": {"fingerprint": "f0", "payload": payload}}}
    (folder / "config.json").write_text(json.dumps(rows))
    manager = checkpoint.checkpoint_manager(folder / "checkpoints")
    checkpoint.save_checkpoint(manager, 1, state, {"epoch": 1, "chunk": 0, "fingerprint": "f0"})
    manager.close()
    return folder


def test_replay_prints_votes_against_labels_and_writes_json_and_plot(tmp_path):
    data = tmp_path / "data"
    write_synthetic_dataset(data, PRESETS["tiny"])
    run_dir = tiny_run(tmp_path / "run", model_preset("tiny"))
    episode = min((data / "episodes").glob("*.hdf5"))
    out = tmp_path / "out"
    code, stdout, stderr = run(
        replay.main, [str(episode), "--run", str(run_dir), "--no-text", "--out", str(out)]
    )
    assert code == 0, stderr[-3000:]
    summary = json.loads((out / "replay.json").read_text())
    assert (out / "replay.png").stat().st_size > 0
    frames = summary["per_frame"]
    c = summary["contact_index_file"]
    assert summary["contact_index_detected"] == c and len(frames) == summary["frames"] == 12
    assert [f["valid"] for f in frames] == [t >= c for t in range(12)]
    assert summary["voted"]["n_votes"] == 12 - c
    last = frames[-1]
    assert summary["voted"]["props"] == [
        1, last["voted_mass_class"], last["voted_stiffness_bin"], last["voted_friction_class"]
    ]
    for k in ("mass_class", "friction_class", "stiffness_bin"):
        assert summary["correct"][k] == (summary["voted"][k] == summary["labels"][k])
    # the voted mass class is the majority of the printed per-frame ones
    per_frame = [f["mass_class"] for f in frames if f["valid"]]
    assert np.bincount(per_frame, minlength=3)[summary["voted"]["mass_class"]] == max(
        np.bincount(per_frame, minlength=3)
    )
    label = CLASS_NAMES[summary["labels"]["mass_class"]]
    assert f"label {label:>6}" in stdout and "frame    0  no contact" in stdout
    assert summary["latency_ms"]["median"] > 0
    assert jnp.isfinite(summary["voted"]["stiffness"])

    recorded = read_episode(episode, fields=("rgb", "tactile"))
    predict, variables, _, _ = load_predictor(run_dir, 0)
    offline = offline_batches(recorded["rgb"], recorded["tactile"], c)
    want = jax.device_get(jax.jit(predict)(variables, offline))
    streamed = frames[c:]
    np.testing.assert_array_equal([f["mass_class"] for f in streamed], want["mass_class"])
    np.testing.assert_array_equal([f["friction_class"] for f in streamed], want["friction_class"])
    np.testing.assert_allclose([f["mass_probs"] for f in streamed], want["mass_probs"], atol=1e-6)
    np.testing.assert_allclose([f["stiffness"] for f in streamed], want["stiffness"], rtol=1e-5)
