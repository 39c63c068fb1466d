"""XLA settings that make the suite's CPU compiles cheaper (tests/conftest.py sets them).

Test programs are tiny and compiled once, so XLA's CPU compile time dominates the suite (half of
its CPU time, most of it in the MJX rollouts and the training steps). Each setting trades run time
of the compiled program, which the tests barely spend, for compile time, and changes results by
float rounding only: no LLVM optimisation; the loop emitters instead of the newer fusion emitters
and no expensive LLVM passes (together about a third less compile time for an MJX rollout or a
tiny training step on 2 cores); and the plain instead of the concurrency-optimised HLO scheduler
(a few seconds less per MJX rollout).
"""

import os
import subprocess
import sys

FLAGS = {
    "xla_backend_optimization_level": "0",
    "xla_cpu_use_fusion_emitters": "false",
    "xla_llvm_disable_expensive_passes": "true",
    "xla_cpu_enable_concurrency_optimized_scheduler": "false",
}


def accepted(xla_flags: str) -> bool:
    """Whether this install's XLA starts with these flags (it aborts on a name it does not know,
    and a newer XLA may drop a setting, such as the loop emitters, that only tunes compile time)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=xla_flags)
    code = "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, check=False)
    return proc.returncode == 0


def with_flags(xla_flags: str) -> str:
    """XLA_FLAGS plus each setting it does not already name and this XLA accepts.

    One probe process (about 2 s) in pytest's main process; its xdist workers inherit the result
    in XLA_FLAGS and add nothing."""
    missing = [f"--{k}={v}" for k, v in FLAGS.items() if k not in xla_flags]
    if not missing:
        return xla_flags
    if not accepted(" ".join([xla_flags, *missing])):
        missing = [f for f in missing if accepted(f"{xla_flags} {f}")]
    return " ".join([xla_flags, *missing]).strip()
