"""The baselines in the planner's harness: each plans a path for a generated paper-stamping problem that the
planner's own retiming accepts; the paper's method maps the demonstration by the object transforms; an
unreachable layout is a failed plan naming its segment; the state machine's primitive is its own.

The simulated run of each baseline is opt-in (``TBBF_BASELINE_SIM=1``, minutes per method)."""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import pytest

from tbbf_planner.baselines import BASELINES, DESCRIPTIONS, METHODS, plan_baseline, run_method
from tbbf_planner.errors import ModelError, ValidationError
from tbbf_planner.therbligs import Therblig

SIM = bool(os.environ.get("TBBF_BASELINE_SIM"))


@pytest.fixture(scope="module")
def problem():
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer import make_problem

    demo = generate_demonstration("paper_stamping", "sim", 0, index=0)
    return make_problem(demo, new_layout_poses(demo, 0))


@pytest.fixture(scope="module")
def runs(problem, tmp_path_factory):
    """Each baseline run without the simulation: plan -> retime -> limit check -> timed report."""
    out = tmp_path_factory.mktemp("baselines")
    return {m: (run_method(m, problem, out / m, simulate=False), out / m) for m in BASELINES}


def test_methods_are_named_and_described():
    assert METHODS == ("tbbf", "bert", "paper", "sm", "dmp", "bc_st1", "bc_st100", "bc_mt1", "bc_mt100")
    assert set(DESCRIPTIONS) == set(METHODS) and all(DESCRIPTIONS[m] for m in METHODS)
    assert BASELINES == ("paper", "sm", "dmp")


@pytest.mark.parametrize("method", BASELINES)
def test_baseline_plans_a_path_the_retiming_accepts(runs, problem, method):
    from tbbf_planner.trajectory import JointPath

    res, out = runs[method]
    assert res.transfer_status.value == "solved", res.transfer.message
    assert res.timing_status is not None and res.timing_status.value in ("ok", "limits_slowed"), res.timing.message
    assert res.limit_violations == []
    assert res.sim_status is None and res.verdict == "planned"  # no verdict of success without the simulation
    for name in ("joint_path.npz", "trajectory.npz", "timing.json", "summary.json", "result.json", "report_timed.json"):
        assert (out / name).is_file(), name
    result = json.loads((out / "result.json").read_text())
    assert result["method"] == method and result["status"] == "solved"
    assert json.loads((out / "summary.json").read_text())["method"] == method
    path = JointPath.load(out / "joint_path.npz")
    assert path.meta["method"] == method and "handoff" in path.meta
    # the planner's segments and gripper events: close on the stamp after the Grasp, open after the Release
    assert [s.therblig for s in path.segments] == [s.therblig for s in problem.segments]
    assert [(e.action, e.obj) for e in path.events] == [("close", "stamp"), ("open", "stamp")]
    assert path.meta["handoff"]["held"][3] == "stamp" and path.meta["handoff"]["held"][0] is None
    # the baseline's own joints, not the demonstration's
    assert np.abs(path.q - problem.demo.q[path.meta["demo_frames"]]).max() > 0.05


def _T(problem, name, turn):
    c, s = math.cos(turn), math.sin(turn)
    Rz = np.eye(4)
    Rz[:2, :2] = [[c, -s], [s, c]]
    return np.asarray(problem.X_WO_new[name]) @ Rz @ np.linalg.inv(np.asarray(problem.X_WO_demo[name]))


def test_paper_keyframes_follow_the_transformed_demonstration(runs, problem):
    """At every Grasp / Use / Release knot the hand is where the demonstrated hand was relative to the
    segment's object, moved with that object (and far from the untransformed demonstration)."""
    from scipy.spatial.transform import Rotation

    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.trajectory import JointPath

    path = JointPath.load(runs["paper"][1] / "joint_path.npz")
    kin = PandaKinematics(limits=problem.panda_limits())
    turns = path.meta["plan"]["symmetry_turns"]
    demo, frames = problem.demo, np.asarray(path.meta["demo_frames"])
    checked, far = 0, 0
    for s in path.segments:
        if s.therblig not in (Therblig.GRASP, Therblig.USE, Therblig.RELEASE):
            continue
        T = _T(problem, s.obj, turns.get(s.obj, 0.0))
        for k in range(s.start, s.stop):
            f = int(frames[k])
            X_demo = np.eye(4)
            X_demo[:3, :3] = Rotation.from_rotvec(demo.rvec_WE[f]).as_matrix()
            X_demo[:3, 3] = demo.p_WE[f]
            X = kin.fk(path.q[k])
            want = T @ X_demo
            assert np.linalg.norm(X[:3, 3] - want[:3, 3]) <= problem.tolerances.keyframe_position + 1e-6, (s, k)
            ang = Rotation.from_matrix(X[:3, :3].T @ want[:3, :3]).magnitude()
            assert ang <= problem.tolerances.keyframe_rotation + 1e-6, (s, k)
            far += np.linalg.norm(X[:3, 3] - X_demo[:3, 3]) > 0.02
            checked += 1
    assert checked > 30 and far == checked  # the layout moved every object the contact segments act on


