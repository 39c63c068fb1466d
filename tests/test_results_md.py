"""RESULTS.md and the README's headline table are what experiments.results_md writes from the
committed run records (results/), not text typed by hand."""

import json
import re
import shlex
import shutil
import statistics
from pathlib import Path

import pytest

from experiments import results_md

ROOT = Path(__file__).resolve().parents[1]


def _command() -> tuple[list[Path], dict[str, str]]:
    """The run folders and options of the command named at the top of RESULTS.md."""
    line = (ROOT / "RESULTS.md").read_text().splitlines()[2]
    words = shlex.split(re.search(r"`python -m experiments\.results_md ([^`]*)`", line).group(1))
    first = next(i for i, w in enumerate(words) if w.startswith("--"))
    options: dict[str, list[str]] = {}
    for w in words[first:]:
        if w.startswith("--"):
            key = options.setdefault(w, [])
        else:
            key.append(w)
    return [ROOT / w for w in words[:first]], options


def test_results_md_is_the_generators_output_for_its_own_command():
    runs, options = _command()
    assert "--out" not in options and all((d / "results.json").is_file() for d in runs)
    notes = (ROOT / options["--notes"][0]).read_text() if "--notes" in options else None
    # The line after the title holds the generation time, the only part that differs.
    grasping = [ROOT / g for g in options["--grasping"]] if "--grasping" in options else None
    sweeps = options.get("--policy-sweeps")
    sweeps = [ROOT / d for d in sweeps] if sweeps else None
    built = results_md.build(runs, "", notes=notes, grasping=grasping, policy_sweeps=sweeps)
    built = built.splitlines()[3:]
    assert built == (ROOT / "RESULTS.md").read_text().splitlines()[3:]


def test_readme_headline_block_is_generated_from_the_same_runs():
    runs, options = _command()
    assert options.get("--readme") == ["README.md"]
    finished, _ = results_md.read_runs(runs)
    block = results_md.headline_markdown([(d, res) for d, res, _ in finished])
    readme = (ROOT / "README.md").read_text()
    between = readme.split(results_md.HEADLINE_BEGIN, 1)[1].split(results_md.HEADLINE_END, 1)[0]
    assert between == f"\n{block}\n"


def _hand_made_run(tmp_path: Path) -> tuple[Path, dict]:
    """A run record of two seeds with a row `r1`; its mean and std as a run would write them."""
    per_seed = [
        {"mass_acc": 0.5, "stiffness_mape": 10.0},
        {"mass_acc": 0.7, "stiffness_mape": 20.126},
    ]
    row = {
        "key": "r1",
        "seeds": [3, 7],
        "per_seed": per_seed,
        "mean": {k: statistics.mean(s[k] for s in per_seed) for k in per_seed[0]},
        "std": {k: statistics.stdev(s[k] for s in per_seed) for k in per_seed[0]},
        "paper": {"mean": {"mass_acc": 0.875, "stiffness_mape": None}},
    }
    return tmp_path / "run-x", {"rows": [row]}


def test_notes_placeholders_render_the_records_values(tmp_path):
    runs = [_hand_made_run(tmp_path)]
    text = (
        "mass {{run-x:r1:mass_acc}} +- {{run-x:r1:mass_acc:std}}, MAPE {{run-x:r1:stiffness_mape}}%"
        " (seed 7: {{run-x:r1:stiffness_mape:seed=7}}%), paper {{run-x:r1:mass_acc:paper}}"
    )
    # (0.5 + 0.7) / 2; the sample std of the two is 0.1 * sqrt(2); MAPEs with 2 decimals
    assert results_md.render_notes(text, runs) == (
        "mass 0.600 +- 0.141, MAPE 15.06% (seed 7: 20.13%), paper 0.875"
    )


def test_notes_file_placeholders_read_a_committed_record():
    record = json.loads((ROOT / "results/heldout-paper/results.json").read_text())
    text = (
        "{{file:results/heldout-paper/results.json:rows.0.mean.friction_acc}} in "
        "{{file:results/heldout-paper/results.json:wall_time_s:.0f}} s, "
        "{{file:results/heldout-paper/results.json:rows.0.n_seeds}} seeds"
    )
    assert results_md.render_notes(text, []) == (
        f"{record['rows'][0]['mean']['friction_acc']:.3f} in {round(record['wall_time_s'])} s, "
        f"{record['rows'][0]['n_seeds']} seeds"
    )


@pytest.mark.parametrize(
    "placeholder",
    [
        "{{run-y:r1:mass_acc}}",
        "{{run-x:r2:mass_acc}}",
        "{{run-x:r1:friction_acc}}",
        "{{run-x:r1:mass_accuracy}}",
        "{{run-x:r1:mass_acc:seed=1}}",
        "{{run-x:r1:mass_acc:median}}",
        "{{run-x:r1:stiffness_mape:paper}}",
        "{{run-x:r1}}",
        "{{file:results/heldout-paper/results.json:rows.9.mean.mass_acc}}",
        "{{file:results/heldout-paper/results.json:rows.0.label}}",
        "{{file:results/no-such-run/results.json:wall_time_s}}",
        "{{file:README.md:wall_time_s}}",
    ],
)
def test_an_unknown_notes_placeholder_fails_naming_it(tmp_path, placeholder):
    with pytest.raises(ValueError, match=re.escape(placeholder)):
        results_md.render_notes(f"text {placeholder} text", [_hand_made_run(tmp_path)])


