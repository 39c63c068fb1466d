"""Paper reference values, table layout and marks, findings, options and row lists (no training)."""

import math

import pytest

from experiments import ablation_losses, ablation_modalities, heldout, table2, tables
from experiments.cli import ScriptSpec, base_configs, parse_options
from experiments.findings import FINDINGS, compare, evaluate_findings, verdict
from experiments.paper_reference import TABLE_II, TABLE_III, TABLE_IV, reference_row
from experiments.results_md import _unique_rows
from experiments.variants import TABLE3_ROWS, TABLE4_ROWS, select_rows
from vitacphys_jax.metrics import TABLE_COLUMNS


def test_paper_rows_have_every_column_and_ours_rows_agree():
    for table in (TABLE_II, TABLE_III, TABLE_IV):
        for row in table.values():
            assert tuple(row.mean) == TABLE_COLUMNS
    assert len(TABLE_II) == 3 and len(TABLE_III) == 8 and len(TABLE_IV) == 4
    assert TABLE_III["none"].mean == TABLE_II["held_out_object"].mean
    assert TABLE_IV["ours"].mean == TABLE_II["held_out_object"].mean


def test_paper_transcription_matches_the_papers_own_prose():
    """Differences the paper states in its text, recomputed from the transcribed tables."""
    ours = TABLE_II["held_out_object"].mean
    t3 = {k: r.mean for k, r in TABLE_III.items()}
    t4 = {k: r.mean for k, r in TABLE_IV.items()}
    close = {"abs": 5e-4}
    # "reduces mass accuracy by up to 21.5 points and increases stiffness MAPE by up to 7.62"
    assert ours["mass_acc"] - min(
        t3["no_tactile_content"]["mass_acc"], t3["no_visual_content"]["mass_acc"]
    ) == pytest.approx(0.215, **close)
    assert t3["no_tactile_content"]["stiffness_mape"] - ours["stiffness_mape"] == pytest.approx(
        7.62, **close
    )
    # "Removing tactile flow reduces mass and friction accuracy by 13.9 and 8.7 points"
    assert ours["mass_acc"] - t3["no_tactile_flow"]["mass_acc"] == pytest.approx(0.139, **close)
    assert ours["friction_acc"] - t3["no_tactile_flow"]["friction_acc"] == pytest.approx(
        0.087, **close
    )
    # GradNorm vs manual: "+9.7 and +4.0 points, MAPE -1.93"
    assert ours["mass_acc"] - t4["manual"]["mass_acc"] == pytest.approx(0.097, **close)
    assert ours["friction_acc"] - t4["manual"]["friction_acc"] == pytest.approx(0.040, **close)
    assert t4["manual"]["stiffness_mape"] - ours["stiffness_mape"] == pytest.approx(1.93, **close)
    # cross entropy: mass 87.5 -> 63.5, friction 97.9 vs 97.5; text: mass 81.0, MAPE 12.43
    assert t4["cross_entropy"]["mass_acc"] == 0.635 and t4["cross_entropy"]["friction_acc"] == 0.979
    assert t3["no_text"]["mass_acc"] == 0.810 and t3["no_text"]["stiffness_mape"] == 12.43
    # in distribution: "within 20%: 96.56", "r = 0.980"; one-shot accuracies 49.2 / 56.9
    assert TABLE_II["in_distribution"].mean["stiffness_within_20"] == 96.56
    assert TABLE_II["one_shot"].mean["mass_acc"] == 0.492
    assert TABLE_II["one_shot"].mean["friction_acc"] == 0.569
    assert TABLE_II["held_out_object"].std["stiffness_mape"] == 2.31
    assert TABLE_II["held_out_object"].std["mass_f1"] is None


def test_reference_row_follows_the_one_change_rule():
    assert reference_row("one_shot") is TABLE_II["one_shot"]
    assert reference_row("held_out_object", ablation="no_text") is TABLE_III["no_text"]
    assert reference_row("held_out_object", head="ce") is TABLE_IV["cross_entropy"]
    assert reference_row("held_out_object", weighting="dwa") is TABLE_IV["dwa"]
    assert reference_row("in_distribution", ablation="no_text") is None
    assert reference_row("held_out_object", ablation="no_text", head="ce") is None


def _line(label, source, **values):
    mean = dict.fromkeys(TABLE_COLUMNS, 0.5)
    mean.update(values)
    return tables.TableLine(label, source, mean, dict.fromkeys(TABLE_COLUMNS))


