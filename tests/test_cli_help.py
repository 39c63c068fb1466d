"""`--help` of every command-line entry point prints without importing the JAX stack.

Reading a command's options should take a fraction of a second and work on a machine without the
accelerator stack (issue 42). One fresh interpreter runs every entry point's `--help` in turn, as
`python path/to/script.py --help` would, and reports the heavy modules each one imported. The
entry points are found by their `__main__` guard, so a new script is covered without a list.
"""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ("experiments", "data_pipeline", "benchmarks")
PACKAGES = (*FOLDERS, "vitacphys_jax")  # the project's modules (not the .venv's, also in ROOT)
HEAVY = ("jax", "jaxlib", "flax", "optax", "orbax", "mujoco", "onnxruntime", "jax2onnx", "cv2")

# One interpreter for all entry points: a fresh one each would take as long as the imports we
# forbid. So that each entry point answers for its own imports, the project's modules are dropped
# from sys.modules before each one (they run again, and so do their import statements), and every
# import statement naming a heavy module is recorded, whether or not that module is loaded yet.
_CHILD = r"""
import builtins, contextlib, io, json, os, runpy, sys

root, heavy, packages, scripts = sys.argv[1], *map(json.loads, sys.argv[2:5])
heavy = tuple(heavy)
project = tuple(os.path.join(root, package) + os.sep for package in packages)
wanted = set()
real_import = builtins.__import__


def recording_import(name, globals=None, locals=None, fromlist=(), level=0):
    if level == 0 and name.partition(".")[0] in heavy:
        wanted.add(name.partition(".")[0])
    return real_import(name, globals, locals, fromlist, level)


def loaded():
    return {name.partition(".")[0] for name in sys.modules if name.partition(".")[0] in heavy}


def forget_project_modules():
    for name, module in list(sys.modules.items()):
        if (getattr(module, "__file__", None) or "").startswith(project):
            del sys.modules[name]


builtins.__import__ = recording_import
search_path = list(sys.path[1:])
results = {}
for script in scripts:
    path = os.path.join(root, script)
    forget_project_modules()
    before = loaded()
    wanted.clear()
    # as `python path/to/script.py`: the script's folder first on the path
    sys.path[:] = [os.path.dirname(path), *search_path]
    sys.argv = [path, "--help"]
    out, err = io.StringIO(), io.StringIO()
    code, error = None, None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(path, run_name="__main__")
    except SystemExit as exc:
        code = exc.code
    except BaseException as exc:
        error = f"{type(exc).__name__}: {exc}"
    results[script] = {
        "code": code,
        "error": error,
        "stdout": out.getvalue(),
        "stderr": err.getvalue()[-2000:],
        "heavy": sorted(wanted | (loaded() - before)),
    }
print(json.dumps(results))
"""


def entry_points():
    return sorted(
        path.relative_to(ROOT).as_posix()
        for folder in FOLDERS
        for path in (ROOT / folder).glob("*.py")
        if 'if __name__ == "__main__"' in path.read_text()
    )


def test_help_prints_without_heavy_imports():
    scripts = entry_points()
    assert len(scripts) > 20
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(ROOT), *map(json.dumps, (HEAVY, PACKAGES, scripts))],
        capture_output=True, text=True, cwd=ROOT, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    results = json.loads(proc.stdout.splitlines()[-1])
    assert sorted(results) == scripts
    problems = {}
    for script, result in results.items():
        printed_usage = any(line.startswith("usage:") for line in result["stdout"].splitlines())
        if result["error"] or result["code"] not in (0, None) or not printed_usage:
            why = result["error"] or f"exit {result['code']!r}"
            problems[script] = f"no usage line ({why}; stderr: {result['stderr'][-300:]!r})"
        elif result["heavy"]:
            problems[script] = f"imported {', '.join(result['heavy'])}"
    assert not problems, "--help of these entry points:\n" + "\n".join(
        f"  {script}: {problem}" for script, problem in sorted(problems.items())
    )
