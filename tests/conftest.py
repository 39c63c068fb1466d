"""Shared pytest configuration.

Library code is tested with implicit rank promotion turned into an error, so that a silent
broadcast of mismatched shapes fails loudly. MuJoCo MJX itself relies on rank promotion, so tests
that run MJX carry the `mjx` marker and run with promotion allowed.
"""

import os

import fast_compile

# Tests run on the CPU even where a GPU is visible; keep XLA from grabbing all host threads twice.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Compile-time settings for the suite's tiny programs (tests/fast_compile.py says why).
os.environ["XLA_FLAGS"] = fast_compile.with_flags(os.environ.get("XLA_FLAGS", ""))

import tempfile

import jax
import pytest

# One persistent compilation cache per test run, shared by its xdist workers (named by the run's
# id, which every worker of a run gets): most of the suite's time is XLA compiling, and several
# test files compile the same programs (the robot rollout, the tiny training steps) in different
# workers. A run starts from an empty cache, so no test sees a program of other code.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID")
_CACHE = os.path.join(tempfile.gettempdir(), f"vitacphys-test-xla-{_RUN or os.getpid()}")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_configure(config):
    config.addinivalue_line("markers", "mjx: runs MuJoCo MJX (rank promotion allowed)")


@pytest.fixture(autouse=True)
def _rank_promotion(request):
    mode = "allow" if request.node.get_closest_marker("mjx") else "raise"
    with jax.numpy_rank_promotion(mode):
        yield


# `make test` distributes by group (`--dist loadgroup`) and every file is its own group, as with
# `--dist loadfile`, except files that compile the same expensive program: they share a worker,
# so the second one finds the program in its process's compile cache (the persistent cache saves
# the compile, not the trace). Both robot files run the teleoperation rollout of the robot-tiny
# preset (4 trials, a 1-s hold).
_SAME_WORKER = {"test_sim_outcomes.py": "test_robot_data.py"}


def pytest_collection_modifyitems(items):
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group(_SAME_WORKER.get(name, name)))
