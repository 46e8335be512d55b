"""Light imports: the CLI parser and every package ``__init__`` load no heavy dependency, and the lazy
public names of the packages (:mod:`tbbf_planner._lazy`) resolve to what they name.

Each check runs in a fresh interpreter, so that what this test session imported does not count.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("scipy", "pydrake", "torch", "pinocchio", "casadi", "toppra")
PACKAGES = ("tbbf_planner", "tbbf_planner.baselines", "tbbf_planner.data", "tbbf_planner.evaluation", "tbbf_planner.robot",
            "tbbf_planner.segmentation", "tbbf_planner.sim", "tbbf_planner.timing", "tbbf_planner.transfer",
            "tbbf_planner.perception")


def _run(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON value on its last line."""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


_LOADED = f"json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"


def test_building_the_cli_parser_imports_nothing_heavy():
    loaded = _run(f"import json, sys\nimport tbbf_planner.cli\ntbbf_planner.cli.build_parser()\nprint({_LOADED})")
    assert loaded == [], f"tbbf --help imports {loaded}"


@pytest.mark.parametrize("package", PACKAGES)
def test_a_package_init_imports_nothing_heavy(package):
    loaded = _run(f"import json, sys\nimport {package}\nprint({_LOADED})")
    assert loaded == [], f"import {package} imports {loaded}"


def test_every_lazy_name_resolves():
    code = f"""import importlib, json, types
bad = []
for pkg in {PACKAGES!r}:
    m = importlib.import_module(pkg)
    for name in getattr(m, "__all__", ()):
        if isinstance(getattr(m, name), types.ModuleType):
            bad.append(pkg + "." + name)
print(json.dumps(bad))"""
    assert _run(code) == []


def test_a_name_shared_with_its_submodule_stays_the_function():
    """``tbbf_planner.timing.retime`` and ``tbbf_planner.sim.simulate`` are functions in modules of the
    same name: importing the module (before or after the name) must not shadow the function."""
    code = """import json, types
import tbbf_planner.timing.retime
from tbbf_planner.timing import retime
from tbbf_planner.sim import simulate
import tbbf_planner.sim.simulate
import tbbf_planner
print(json.dumps([isinstance(f, types.FunctionType) for f in (retime, simulate, tbbf_planner.timing.retime,
                  tbbf_planner.sim.simulate, tbbf_planner.retime, tbbf_planner.simulate)]))"""
    assert _run(code) == [True] * 6


def test_the_retime_module_keeps_its_public_names():
    code = """import json
from tbbf_planner.timing.retime import TimingConfig, TimingResult, TimingStatus, retime
from tbbf_planner import timing
print(json.dumps([timing.TimingConfig is TimingConfig, timing.TimingResult is TimingResult,
                  timing.TimingStatus is TimingStatus, timing.retime is retime, callable(retime)]))"""
    assert _run(code) == [True] * 5
