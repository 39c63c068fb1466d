"""Helpers of the tests that call the experiment scripts' `main` in-process."""

import contextlib
import io
import json

from data_pipeline.synthetic import PRESETS, write_synthetic_dataset


def run(main, argv):
    """(exit code, stdout, stderr) of `main(argv)`, its output captured."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def read(path):
    with open(path) as f:
        return json.load(f)


def tiny_synthetic_dataset(tmp_path_factory):
    """The synthetic `tiny` dataset in a fresh temporary folder; returns its path."""
    path = tmp_path_factory.mktemp("data") / "tiny"
    write_synthetic_dataset(path, PRESETS["tiny"])
    return path
