"""benchmarks/donation_wait.py runs end to end at toy sizes and reports both writers."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import donation_wait


def test_runs_and_reports_a_donating_and_a_plain_writer(tmp_path, capsys):
    out = tmp_path / "rows.json"
    argv = ["--mb", "1", "--reader-ms", "2", "--matrix", "64", "--repeats", "2", "--json", str(out)]
    assert donation_wait.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["donated"] for r in rows] == [False, True]
    for r in rows:
        assert r["reader_ms"] > 0 and r["all_done_ms"] >= r["writer_dispatch_ms"] >= 0
    assert "donating x" in capsys.readouterr().out
