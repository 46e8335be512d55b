"""The stage hand-off: each stage's saved output is the next stage's whole input.

``tbbf retime OUT/joint_path.npz`` then ``tbbf simulate OUT/trajectory.npz`` reproduce what ``tbbf solve``
wrote, bit for bit, on a problem whose payload and clearance change the timing; a problem's own limits
file reaches every stage.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from tbbf_planner.cli import main
from tbbf_planner.errors import ValidationError
from tbbf_planner.handoff import Handoff
from tbbf_planner.trajectory import JointPath, TimedTrajectory

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
MOTION = ("t", "q", "dq", "ddq", "segment", "wrench_W")


def _criteria(report_file: Path) -> dict:
    d = json.loads(report_file.read_text())
    return {(c["name"], c.get("segment")): (c["passed"], c["value"]) for c in d["criteria"]}


@pytest.mark.slow
def test_stages_one_by_one_reproduce_solve(tmp_path):
    src = tmp_path / "p.yaml"
    src.write_text((PROBLEMS / "paper_stamping_sim_moved.yaml").read_text())
    out = tmp_path / "out"
    assert main(["solve", str(src), "-o", str(out), "--no-plots", "--no-diagnose"]) in (0, 1)
    ho = Handoff.of(JointPath.load(out / "joint_path.npz"))
    assert ho.problem == str(src.resolve()) and ho.task == "paper_stamping"
    assert any(ho.held) and ho.payload_masses["stamp"] > 0  # the payload matters to the torques
    assert main(["retime", str(out / "joint_path.npz"), "-o", str(tmp_path / "traj.npz")]) == 0
    a, b = TimedTrajectory.load(out / "trajectory.npz"), TimedTrajectory.load(tmp_path / "traj.npz")
    for name in MOTION:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert [e.to_dict() for e in a.events] == [e.to_dict() for e in b.events]
    rc = main(["simulate", str(tmp_path / "traj.npz"), "-o", str(tmp_path / "sim.json")])
    assert _criteria(tmp_path / "sim.json") == _criteria(out / "sim_report.json")
    summary = json.loads((out / "summary.json").read_text())
    assert rc == (0 if summary["simulation"] == "success" else 1)


@pytest.mark.slow
def test_without_the_handoff_the_timing_differs(tmp_path):
    """The record is what makes the retiming agree: without payload masses and clearance check (a bare
    retime of the same knots) the accelerations on this problem differ."""
    from tbbf_planner.pipeline import retime_stage
    from tbbf_planner.timing import retime
    from tbbf_planner.transfer import load_problem, solve

    from tbbf_planner.pipeline import _with_handoff, make_handoff

    problem = load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml")
    tr = solve(problem, diagnose=False)
    assert tr.ok, tr.message
    path = _with_handoff(tr.path, make_handoff(problem, tr.path))
    full = retime_stage(path, problem=problem).trajectory
    bare = retime(tr.path).trajectory
    assert full.t.size != bare.t.size or not np.array_equal(full.ddq, bare.ddq)


def _custom_limits(tmp_path: Path, speed: float, torque: float) -> Path:
    from tbbf_planner.robot.limits import LIMITS_YAML

    d = yaml.safe_load(Path(LIMITS_YAML).read_text())
    d["joints"]["velocity_max"] = [speed * v for v in d["joints"]["velocity_max"]]
    d["joints"]["torque_max"] = [torque * v for v in d["joints"]["torque_max"]]
    f = tmp_path / "custom_limits.yaml"
    f.write_text(yaml.safe_dump(d))
    return f


@pytest.mark.slow
def test_a_problems_limits_file_reaches_timing_and_simulation(tmp_path):
    """Joint speeds at 0.4 and torques at 0.9 of the datasheet: the timed trajectory keeps to the file's
    speeds, its 1 kHz verification measures against them, and the simulation checks the torques against
    the file's ``tau_max``."""
    from tbbf_planner.pipeline import run_problem
    from tbbf_planner.robot import PandaLimits

    lim_file = _custom_limits(tmp_path, 0.4, 0.9)
    raw = yaml.safe_load((PROBLEMS / "paper_stamping_sim_coarse.yaml").read_text())
    raw.setdefault("limits", {})["file"] = str(lim_file)
    src = tmp_path / "p.yaml"
    src.write_text(yaml.safe_dump(raw))
    res = run_problem(src, tmp_path / "out", plots=False, diagnose=False)
    assert res.transfer_status.value == "solved", res.transfer.message
    lim, sheet = PandaLimits.load(lim_file), PandaLimits.load()
    traj = TimedTrajectory.load(tmp_path / "out" / "trajectory.npz")
    assert Handoff.of(traj).limits_file == str(lim_file.resolve())
    assert (np.abs(traj.dq) / lim.dq_max).max() <= 1.0 + 1e-6
    worst = max(v["max_ratio"] for v in res.timing.verification if v["family"] == "velocity")
    assert worst <= 1.0 + 1e-6
    assert res.sim is not None and res.sim.log is not None
    assert np.allclose(res.sim.log.tau_max, lim.tau_max) and not np.allclose(lim.tau_max, sheet.tau_max)


def test_a_path_without_handoff_record_is_a_named_error(tmp_path):
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.pipeline import retime_stage

    path = JointPath.from_demonstration(generate_demonstration("paper_stamping", "sim", 0), stride=4)
    with pytest.raises(ValidationError, match="hand-off"):
        retime_stage(path)


def test_a_changed_problem_file_is_noticed(tmp_path):
    from tbbf_planner.handoff import file_sha256

    f = tmp_path / "p.yaml"
    f.write_text("a: 1\n")
    ho = Handoff(problem=str(f), problem_sha256=file_sha256(f), limits_file=None, task=None, scene={},
                 payload_masses={}, held=(), clearance=0.02, retime_clearance=0.01)
    assert Handoff.from_dict(ho.to_dict()) == ho
    assert ho.check_problem_file() == f
    f.write_text("a: 2\n")
    with pytest.raises(ValidationError, match="changed"):
        ho.check_problem_file()
    bad = dict(ho.to_dict(), version=99)
    with pytest.raises(ValidationError, match="version"):
        Handoff.from_dict(bad)
