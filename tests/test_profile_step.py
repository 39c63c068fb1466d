"""benchmarks/profile_step.py: the trace's kernels are named back to the model's code."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import profile_step
from profile_step import instruction_sources, summarise

# HLO lines as the compiler prints them, which are longer than the line limit
HLO = """
HloModule jit_over_seeds
  %input_reduce_select_fusion.16 = f32[64]{0} fusion(%a, %b), kind=kInput, calls=%fc.1, metadata={op_name="jit(over_seeds)/transpose(jvp(ViTacPhys.trunk))/visual/content/ResNet_0/BatchNorm_0/reduce_sum" source_file="x.py" source_line=3}
  %cudnn-conv.98 = (bf16[32,45,80,64]{3,2,1,0}, u8[0]{0}) custom-call(%c, %d), custom_call_target="__cudnn$convForward", metadata={op_name="jit(over_seeds)/jvp(ViTacPhys.trunk)/visual/content/Stem_0/conv_general_dilated"}
  ROOT %tuple.5 = (f32[64]{0}) tuple(%input_reduce_select_fusion.16), metadata={op_name="jit(over_seeds)/root"}
  %copy.3 = f32[64]{0} copy(%e)
"""  # noqa: E501


def test_instruction_sources_reads_both_spellings_and_drops_the_jit_prefix():
    sources = instruction_sources(HLO)
    bn = "transpose(jvp(ViTacPhys.trunk))/visual/content/ResNet_0/BatchNorm_0/reduce_sum"
    assert sources["input_reduce_select_fusion.16"] == bn
    assert sources["input_reduce_select_fusion_16"] == bn
    assert sources["cudnn-conv.98"].endswith("Stem_0/conv_general_dilated")
    assert sources["tuple.5"] == "root"
    assert "copy.3" not in sources  # no metadata


def test_summary_names_a_kernel_by_itself_or_by_the_instruction_that_launched_it():
    meta = [
        {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "name": "thread_name", "pid": 1, "tid": 2, "args": {"name": "Stream #1"}},
    ]
    kernels = [
        {"ph": "X", "pid": 1, "tid": 2, "name": "input_reduce_select_fusion_16", "dur": 3000.0},
        {
            "ph": "X",
            "pid": 1,
            "tid": 2,
            "name": "sm90_xmma_fprop_implicit_gemm",
            "dur": 1000.0,
            "args": {"hlo_op": "cudnn-conv.98"},
        },
    ]
    out = summarise(
        meta + kernels, num_steps=2, wall_s=0.004, top=5, sources=instruction_sources(HLO)
    )
    (stream,) = out["threads"]
    assert stream["busy_ms_per_step"] == 2.0  # (3 + 1) ms over 2 steps
    top = {k["name"]: k for k in stream["top"]}
    assert top["input_reduce_select_fusion_16"]["source"].endswith("BatchNorm_0/reduce_sum")
    assert top["sm90_xmma_fprop_implicit_gemm"]["source"].endswith("Stem_0/conv_general_dilated")
    assert stream["classes_ms_per_step"] == {"reduction": 1.5, "convolution": 0.5}


def test_the_serial_seed_loop_is_profiled_too(tmp_path, capsys):
    # The serial loop is a Python loop over two jitted programs, not one program to lower.
    out = tmp_path / "summary.json"
    argv = ["--preset", "tiny", "--seeds", "2", "--seed-loop", "serial", "--steps", "1"]
    assert profile_step.main([*argv, "--warmup", "1", "--top", "2", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["wall_ms_per_step"] > 0 and summary["threads"]
    assert summary["config"]["seed_loop"] == "serial"
    assert "without model source" in capsys.readouterr().out