def test_best_and_second_marks_by_direction_and_rounding():
    lines = [
        _line("a", "ours", mass_acc=0.90, stiffness_mape=12.0),
        _line("b", "ours", mass_acc=0.80, stiffness_mape=9.001),
        _line("c", "ours", mass_acc=0.89991, stiffness_mape=9.0),  # prints as a's 0.900
        _line("d", "ours", mass_acc=0.70, stiffness_mape=float("nan")),
    ]
    marks = tables.rank_marks(lines)
    assert [m["mass_acc"] for m in marks] == ["best", "second", "best", None]
    # lower MAPE is better; 9.001 and 9.0 print alike (2 decimals) and share the best mark
    assert [m["stiffness_mape"] for m in marks] == ["second", "best", "best", None]
    assert tables.rank_marks(lines[:1]) == [dict.fromkeys(TABLE_COLUMNS)]


def test_markdown_table_has_every_column_and_ranks_sources_separately():
    lines = [
        _line("ours 1", "ours", mass_acc=0.7),
        _line("ours 2", "ours", mass_acc=0.6),
        _line("paper 1", "paper", mass_acc=0.5),
        _line("paper 2", "paper", mass_acc=0.9),
    ]
    text = tables.markdown_table(lines)
    header = text.splitlines()[0]
    for _, title, _, _ in tables.COLUMNS:
        assert title in header
    rows = text.splitlines()[2:]
    assert "**0.700**" in rows[0] and "<ins>0.600</ins>" in rows[1]
    assert "<ins>0.500</ins>" in rows[2] and "**0.900**" in rows[3]
    assert tables.cell(0.875, 0.019, 3, None) == "0.875 ± 0.019"
    assert tables.cell(9.081, None, 2, "best") == "**9.08**"
    assert tables.cell(float("nan"), 0.1, 3, None) == "n/a"


def test_findings_compare_in_each_metrics_direction():
    c = compare(
        {"mass_acc": 0.8, "stiffness_mape": 10.0},
        {"mass_acc": 0.7, "stiffness_mape": 9.0},
        ("mass_acc", "stiffness_mape"),
        {"mass_acc": 0.2},
        None,
    )
    assert c["mass_acc"]["beats"] and c["mass_acc"]["within_spread"]
    assert not c["stiffness_mape"]["beats"] and not c["stiffness_mape"]["within_spread"]
    assert verdict(c) == "does not agree"
    assert (
        verdict(compare({"stiffness_mape": 8.0}, {"stiffness_mape": 9.0}, ("stiffness_mape",)))
        == "agrees"
    )
    # the paper agrees with each of its own findings
    for f in evaluate_findings([]):
        assert f["paper"]["verdict"] == "agrees", f["key"]
        assert f["ours"] == []


def _finding_row(source, payload, head="ordinal", ablation="none", std=0.0, **means):
    """A finished row as evaluate_findings reads it: every column 0.5 except `means`."""
    return {
        "protocol": "held_out_object",
        "ablation": ablation,
        "head": head,
        "weighting": "gradnorm",
        "mean": dict.fromkeys(TABLE_COLUMNS, 0.5) | means,
        "std": dict.fromkeys(TABLE_COLUMNS, std),
        "payload_flat": payload,
        "source": source,
    }


def test_findings_pair_only_rows_trained_alike():
    payload = {"model.ablation": "none", "train.epochs": 6, "seeds": [0, 1, 2]}
    ours = _finding_row("ours", payload, mass_acc=0.8)
    ce = _finding_row("ce", {**payload, "model.head": "ce"}, head="ce", mass_acc=0.6)
    ce_longer = _finding_row(
        "ce30", {**payload, "model.head": "ce", "train.epochs": 30}, head="ce", mass_acc=0.9
    )
    found = {f["key"]: f for f in evaluate_findings([ours, ce, ce_longer])}
    pairs = found["ordinal_vs_ce"]["ours"]
    assert [(p["better"], p["worse"], p["verdict"]) for p in pairs] == [("ours", "ce", "agrees")]
    assert {f.key for f in FINDINGS} >= {
        "ordinal_vs_ce",
        "no_flow_hurts_all",
        "text_helps_mass_stiffness",
        "visual_content_helps_all",
        "tactile_content_helps_mass_stiffness",
        "tactile_flow_helps_mass_friction",
    }


