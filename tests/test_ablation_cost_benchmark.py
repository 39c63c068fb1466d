"""benchmarks/ablation_cost.py: compiled-step costs per Table III row, without running a step."""

import sys
from pathlib import Path

import jax
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from ablation_cost import cost, main
from train_step import setup


def _host(x) -> np.ndarray:
    """A leaf as numpy; a typed PRNG key array as the uint32 words XLA stores."""
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return np.asarray(jax.random.key_data(x))
    return np.asarray(x)


def test_argument_bytes_are_the_state_and_the_batch_arrays_the_row_reads():
    # Text only is the cheapest row to compile. Its step's arguments are the seeds' train states
    # and the batch arrays it reads: text, its mask, the three labels and the window weight. jit
    # drops inputs a program does not use, so the frames and flows (removed streams), episode and
    # t are not among them. numpy gives the sizes independently of XLA.
    row = cost("tiny", 2, "float32", 2, "text_only", {})
    _, states, batch_s = setup("tiny", 2, "float32", 2, {"ablation": "text_only"})
    read = ("text", "text_mask", "mass_class", "friction_class", "stiffness", "weight")
    expected = sum(_host(x).nbytes for x in jax.tree.leaves(states))
    expected += sum(np.asarray(batch_s[k]).nbytes for k in read)
    assert row["argument_bytes"] == expected
    assert row["ablation"] == "text_only" and row["gflop_per_window"] > 0 and row["temp_gib"] > 0


def test_unknown_ablation_is_refused_by_name(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--preset", "tiny", "--ablations", "none,no_vision"])
    assert exit_info.value.code == 2
    assert "no_vision" in capsys.readouterr().err