def test_unreachable_layout_is_a_failed_plan_naming_its_segment(problem, tmp_path):
    from dataclasses import replace

    X = np.asarray(problem.X_WO_new["paper"], float).copy()
    X[0, 3] += 1.5  # far out of the arm's reach
    far = replace(problem, X_WO_new={**problem.X_WO_new, "paper": X})
    bo = plan_baseline("paper", far)
    assert not bo.ok and bo.failed_segments
    f = bo.failed_segments[0]
    assert f["object"] == "paper" and f["position_error_m"] > problem.tolerances.keyframe_position
    res = run_method("paper", far, tmp_path / "far", simulate=False)
    assert res.verdict == "infeasible" and not res.success and res.timing_status is None
    result = json.loads((tmp_path / "far" / "result.json").read_text())
    assert result["method"] == "paper" and result["blocking"]["segments"][0]["object"] == "paper"
    assert "paper" in result["message"]


def test_state_machine_uses_its_own_primitive_and_the_perceived_tool_pose(runs, problem):
    from tbbf_planner.baselines.sm import PRIMITIVES, TASK_PRIMITIVES
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.trajectory import JointPath

    path = JointPath.load(runs["sm"][1] / "joint_path.npz")
    prim = PRIMITIVES[TASK_PRIMITIVES["paper_stamping"]]
    assert path.meta["sm_primitive"] == prim.kind == "press"
    use = [k for s in path.segments if s.therblig is Therblig.USE for k in range(s.start, s.stop)]
    # its fixed force, not the demonstration's 8 N / 35 N presses
    assert np.allclose(path.wrench_W[use, 2].max(), prim.force) and np.allclose(path.wrench_W[:, :2], 0.0)
    kin = PandaKinematics(limits=problem.panda_limits())
    g = next(s for s in path.segments if s.therblig is Therblig.GRASP)
    p = kin.fk(path.q[g.stop - 1])[:3, 3]
    assert np.linalg.norm(p[:2] - np.asarray(problem.X_WO_new["stamp"])[:2, 3]) < 2e-3
    # the machine's own timing: the Use lasts the primitive's duration, not the demonstration's
    u = next(s for s in path.segments if s.therblig is Therblig.USE)
    assert path.t_demo[u.stop - 1] - path.t_demo[u.start - 1] == pytest.approx(prim.duration)


def test_state_machine_refuses_a_task_without_a_program(problem):
    from dataclasses import replace

    from tbbf_planner.baselines.sm import plan_sm

    demo = replace(problem.demo, meta={**problem.demo.meta, "task": "tool_pick_place"})
    with pytest.raises(ValidationError, match="state-machine program"):
        plan_sm(replace(problem, demo=demo))


def test_dmp_without_movement_primitives_is_a_named_error(problem, monkeypatch):
    from tbbf_planner.baselines.dmp import dmp_available, plan_dmp

    monkeypatch.setitem(sys.modules, "movement_primitives", None)
    monkeypatch.setitem(sys.modules, "movement_primitives.dmp", None)
    assert not dmp_available()
    with pytest.raises(ModelError, match="movement_primitives"):
        plan_dmp(problem)


def test_unknown_method_and_tbbf_dispatch(problem, tmp_path, monkeypatch):
    from tbbf_planner import pipeline

    with pytest.raises(ValidationError, match="unknown method"):
        run_method("bc", problem, tmp_path / "x")
    with pytest.raises(ValidationError, match="planner"):
        run_method("paper", problem, tmp_path / "y", max_iter=3)
    seen = {}

    def fake(p, out, **kw):
        seen.update(problem=p, out=out, **kw)
        out.mkdir(parents=True)
        (out / "result.json").write_text(json.dumps({"status": "solved"}))
        return "the planner's result"

    monkeypatch.setattr(pipeline, "run_problem", fake)
    assert run_method("tbbf", problem, tmp_path / "z", simulate=False, max_iter=5) == "the planner's result"
    assert seen["problem"] is problem and seen["simulate"] is False and seen["max_iter"] == 5
    assert json.loads((tmp_path / "z" / "result.json").read_text()) == {"method": "tbbf", "status": "solved"}


@pytest.mark.skipif(not SIM, reason="a simulated run per baseline (minutes each on 2 cores): set TBBF_BASELINE_SIM=1")
@pytest.mark.parametrize("method", BASELINES)
def test_baseline_is_judged_by_the_simulation(problem, tmp_path, method):
    res = run_method(method, problem, tmp_path / method, simulate=True)
    assert res.sim_status is not None, res.to_dict()
    assert (tmp_path / method / "sim_report.json").is_file()
    d = json.loads((tmp_path / method / "summary.json").read_text())
    assert d["verdict"] == res.verdict and d["verdict"] in ("success", "failed", "sim_error")
    assert res.success == (d["verdict"] == "success")


def test_the_package_is_light_and_its_names_resolve():
    """Importing ``tbbf_planner.baselines`` loads no heavy dependency (the evaluation CLI imports it);
    its lazy names are the functions, not modules."""
    import subprocess
    import types

    import tbbf_planner.baselines as b

    code = ("import json, sys\nimport tbbf_planner.baselines\nprint(json.dumps(sorted({m.split('.')[0] for m in "
            "sys.modules} & {'scipy', 'pydrake', 'torch', 'pinocchio', 'casadi', 'toppra', 'movement_primitives'})))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []
    assert all(not isinstance(getattr(b, n), types.ModuleType) for n in b.__all__)
    assert callable(b.run_method) and callable(b.plan_baseline)
