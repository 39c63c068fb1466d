"""Config validation names the bad field; presets are consistent."""

import dataclasses

import pytest

from vitacphys_jax.config import (
    ABLATIONS,
    ALL_STREAMS,
    ModelConfig,
    TrainConfig,
    model_preset,
    train_preset,
)


@pytest.mark.parametrize("name", ["paper", "cpu", "tiny"])
def test_presets_build(name):
    cfg = model_preset(name)
    assert cfg.streams == ALL_STREAMS and cfg.uses_text
    assert cfg.fused_dim == 2 * cfg.model_dim + cfg.text_proj_dim
    assert isinstance(train_preset(name), TrainConfig)


def test_paper_preset_is_the_paper():
    cfg = model_preset("paper")
    assert cfg.resnet_widths == (64, 128, 256, 512) and cfg.resnet_blocks == (2, 2, 2, 2)
    assert (cfg.model_dim, cfg.text_proj_dim, cfg.ordinal_scale) == (512, 256, 15.0)
    assert 2 * cfg.model_dim == 1024 and cfg.text_dim == 768
    t = train_preset("paper")
    assert (t.learning_rate, t.weight_decay, t.batch_size, t.epochs) == (5e-5, 1e-4, 32, 30)
    assert (t.task_weighting, t.gradnorm_alpha, t.gradnorm_lr) == ("gradnorm", 1.5, 5e-4)


@pytest.mark.parametrize(
    "field, value",
    [
        ("ablation", "no_audio"),
        ("head", "softmax"),
        ("compute_dtype", "float16"),
        ("input_downscale", 3),
        ("num_heads", 7),
        ("resnet_blocks", (2, 2)),
        ("stream_dim", 0),
    ],
)
def test_model_config_rejects(field, value):
    with pytest.raises(ValueError, match=field.split("_")[0]):
        dataclasses.replace(ModelConfig(), **{field: value})


@pytest.mark.parametrize(
    "field, value",
    [
        ("task_weighting", "uncertainty"),
        ("learning_rate", 0.0),
        ("lr_schedule", "step"),
        ("manual_weights", (1.0, 1.0)),
        ("batch_size", 0),
    ],
)
def test_train_config_rejects(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(TrainConfig(), **{field: value})


def test_ablation_streams():
    expect = {
        "none": 4,
        "no_tactile_content": 3,
        "no_visual_content": 3,
        "no_visual_flow": 3,
        "no_tactile_flow": 3,
        "no_flow": 2,
        "text_only": 0,
        "no_text": 4,
    }
    for ablation in ABLATIONS:
        cfg = model_preset("tiny", ablation=ablation)
        assert len(cfg.streams) == expect[ablation], ablation
    assert model_preset("tiny", ablation="no_text").fused_dim == 16
    assert model_preset("tiny", ablation="text_only").fused_dim == 8
    with pytest.raises(ValueError, match="unknown model preset"):
        model_preset("huge")
