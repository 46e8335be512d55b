"""``tbbf simulate`` end to end on saved files, and the PNG plots."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")

from tbbf_planner.cli import main  # noqa: E402
from tbbf_planner.sim import pick_place_example  # noqa: E402


def test_simulate_command_writes_report_and_plot(tmp_path):
    ex = pick_place_example(move_time=0.5, hold_time=0.6)
    traj = ex.traj.save(tmp_path / "traj.npz")
    scene = ex.scene.save(tmp_path / "scene.json")
    out, png = tmp_path / "report.json", tmp_path / "sim.png"
    rc = main(["simulate", str(traj), str(scene), "-o", str(out), "--plot", str(png)])
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["status"] == "success" and d["metrics"]["real_time_factor"] > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_command_bad_criteria_file_is_an_error_line(tmp_path, capsys):
    ex = pick_place_example(move_time=0.5, hold_time=0.6)
    traj = ex.traj.save(tmp_path / "traj.npz")
    scene = ex.scene.save(tmp_path / "scene.json")
    bad = tmp_path / "c.json"
    bad.write_text('{"format": "tbbf.success_criteria", "untouchable": ["teapot"]}')
    rc = main(["simulate", str(traj), str(scene), "--criteria", str(bad)])
    assert rc == 2 and "teapot" in capsys.readouterr().err


def test_register_is_light():
    import subprocess
    import sys

    code = ("import sys, argparse; from tbbf_planner.stage_cli import register; "
            "p = argparse.ArgumentParser(); register(p.add_subparsers()); "
            "print('pydrake' in sys.modules, 'pinocchio' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