def test_content_and_flow_findings_read_the_papers_claims_by_hand():
    # The paper's Table III by hand: without visual content 0.660 / 13.12% / 0.844 against
    # 0.875 / 9.08% / 0.975; without tactile flow stiffness MAPE improves (8.54%), which the
    # tactile-flow finding leaves out, so it still agrees.
    paper = {f["key"]: f["paper"] for f in evaluate_findings([])}
    visual = paper["visual_content_helps_all"]["comparison"]
    assert [(visual[m]["better"], visual[m]["worse"]) for m in visual] == [
        (0.875, 0.660),
        (9.08, 13.12),
        (0.975, 0.844),
    ]
    assert set(paper["tactile_flow_helps_mass_friction"]["comparison"]) == {
        "mass_acc",
        "friction_acc",
    }
    # Our rows: a model without visual content that is better on mass does not agree.
    ours = _finding_row(
        "ours", {"model.ablation": "none"}, std=0.01, mass_acc=0.67, stiffness_mape=544.0
    )
    no_visual = _finding_row(
        "no_visual",
        {"model.ablation": "no_visual_content"},
        ablation="no_visual_content",
        std=0.01,
        mass_acc=0.90,
        stiffness_mape=260.0,
    )
    found = {f["key"]: f for f in evaluate_findings([ours, no_visual])}
    (pair,) = found["visual_content_helps_all"]["ours"]
    assert (pair["better"], pair["worse"]) == ("ours", "no_visual")
    assert pair["verdict"] == "does not agree"
    assert not pair["comparison"]["mass_acc"]["beats"]
    assert not pair["comparison"]["mass_acc"]["within_spread"]
    assert found["tactile_content_helps_mass_stiffness"]["ours"] == []


def test_table_scripts_run_the_papers_rows_by_default():
    assert ablation_modalities.ROW_KEYS == (
        "no_tactile_content",
        "no_visual_content",
        "no_visual_flow",
        "no_tactile_flow",
        "no_flow",
        "text_only",
        "no_text",
        "ours",
    )
    assert [dict(r.model).get("ablation") for r in TABLE3_ROWS][-1] == "none"
    assert ablation_losses.ROW_KEYS == ("manual", "dwa", "cross_entropy", "ours")
    assert table2.ROW_KEYS == ("in_distribution", "held_out_object", "one_shot")
    opts = parse_options(["--preset", "tiny"], ablation_modalities.SPEC)
    assert tuple(r.key for r in ablation_modalities.rows(opts)) == ablation_modalities.ROW_KEYS
    opts = parse_options(["--preset", "tiny"], ablation_losses.SPEC)
    rows = {r.key: r for r in ablation_losses.rows(opts)}
    assert rows["cross_entropy"].model_changes() == {"head": "ce"}
    assert rows["dwa"].train_changes() == {"task_weighting": "dwa"}
    assert rows["manual"].train_changes()["task_weighting"] == "manual"
    opts = parse_options(["--preset", "tiny", "--rows", "one_shot,in_distribution"], table2.SPEC)
    assert [r.protocol for r in table2.rows(opts)] == ["in_distribution", "one_shot"]
    with pytest.raises(ValueError, match="unknown row"):
        select_rows(TABLE4_ROWS, ("nope",))


def test_options_resolve_to_configs_and_fixed_options_are_refused(capsys):
    opts = parse_options(
        [
            "--preset",
            "tiny",
            "--epochs",
            "3",
            "--loss",
            "ce",
            "--weighting",
            "dwa",
            "--ablation",
            "no_flow",
            "--windows-per-episode",
            "0",
            "--set",
            "model.dropout_rate=0.0",
            "--set",
            "train.lr_schedule=cosine",
        ],
        heldout.SPEC,
    )
    model, train = base_configs(opts, text_dim=384)
    assert (model.head, model.ablation, model.text_dim, model.dropout_rate) == (
        "ce",
        "no_flow",
        384,
        0.0,
    )
    assert (train.task_weighting, train.epochs, train.lr_schedule, train.num_seeds) == (
        "dwa",
        3,
        "cosine",
        3,
    )
    assert train.windows_per_episode is None  # 0 = every window
    assert str(opts.out) == "runs/heldout" and opts.preset == "tiny"
    with pytest.raises(SystemExit):
        parse_options(["--protocol", "one_shot"], heldout.SPEC)
    assert "set by heldout.py itself" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_options(["--ablation", "no_text"], ablation_modalities.SPEC)
    with pytest.raises(SystemExit):
        parse_options(["--set", "model.nonexistent=1"], ScriptSpec("x", "x"))
    assert parse_options([], ScriptSpec("x", "x")).preset == "cpu"  # no GPU in the test-suite
    assert not math.isnan(0.0)


def test_a_training_shared_by_several_tables_is_checked_once():
    rows = [
        {"name": "heldout/held_out_object", "context": "(cpu, CPU)", "fingerprint": "f1"},
        {"name": "ablation_losses/manual", "context": "(cpu, CPU)", "fingerprint": "f2"},
        {"name": "ablation_losses/ours", "context": "(cpu, CPU)", "fingerprint": "f1"},
    ]
    got = _unique_rows(rows)
    assert [r["source"] for r in got] == [
        "heldout/held_out_object = ablation_losses/ours (cpu, CPU)",
        "ablation_losses/manual (cpu, CPU)",
    ]
