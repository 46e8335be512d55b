"""End-to-end solves: a moved object is transferred; an unreachable one is named; the CLI writes files."""

import json
from pathlib import Path

import numpy as np
import pytest

from tbbf_planner.trajectory import JointPath
from tbbf_planner.transfer import TransferStatus, load_problem, solve

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


@pytest.fixture(scope="module")
def moved():
    return solve(load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml"), diagnose=False)


def test_casadi_solves_a_moved_stamp(moved):
    assert moved.status is TransferStatus.SOLVED, moved.message
    assert moved.report.satisfied
    path = moved.path
    assert path.n_knots == moved.stats["knots"] and moved.stats["keyframes"] >= 10
    assert [e.action for e in path.events] == ["close", "open"]
    # every family was optimised by this back-end and reported per segment
    assert not moved.report.not_expressed
    assert {e.family for e in moved.report.entries} >= {"keyframe_position", "torque", "object_clearance"}
    assert moved.report.worst("keyframe_position") <= 1e-5
    # a clearance entry names the object its worst row keeps the arm off; other families name none
    from tbbf_planner.transfer.clearance import BASE_COLUMN

    names = {o.name for o in load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml").scene.objects}
    for e in moved.report.entries:
        if e.family == "object_clearance":  # a scene object, or the robot's base column (a held object's)
            assert e.against in names | {BASE_COLUMN.name}, e
        elif e.family == "self_clearance":  # the other link its worst row keeps apart
            assert e.against.startswith("panda_"), e
        else:
            assert e.against is None, e


def test_unreachable_pose_is_infeasible_and_names_the_grasp():
    r = solve(load_problem(PROBLEMS / "paper_stamping_sim_unreachable.yaml"), diagnose=False)
    assert r.status in (TransferStatus.INFEASIBLE, TransferStatus.ITERATION_LIMIT), r.message
    names = {(s["therblig"], s["object"]) for s in r.blocking["segments"]}
    assert ("G", "stamp") in names
    assert "keyframe_position" in r.blocking["families"]
    assert "G(stamp)" in r.message
    # decisive evidence: inverse kinematics cannot reach the grasp keyframes at all
    assert ("G", "stamp") in {(u["therblig"], u["object"]) for u in r.blocking["unreachable_keyframes"]}


def test_invalid_input_is_a_status_not_a_traceback(tmp_path):
    r = solve(tmp_path / "nope.yaml")
    assert r.status is TransferStatus.INVALID_INPUT and "no such file" in r.message


def test_cli_solve_writes_the_result_folder(tmp_path):
    from tbbf_planner.cli import main

    out = tmp_path / "out"
    rc = main(["solve", str(PROBLEMS / "paper_stamping_sim_moved.yaml"), "-o", str(out), "--no-diagnose",
               "--no-sim", "--no-plots"])
    assert rc == 0
    path = JointPath.load(out / "joint_path.npz")
    assert path.q.shape[1] == 7
    res = json.loads((out / "result.json").read_text())
    assert res["status"] == "solved"
    rep = json.loads((out / "report.json").read_text())
    assert rep["satisfied"] and rep["entries"]
    from rich.console import Console

    from tbbf_planner.transfer.report import print_report

    print_report(out, Console(file=open(tmp_path / "t.txt", "w")))
    assert "SOLVED" in (tmp_path / "t.txt").read_text()


def test_both_backends_solve_a_small_problem_and_agree():
    prob = load_problem(PROBLEMS / "paper_stamping_sim_coarse.yaml")
    rc = solve(prob, backend="casadi", diagnose=False)
    rd = solve(prob, backend="drake", diagnose=False)
    assert rc.status is TransferStatus.SOLVED, rc.message
    assert rd.status is TransferStatus.SOLVED, rd.message
    assert not rd.report.not_expressed  # every family optimised by Drake too
    assert rd.stats["raw_status"].startswith("SNOPT: feasibility kSolutionFound")  # Drake's own two-phase solve
    from tbbf_planner.transfer.kinematics import symbolic_panda

    kin = symbolic_panda().kin
    tol = prob.tolerances.keyframe_position
    ks = [k for k, s in enumerate(rc.path.segment)]  # same knots in both
    assert rc.path.n_knots == rd.path.n_knots
    Xc, Xd = kin.fk_batch(rc.path.q), kin.fk_batch(rd.path.q)
    from tbbf_planner.transfer.retarget import build_plan

    plan = build_plan(prob)
    dp = np.linalg.norm(Xc[plan.keyframes, :3, 3] - Xd[plan.keyframes, :3, 3], axis=1)
    assert dp.max() <= 2 * tol + 1e-6, ks


def test_report_json_round_trip_and_per_segment_entries(moved):
    from tbbf_planner.transfer.report import ConstraintReport

    rep = moved.report
    back = ConstraintReport.from_dict(json.loads(json.dumps(rep.to_dict())))
    assert back == rep
    n_segments = len(moved.path.segments)
    assert {e.segment for e in rep.entries} == set(range(n_segments))
    for e in rep.entries:
        assert e.satisfied and e.worst_violation >= 0.0 and e.unit
        assert moved.path.t_demo[e.knot] == pytest.approx(e.t_demo)


def test_knot_refinement_keeps_a_transport_clear_between_its_knots():
    """Cluttered plate scrubbing, layout 0: solved on the default knots, the brush's transport to the plate
    clears the tissue box at every knot but cuts 3.5 cm into it between two (found in the simulator:
    the brush hit the box). The refinement ties a knot to that chord and the final path keeps the
    clearance between its knots as well."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer import make_problem

    demo = generate_demonstration("plate_scrubbing", "com", 0, index=0)
    prob = make_problem(demo, new_layout_poses(demo, seed=1000))
    r = solve(prob)
    assert r.status is TransferStatus.SOLVED, r.message
    assert r.stats["refined_knots"] >= 1
    assert r.stats["interval_clearance_min_m"] >= 0.5 * prob.limits.clearance - 1e-6
    # the report holds it, per Transport segment, and it is satisfied
    bk = [e for e in r.report.entries if e.family == "between_knot_clearance"]
    assert bk and all(e.satisfied and e.therblig in ("TE", "TL") for e in bk)
    assert min(e.margin for e in bk) == pytest.approx(r.stats["interval_clearance_min_m"])


def test_a_path_that_cuts_an_object_between_knots_is_not_a_solution():
    """The ``between_knot_clearance`` entries: a chord into an object (gap < 0) fails its segment's entry,
    with the depth and the interval's first knot; a chord short of the clearance but outside is
    satisfied with its margin; segments without checked intervals get none."""
    from tbbf_planner.transfer.report import ConstraintReport, with_between_knot_clearance
    from tbbf_planner.transfer.retarget import build_plan

    plan = build_plan(load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml"))
    trans = [i for i, s in enumerate(plan.knot_segments) if s.therblig.code in ("TE", "TL") and s.stop - s.start >= 3]
    a, b = plan.knot_segments[trans[0]], plan.knot_segments[trans[1]]
    gaps = np.full(plan.n - 1, np.inf)
    gaps[a.start + 1], gaps[b.start] = -0.004, 0.003
    rep = with_between_knot_clearance(ConstraintReport((), "casadi"), plan, gaps)
    assert not rep.satisfied
    by_seg = {e.segment: e for e in rep.entries}
    assert set(by_seg) == {trans[0], trans[1]}
    bad, ok = by_seg[trans[0]], by_seg[trans[1]]
    assert not bad.satisfied and bad.worst_violation == pytest.approx(0.004) and bad.knot == a.start + 1
    assert ok.satisfied and ok.margin == pytest.approx(0.003) and ok.worst_violation == 0.0
    assert rep.violated_families() == ["between_knot_clearance"]


def test_an_iteration_limit_is_continued_from_the_last_iterate(moved):
    """Given fewer iterations than the moved stamp needs, IPOPT stops short (without retries: the
    iteration limit); with retries the transfer continues once from that iterate (a fresh barrier) and
    solves, as the second attempt, within the same iteration budget (a restart from the first attempt's
    start would stop short again). IPOPT's path is chaotic in the iteration budget, so the budgets tried
    are the largest few short of the full solve at which the first attempt alone fails; from at least one
    of them the continuation alone must solve."""
    prob = load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml")
    n = int(moved.stats["iterations"])
    short = [m for m in range(n - 1, max(n // 2, 2) - 1, -1)
             if solve(prob, diagnose=False, max_iter=m, retries=0).status is TransferStatus.ITERATION_LIMIT][:4]
    assert short, "no budget below the full solve's stops IPOPT short"
    seen = []
    for m in short:
        r = solve(prob, diagnose=False, max_iter=m)
        seen.append((m, r.status.value, r.stats["attempts"], r.stats["iterations"]))
        if r.status is TransferStatus.SOLVED and r.stats["attempts"] == 2 and r.stats["iterations"] <= m:
            break
    else:
        raise AssertionError(f"the continuation from the last iterate never solved alone: {seen}")


def test_a_between_knot_failure_alone_is_not_diagnosed_by_relaxing_families():
    """Knot refinement, not a family of the NLP, enforces the between-knot clearance: where it is all that
    fails, the diagnosis has nothing to relax (and runs no trial solve)."""
    from tbbf_planner.transfer.diagnose import diagnose_families
    from tbbf_planner.transfer.report import ConstraintReport, with_between_knot_clearance
    from tbbf_planner.transfer.retarget import build_plan

    prob = load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml")
    plan = build_plan(prob)
    k = next(s for s in plan.knot_segments if s.therblig.code in ("TE", "TL") and s.stop - s.start >= 3).start
    gaps = np.full(plan.n - 1, np.inf)
    gaps[k] = -0.01
    rep = with_between_knot_clearance(ConstraintReport((), "casadi"), plan, gaps)
    assert diagnose_families(prob, plan, None, None, None, "casadi", {}, rep) == ([], [])


def test_the_time_budget_stops_the_attempts_and_the_solver(monkeypatch):
    """A CPU-clock budget too small for the moved stamp: IPOPT is given what is left (its own CPU-time limit stops
    it), no retry and no diagnosis trial starts, and the verdict is the iteration / time limit with the
    families violated at the last iterate. (The solver's least allotment is lowered to 10 ms so that no
    machine is fast enough to reach a feasible iterate in it.)"""
    import tbbf_planner.transfer.backends as backends

    monkeypatch.setattr(backends, "MIN_SOLVER_TIME_S", 0.01)
    prob = load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml")
    r = solve(prob, time_limit=0.01, time_clock="cpu")
    assert r.status is TransferStatus.ITERATION_LIMIT, r.message
    assert r.stats["time_limit_hit"] and r.stats["time_limit_s"] == 0.01 and r.stats["time_clock"] == "cpu"
    assert r.stats["raw_status"] == "Maximum_CpuTime_Exceeded"
    assert r.stats["attempts"] == 1 and r.blocking["families_blocking"] == [] and r.blocking["families"]
    assert "time limit" in r.message
    # on the wall clock: IPOPT's wall-time limit is set too
    w = solve(prob, time_limit=0.01, time_clock="wall", diagnose=False)
    assert w.status is TransferStatus.ITERATION_LIMIT and w.stats["time_clock"] == "wall"
    assert w.stats["raw_status"] in ("Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded")


def test_cli_time_limit_reaches_the_transfer(tmp_path):
    from tbbf_planner.cli import main

    out = tmp_path / "out"
    rc = main(["solve", str(PROBLEMS / "paper_stamping_sim_moved.yaml"), "-o", str(out), "--no-diagnose",
               "--no-sim", "--no-plots", "--time-limit", "0.1", "-q"])
    res = json.loads((out / "result.json").read_text())
    # the option reaches the transfer; whether 0.1 s of CPU stops this solve depends on the machine's speed
    # (IPOPT is always given MIN_SOLVER_TIME_S), so the verdict and the exit code must agree with each other
    assert res["stats"]["time_limit_s"] == 0.1
    if res["status"] == "iteration_limit":
        assert rc == 1 and res["stats"]["time_limit_hit"]
    else:
        assert res["status"] == "solved" and rc == 0


def test_the_continuation_on_the_clearance_solves_from_a_stopped_attempt():
    """An attempt stopped by the iteration limit in clutter, continued with the clearance halved and then
    at the full clearance, solves; the final families hold the problem's own clearance."""
    from tbbf_planner.transfer.clearance import ObjectClearance
    from tbbf_planner.transfer.grasp_search import choose_symmetry
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.retarget import build_plan
    from tbbf_planner.transfer.solve import CONTINUATION_SCALE, _attempt, _clearance_continuation, _Setup

    prob = load_problem(PROBLEMS / "paper_stamping_com_moved.yaml")
    sp = symbolic_panda()
    plan, Q0, ok = choose_symmetry(prob, sp.kin, build_plan(prob), sp)
    stopped = _attempt(_Setup(prob, sp, "casadi", {"max_iter": 5}), plan, Q0, ok)
    assert not stopped.satisfied and stopped.result.outcome.value == "iteration_limit"
    out = _clearance_continuation(_Setup(prob, sp, "casadi", {}), stopped)
    assert out.satisfied, out.report.violated_families()
    oc = [f for f in out.families if isinstance(f, ObjectClearance)]
    assert oc and all(f.clearance == prob.limits.clearance for f in oc) and 0 < CONTINUATION_SCALE < 1
