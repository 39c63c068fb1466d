"""RESULTS.md and the README's headline table are what experiments.results_md writes from the
committed run records (results/), not text typed by hand."""

import re
import shlex
from pathlib import Path

from experiments import results_md

ROOT = Path(__file__).resolve().parents[1]


def _command() -> tuple[list[Path], dict[str, str]]:
    """The run folders and options of the command named at the top of RESULTS.md."""
    line = (ROOT / "RESULTS.md").read_text().splitlines()[2]
    words = shlex.split(re.search(r"`python -m experiments\.results_md ([^`]*)`", line).group(1))
    first = next(i for i, w in enumerate(words) if w.startswith("--"))
    options = dict(zip(words[first::2], words[first + 1 :: 2]))
    return [ROOT / w for w in words[:first]], options


def test_results_md_is_the_generators_output_for_its_own_command():
    runs, options = _command()
    assert "--out" not in options and all((d / "results.json").is_file() for d in runs)
    notes = (ROOT / options["--notes"]).read_text() if "--notes" in options else None
    # The line after the title holds the generation time, the only part that differs.
    grasping = [ROOT / options["--grasping"]] if "--grasping" in options else None
    built = results_md.build(runs, "", notes=notes, grasping=grasping).splitlines()[3:]
    assert built == (ROOT / "RESULTS.md").read_text().splitlines()[3:]


def test_readme_headline_block_is_generated_from_the_same_runs():
    runs, options = _command()
    assert options.get("--readme") == "README.md"
    finished, _ = results_md.read_runs(runs)
    block = results_md.headline_markdown([(d, res) for d, res, _ in finished])
    readme = (ROOT / "README.md").read_text()
    between = readme.split(results_md.HEADLINE_BEGIN, 1)[1].split(results_md.HEADLINE_END, 1)[0]
    assert between == f"\n{block}\n"
