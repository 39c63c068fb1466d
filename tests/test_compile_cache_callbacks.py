"""A program with a host callback, compiled in one process and run from the same persistent
compilation cache in another, calls the second process's callback.

The streaming predictor computes its flow on the host (`jax.pure_callback`), and the suite's
workers, like a user's runs, share one persistent cache. JAX 0.10 writes no cache entry for a
program with host callbacks (jax/_src/compiler.py, `_cache_write`); later releases write one and
bind the loading process's callbacks. Either way a process must never run another's callback:
two processes with different callbacks and one cache folder must each see their own.
"""

import json
import subprocess
import sys

CHILD = r"""
import json, sys
import numpy as np
import jax
import jax.numpy as jnp

jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
factor, calls = float(sys.argv[2]), []


def host(x):
    calls.append(1)
    return (np.asarray(x) * factor).astype(np.float32)


f = jax.jit(lambda x: jax.pure_callback(host, jax.ShapeDtypeStruct((3,), jnp.float32), x) + 1)
out = jax.block_until_ready(f(jnp.ones(3, jnp.float32)))  # dispatch is asynchronous
print(json.dumps({"out": [float(v) for v in out], "calls": len(calls)}))
"""


def run_child(cache, factor):
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(cache), str(factor)],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_each_process_runs_its_own_callback_from_a_shared_cache(tmp_path):
    first = run_child(tmp_path, 2.0)
    second = run_child(tmp_path, 3.0)
    assert first == {"out": [3.0, 3.0, 3.0], "calls": 1}
    assert second == {"out": [4.0, 4.0, 4.0], "calls": 1}
