"""The suite's XLA compile settings (tests/fast_compile.py) survive an XLA that lacks one."""

import fast_compile
import pytest


def test_a_setting_this_xla_does_not_know_is_left_out(monkeypatch):
    assert not fast_compile.accepted("--xla_no_such_setting=true")
    known = {"xla_backend_optimization_level": "0"}
    monkeypatch.setattr(fast_compile, "FLAGS", {**known, "xla_no_such_setting": "true"})
    got = fast_compile.with_flags("--xla_force_host_platform_device_count=1")
    assert got == "--xla_force_host_platform_device_count=1 --xla_backend_optimization_level=0"
    # nothing is added, nor probed, when every setting is named already
    monkeypatch.setattr(fast_compile, "accepted", lambda flags: pytest.fail("probed " + flags))
    named = got + " --xla_no_such_setting=false"
    assert fast_compile.with_flags(named) == named
