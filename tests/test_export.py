"""``tbbf export``: a timed trajectory at a fixed rate, checked against its limits before it is written."""

import json

import numpy as np
import pytest

from tbbf_planner.export import ExportError, export_trajectory, resample
from tbbf_planner.robot import PandaLimits
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.trajectory import GripperEvent, TimedTrajectory

Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def _traj(speed: float) -> TimedTrajectory:
    """Joint 1 swings by ``speed``/ω rad at ω = 2 rad/s over 2 s (peak speed ``speed`` rad/s)."""
    t = np.linspace(0.0, 2.0, 201)
    w = 2.0
    q = np.tile(Q0, (t.size, 1))
    dq, ddq = np.zeros_like(q), np.zeros_like(q)
    q[:, 0] += speed / w * np.sin(w * t)
    dq[:, 0] = speed * np.cos(w * t)
    ddq[:, 0] = -speed * w * np.sin(w * t)
    return TimedTrajectory(t, q, dq, ddq, np.zeros(t.size, dtype=np.int64), (Segment(Therblig.REST, 0, t.size),),
                           events=(GripperEvent(1.0, "close", "cup"),)).validate()


def test_a_trajectory_within_its_limits_is_written_at_1khz(tmp_path):
    out = export_trajectory(_traj(1.0), tmp_path / "t.csv", rate_hz=1000.0)
    rows = out.read_text().splitlines()
    assert rows[0].startswith("t,q_1,") and rows[0].endswith(",gripper,held")
    assert len(rows) == 1 + 2001  # 2 s at 1 kHz, both ends
    mid = rows[1 + 1500].split(",")
    assert mid[-2:] == ["1", "cup"]  # closed on the cup after 1 s
    js = export_trajectory(_traj(1.0), tmp_path / "t.json", fmt="json", rate_hz=500.0)
    d = json.loads(js.read_text())
    assert d["rate_hz"] == 500.0 and len(d["t"]) == 1001 and d["events"][0]["object"] == "cup"


def test_a_trajectory_over_its_limits_is_refused_and_nothing_is_written(tmp_path):
    lim = PandaLimits.load()
    over = 1.2 * float(lim.dq_max[0])  # 20 % over joint 1's speed limit
    with pytest.raises(ExportError, match="velocity of joint 1"):
        export_trajectory(_traj(over), tmp_path / "t.csv")
    assert not (tmp_path / "t.csv").exists()


def test_bad_rate_and_format_are_named_errors(tmp_path):
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError, match="--rate"):
        resample(_traj(1.0), 0.0)
    with pytest.raises(ValidationError, match="--format"):
        export_trajectory(_traj(1.0), tmp_path / "t.x", fmt="xml")


def test_no_verdict_of_success_while_the_independent_limit_check_fails():
    """The pipeline's success needs the independent 1 kHz check of the trajectory against the problem's
    limits to find nothing, whatever the stages themselves reported."""
    from dataclasses import replace

    from tbbf_planner.handoff import Handoff
    from tbbf_planner.pipeline import PipelineResult, independent_limit_check

    ho = Handoff(problem=None, problem_sha256=None, limits_file=None, task=None, scene={}, payload_masses={},
                 held=(None,), clearance=0.02, retime_clearance=0.01)
    fast = _traj(1.2 * float(PandaLimits.load().dq_max[0]))
    fast = replace(fast, meta={"handoff": ho.to_dict()})
    found = independent_limit_check(fast)
    assert found and found[0]["family"] == "velocity" and found[0]["joint"] == 1
    ok = replace(_traj(1.0), meta={"handoff": ho.to_dict()})
    assert independent_limit_check(ok) == []
    res = PipelineResult("solved", "ok", "success", limit_violations=found)
    assert not res.success and res.verdict == "limits_violated"
    assert PipelineResult("solved", "ok", "success", limit_violations=[]).success
    assert not PipelineResult("solved", "ok", "success").success  # never checked: no verdict of success
