"""The command-line entry points' allocator setting (tbbf_planner._runtime)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from tbbf_planner._runtime import TCACHE_COUNT, allocator_env

glibc = pytest.mark.skipif(sys.platform != "linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")


@glibc
def test_allocator_env_adds_the_tcache_count_once():
    env = allocator_env({"PATH": "/bin"})
    assert env["GLIBC_TUNABLES"] == f"glibc.malloc.tcache_count={TCACHE_COUNT}"
    assert allocator_env(env) is None  # the re-executed process does not loop
    kept = allocator_env({"GLIBC_TUNABLES": "glibc.malloc.mxfast=0"})
    assert kept["GLIBC_TUNABLES"] == f"glibc.malloc.mxfast=0:glibc.malloc.tcache_count={TCACHE_COUNT}"
    assert allocator_env({"GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}) is None  # the user's own
    assert allocator_env({"TBBF_TUNE_MALLOC": "0"}) is None


@glibc
def test_a_program_is_re_executed_with_the_setting_and_keeps_its_arguments(tmp_path):
    script = tmp_path / "prog.py"
    script.write_text("import os, sys\nfrom tbbf_planner._runtime import tune_allocator\ntune_allocator()\n"
                      "print(os.environ.get('GLIBC_TUNABLES'), sys.argv[1:])\n")
    env = {k: v for k, v in os.environ.items() if k not in ("GLIBC_TUNABLES", "TBBF_MALLOC_TUNED",
                                                             "TBBF_TUNE_MALLOC")}
    out = subprocess.run([sys.executable, str(script), "a", "b c"], capture_output=True, text=True, env=env,
                         check=True).stdout.strip()
    assert out == f"glibc.malloc.tcache_count={TCACHE_COUNT} ['a', 'b c']"