def test_a_malformed_notes_placeholder_fails():
    with pytest.raises(ValueError, match="unmatched"):
        results_md.render_notes("mass {{run-x:r1:mass_acc} here", [])


def test_the_notes_type_no_decimal_number_by_hand():
    """Every decimal in the notes is a placeholder filled from a record (or code, in backticks)."""
    text = (ROOT / "docs/results_notes.md").read_text()
    prose = re.sub(r"`[^`]*`", "", re.sub(r"\{\{[^{}]*\}\}", "", text))
    assert re.findall(r"\d+\.\d+", prose) == []


def test_the_main_job_is_the_default_recipe_not_a_later_variant(tmp_path):
    """A later held-out run on the default dataset that changes the recipe (here every window of
    every episode per epoch) is not the main job that the headline reports."""
    main = tmp_path / "heldout"
    shutil.copytree(ROOT / "results" / "heldout", main)
    variant = tmp_path / "heldout-allw"
    shutil.copytree(main, variant)
    results = json.loads((variant / "results.json").read_text())
    results["finished"] = "2099-01-01T00:00:00+00:00"
    (variant / "results.json").write_text(json.dumps(results))
    config = json.loads((variant / "config.json").read_text())
    config["options"]["windows_per_episode"] = 0
    (variant / "config.json").write_text(json.dumps(config))
    runs = [(d, json.loads((d / "results.json").read_text())) for d in (main, variant)]
    assert results_md.main_job(runs)[0] == main
    config["options"]["windows_per_episode"] = None  # the same recipe, finished later: it is
    (variant / "config.json").write_text(json.dumps(config))
    assert results_md.main_job(runs)[0] == variant


def test_the_summary_keeps_the_row_of_more_seeds_over_a_later_one_of_fewer(tmp_path):
    """A later paper-scale variant trained on fewer seeds (one GPU session's time) does not
    replace the three-seed row of the same scale in the summary; at equal seeds the later wins."""
    three = ROOT / "results" / "heldout-paper-v2-md5"
    res3 = json.loads((three / "results.json").read_text())
    res2 = json.loads(json.dumps(res3))
    res2["finished"] = "2099-01-01T00:00:00+00:00"
    for row in res2["rows"]:
        row["n_seeds"], row["seeds"], row["per_seed"] = 2, row["seeds"][:2], row["per_seed"][:2]
    later = tmp_path / "heldout-paper-later"
    label = results_md.paper_reference.TABLE_II["held_out_object"].label

    def pick(runs):
        return results_md.summary_choice(runs)[("Table II", label)][1][0]

    assert pick([(three, res3), (later, res2)]) == three
    for row in res2["rows"]:
        row["n_seeds"] = 3
    assert pick([(three, res3), (later, res2)]) == later


def test_a_policy_sweep_gets_its_table_and_the_command_that_reproduces_it(tmp_path):
    rows = [
        {"value": v, "scores": {"ensemble": [s]}, "mean": {"ensemble": s}, "train_s": 60.0,
         "closed_loop": {"n": 80, "clean": c, "clean_low": c - 0.1, "clean_high": c + 0.1}}
        for v, s, c in ((10, 0.125, 0.5), (30, 0.25, 0.625))
    ]  # fmt: skip
    rows[0]["closed_loop"]["choice_minus_this"] = {
        "mean": 0.125, "low": 0.03, "high": 0.22, "objects": 40, "resolved": True,
    }  # fmt: skip
    record = {
        "rows": rows, "field": "chunk", "modes": ["ensemble"], "preset": "cpu", "seeds": [0],
        "steps": None, "data": {"dir_name": "robot-default"}, "n_train": 57, "n_val": 14,
        "closed_loop_trials_per_object": 2, "device": {"label": "CPU: 2 cores"},
        "finished": "2026-12-25", "wall_s": 600.0,
        "choice": {"value": 10, "mode": "ensemble", "score": 0.125},
        "closed_loop_choice": {"value": 30, "clean": 0.625},
    }  # fmt: skip
    sweep = tmp_path / "policy-sweep-chunk"
    sweep.mkdir()
    (sweep / "sweep.json").write_text(json.dumps(record))
    text = "\n".join(results_md.policy_sweep_section(sweep))
    assert (
        "`python experiments/policy_sweep.py --data robot-default --field chunk --values 10,30 "
        "--preset cpu --seeds 0 --modes ensemble --closed-loop-trials 2`" in text
    )
    assert (
        "| 10 | 0.1250 | 0.500 [0.400, 0.600] of 80 | +0.125 [+0.030, +0.220] over 40 objects, "
        "resolved | 60 |" in text
    )
    assert "| 30 | 0.2500 | 0.625 [0.525, 0.725] of 80 | (the choice) | 60 |" in text
    assert "chunk = 10, execution ensemble (0.1250)" in text and "chunk = 30 (0.625" in text
