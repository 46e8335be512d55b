"""End-to-end: solve -> retime -> simulate writes every artefact, with a status per stage."""

import json
from pathlib import Path

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.pipeline import run_problem
from tbbf_planner.transfer import load_problem

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"


@pytest.mark.slow
def test_run_problem_writes_all_artefacts(tmp_path):
    src = PROBLEMS / "paper_stamping_sim_coarse.yaml"
    before = src.read_bytes()
    res = run_problem(src, tmp_path / "out", plots=True)
    out = tmp_path / "out"
    assert res.transfer_status == "solved"
    assert res.timing_status in ("ok", "limits_slowed")
    assert res.sim_status in ("success", "failed")  # the run completes; its verdict is the report's
    for name in ("joint_path.npz", "report.json", "result.json", "trajectory.npz", "timing.json", "sim_report.json",
                 "scene_new.json", "summary.json", "trajectory.png", "tcp_paths.png", "sim.png", "report_timed.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["transfer"] == "solved" and summary["simulation"] == res.sim_status
    timed = json.loads((out / "report_timed.json").read_text())
    assert summary["timed_report_satisfied"] == timed["satisfied"]
    fams = {e["family"] for e in timed["entries"]}
    assert "keyframe_position" in fams and "joint_velocity" not in fams
    assert len(timed["t_knot"]) == res.transfer.path.n_knots
    assert all(d["max_rad"] < 0.05 for d in timed["path_deviation"])  # the timed path passes the knots
    assert src.read_bytes() == before  # the input is never touched


def test_output_cannot_be_the_problem_file(tmp_path):
    src = tmp_path / "p.yaml"
    src.write_text((PROBLEMS / "paper_stamping_sim_coarse.yaml").read_text())
    with pytest.raises(ValidationError, match="folder"):
        run_problem(src, src)


def test_timed_report_finds_a_knot_the_trajectory_misses():
    """Re-evaluating the transfer's families where the timed trajectory passes the knots: a trajectory
    that runs through the knots reproduces the transfer's report; one bent away from a Grasp keyframe
    violates keyframe_position there."""
    import dataclasses

    import numpy as np

    from tbbf_planner.pipeline import knot_samples, timed_report
    from tbbf_planner.timing import retime
    from tbbf_planner.transfer import solve
    from tbbf_planner.transfer.evaluator import PlanEvaluator

    problem = load_problem(PROBLEMS / "paper_stamping_sim_coarse.yaml")
    tr = solve(problem, diagnose=False)
    assert tr.ok
    ev = PlanEvaluator.from_path(problem, tr.path)  # the families rebuilt from problem + saved path
    tm = retime(tr.path)
    rep = timed_report(ev, tr.path, tm)
    t_k, _, dev = knot_samples(tr.path, tm.trajectory)
    assert dev.max() < 1e-3 and np.all(np.diff(t_k) >= -1e-9)
    kf = {(e["segment"], e["family"]): e for e in rep["entries"]}
    assert all(e["satisfied"] for k, e in kf.items() if k[1].startswith("keyframe"))
    g = next(i for i, s in enumerate(tr.path.segments) if s.therblig.code == "G")
    q = tm.trajectory.q.copy()
    near = np.abs(np.asarray(tm.trajectory.segment) - g) <= 1
    q[near, 0] += 0.05  # base joint off by 0.05 rad around the Grasp
    bent = dataclasses.replace(tm, trajectory=dataclasses.replace(tm.trajectory, q=q))
    bad = {(e["segment"], e["family"]): e for e in timed_report(ev, tr.path, bent)["entries"]}
    assert not bad[(g, "keyframe_position")]["satisfied"]


@pytest.mark.parametrize("path", sorted((PROBLEMS / "novel").glob("*.yaml")), ids=lambda p: p.stem)
def test_suite_problems_load(path):
    problem = load_problem(path)
    assert problem.demo.meta["task"] in path.stem
    assert set(problem.X_WO_new) >= set(problem.demo.meta["task_objects"])
