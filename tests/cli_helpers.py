"""Helpers of the tests that call the experiment scripts' `main` in-process."""

import contextlib
import io
import json


def run(main, argv):
    """(exit code, stdout, stderr) of `main(argv)`, its output captured."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def read(path):
    with open(path) as f:
        return json.load(f)
