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
from cli_helpers import tiny_synthetic_dataset

# One persistent compilation cache per test run, shared by its xdist workers (named by the run's
# id, which every worker of a run gets): most of the suite's time is XLA compiling, and several
# test files compile the same programs (the robot rollout, the tiny training steps) in different
# workers. A run starts from an empty cache, so no test sees a program of other code.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID")
_CACHE = os.path.join(tempfile.gettempdir(), f"vitacphys-test-xla-{_RUN or os.getpid()}")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


@pytest.fixture(autouse=True)
def _rank_promotion(request):
    mode = "allow" if request.node.get_closest_marker("mjx") else "raise"
    with jax.numpy_rank_promotion(mode):
        yield


# `make test` distributes by group (`--dist loadgroup`) and every file is its own group, as with
# `--dist loadfile`, except files that compile the same expensive program or read the same
# expensive fixture: they share a worker, so the second one finds the program in its process's
# compile cache (the persistent cache saves the compile, not the trace). Both robot files run the
# teleoperation rollout of the robot-tiny preset (4 trials, a 1-s hold); the rollout file
# simulates the person in batches of 2 trials, as the robot file's transfer dataset does. The
# cross-validation file trains on the experiments' tiny synthetic dataset (`tiny_dataset`, whose
# flow and text caches the first run builds) and compiles some of their training steps.
_SAME_WORKER = {
    "test_sim_outcomes.py": "test_robot_data.py",
    "test_sim_rollout.py": "test_robot_data.py",
    "test_cv.py": "test_experiments.py",
}

# Groups by their time on 2 CPU cores (`--durations`), longest first; the others follow in
# collection order. xdist hands a worker its next group when it is nearly idle, so with the
# longest ones started first the two workers finish close together (by default it starts the
# groups with the most tests first, which left a one-minute group to run alone at the end).
# A stale order costs balance only.
_LONGEST_FIRST = (
    "test_experiments.py",
    "test_robot_data.py",
    "test_generate.py",
    "test_train.py",
    "test_policy_offline_eval.py",
    "test_closed_loop_predictor.py",
    "test_stream_feature_cache.py",
    "test_onnx_export.py",
    "test_predictor.py",
    "test_train_step_benchmark.py",
    "test_policy_objective.py",
    "test_checkpoint.py",
    "test_profile_step.py",
    "test_sim_measurement.py",
    "test_policy_deploy.py",
    "test_sharding.py",
)


def pytest_configure(config):
    config.addinivalue_line("markers", "mjx: runs MuJoCo MJX (rank promotion allowed)")
    if config.pluginmanager.hasplugin("xdist"):
        # Groups in the collection order below (see _LONGEST_FIRST), not by their test counts.
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    # A stable sort: each group's tests keep their order (and stay together).
    items.sort(key=lambda item: rank.get(_group(item), len(rank)))


def _group(item) -> str:
    return _SAME_WORKER.get(item.path.name, item.path.name)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """The synthetic `tiny` dataset of the experiment scripts' tests (read-only: a test that
    breaks it works on a copy)."""
    return tiny_synthetic_dataset(tmp_path_factory)
