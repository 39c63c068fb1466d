"""The grasping experiment's checks before the predictor enters the loop: one ontology for the
predictor's classes and the policy's token, and the run's own text prior (never zeros)."""

import json

import numpy as np
import pytest

from data_pipeline.ontology import ONTOLOGY_FORMAT, ONTOLOGY_VERSION
from experiments.grasping_run import check_predictor_ontology, predictor_text
from vitacphys_jax.config import model_preset
from vitacphys_jax.ontology import fit_ontology

RNG = np.random.default_rng(0)
MASS, FRICTION = RNG.uniform(20, 900, 40), RNG.uniform(0.2, 1.2, 40)
STIFF = RNG.uniform(0.1, 30, 40)
HUMAN = fit_ontology(MASS, FRICTION, STIFF)
ROBOT = fit_ontology(MASS[:30], FRICTION[:30], STIFF[:30])  # fitted on a subset, as robot data


def write_run(folder, data_dir, text=None):
    folder.mkdir(parents=True, exist_ok=True)
    dataset = {"dir": str(data_dir), "text": text or {}}
    (folder / "config.json").write_text(json.dumps({"dataset": dataset}))
    return folder


def write_ontology_file(folder, ontology):
    folder.mkdir(parents=True, exist_ok=True)
    record = {"format": ONTOLOGY_FORMAT, "format_version": ONTOLOGY_VERSION, **ontology.to_dict()}
    (folder / "ontology.json").write_text(json.dumps(record))
    return folder


def test_the_two_ontologies_class_objects_differently():
    # what the check guards against: one index, two meanings
    assert HUMAN != ROBOT
    assert np.any(
        np.asarray(HUMAN.friction_class(FRICTION)) != np.asarray(ROBOT.friction_class(FRICTION))
    ) or np.any(np.asarray(HUMAN.stiffness_bin(STIFF)) != np.asarray(ROBOT.stiffness_bin(STIFF)))


def test_a_predictor_of_its_training_datas_ontology_is_accepted(tmp_path):
    data = write_ontology_file(tmp_path / "transfer", HUMAN)
    run = write_run(tmp_path / "run", data)
    check_predictor_ontology(run, HUMAN, data)
    check_predictor_ontology(run, HUMAN, None)  # the robot dataset may share it


def test_a_predictor_of_another_ontology_is_refused_with_what_to_pass(tmp_path):
    data = write_ontology_file(tmp_path / "transfer", HUMAN)
    run = write_run(tmp_path / "run", data)
    with pytest.raises(ValueError, match=f"--ontology {data}"):
        check_predictor_ontology(run, ROBOT, None)


def test_a_moved_training_folder_needs_the_ontology_named(tmp_path):
    run = write_run(tmp_path / "run", tmp_path / "gone")
    with pytest.raises(ValueError, match="pass --ontology"):
        check_predictor_ontology(run, HUMAN, None)
    check_predictor_ontology(run, HUMAN, tmp_path / "copy")  # the caller named it


def test_a_model_with_text_is_never_given_zeros(tmp_path):
    cfg = model_preset("cpu")
    assert cfg.uses_text
    run = write_run(
        tmp_path / "run",
        tmp_path / "data",
        {"encoder": "all-MiniLM-L6-v2", "encoder_fingerprint": {"weights_sha256": "0" * 64}},
    )
    with pytest.raises(ValueError, match="cannot be read.*pass --encoder"):
        predictor_text(run, cfg, None, [], encoder=tmp_path / "no-encoder")
    with pytest.raises(ValueError, match="pass --encoder with the run's encoder"):
        predictor_text(run, cfg, None, [])  # the bundled encoder, other weights than recorded


def test_a_model_without_text_gets_the_empty_prior(tmp_path):
    cfg = model_preset("cpu", ablation="no_text")
    text, record = predictor_text(write_run(tmp_path / "run", tmp_path), cfg, None, ["a", "b"])
    assert record["source"].startswith("none")
    features, mask = text["a"]
    assert features.shape[-1] == cfg.text_dim and not np.any(mask)
