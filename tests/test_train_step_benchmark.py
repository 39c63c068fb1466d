"""benchmarks/train_step.py: the copied-bytes column counts the entry computation's copies."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from train_step import _copied_gb

HLO = """
HloModule jit_over_seeds

%fused_computation.1 (p: f32[1000]) -> f32[1000] {
  %p = f32[1000]{0} parameter(0)
  ROOT %copy.9 = f32[1000]{0} copy(%p)
}

ENTRY %main.7 (a: f32[3,64], b: bf16[2,5]) -> (f32[3,64], bf16[2,5]) {
  %a = f32[3,64]{1,0} parameter(0)
  %copy.1 = f32[3,64]{0,1} copy(%a)
  %b = bf16[2,5]{1,0} parameter(1)
  %copy.2 = bf16[2,5]{1,0} copy(%b), metadata={op_name="x"}
  %c = f32[] constant(0)
  ROOT %tuple.3 = (f32[3,64]{0,1}, bf16[2,5]{1,0}) tuple(%copy.1, %copy.2)
}
"""


class _Compiled:
    def as_text(self):
        return HLO


def test_copied_gb_counts_entry_copies_only():
    # f32[3,64]: 3 * 64 * 4 = 768 bytes; bf16[2,5]: 2 * 5 * 2 = 20; the fusion's copy not counted.
    assert _copied_gb(_Compiled()) == pytest.approx((768 + 20) / 1e9)


@pytest.mark.parametrize("scan_steps", [1, 2])
def test_serial_loop_is_benchmarked_with_and_without_scanned_steps(scan_steps):
    # Its copy count lowers the gradient program again, whose arguments differ when K > 1.
    from train_step import bench

    row = bench("tiny", 2, "float32", 2, 1, 0, {}, 990.0, "serial", scan_steps)
    assert row["step_ms"] > 0 and 0 <= row["copied_gb"] < 1
