"""Benchmark: solve time vs demonstration length, and the planner vs rigid retargeting.

``python -m tbbf_planner.transfer.benchmark [--durations 30 60 120] [--layouts N] [--drake [S ...]]
[--plain] [--out out/bench_transfer]`` prints a table and writes ``transfer_benchmark.csv`` and ``.md`` (machine
noted). ``time_s``: warm start + problem build + solver of the last active-set round; ``total_s``: the
whole ``solve`` call (every round, the report); ``cpu_s``: the process CPU time of that call (the same
figure, unaffected by other jobs on the machine). ``--plain`` adds the CasADi back-end's direct
formulation (CasADi's own AD of the whole NLP) next to the lifted default, on the same machine and load;
with ``--drake`` the feasibility verdicts of the two back-ends are compared at the end. Problems: paper
stamping (novel task) in the sim and com layouts with the stamp moved by a fixed offset, and with
``--layouts N`` by N - 1 more seeded random ones (:func:`stamp_offsets`); the summary gives per
demonstration length the median over all its problems (IPOPT's iteration count changes much with small
changes of the problem, so one problem per length is a thin figure).

Rigid retargeting (baseline): one transform for the whole demonstration — that of the first grasped object
— applied to every TCP pose, then IK along the path; its keyframe errors are measured against the
object-relative keyframes of every segment with the same constraint families as the planner.
DMP transfer (baseline): :func:`_dmp`. Keyframe errors of the baselines are distances to the keyframes
(m); the planner's column is its violation beyond the 1-mm tolerance (0 = within).
"""

from __future__ import annotations

import argparse
import csv
import io
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from rich.console import Console
from scipy.spatial.transform import Rotation
from rich.table import Table

from tbbf_planner.machine import describe_machine
from tbbf_planner.transfer.constraints import build_families, evaluate_numeric
from tbbf_planner.transfer.kinematics import SymbolicPanda, symbolic_panda
from tbbf_planner.transfer.problem import _generated, make_problem
from tbbf_planner.transfer.retarget import Plan, build_plan, frame_transform
from tbbf_planner.transfer.solve import TransferResult, solve

if TYPE_CHECKING:
    from tbbf_planner.transfer.problem import TransferProblem


#: the stamp's displacement of layout 0 (x, y in m, yaw in rad); the others are drawn by :func:`stamp_offsets`
FIXED_OFFSET = (-0.04, 0.03, 0.2)


def stamp_offsets(n: int, seed: int = 0) -> list[tuple[float, float, float]]:
    """``n`` displacements of the stamp: layout 0 is :data:`FIXED_OFFSET`, layout ``i > 0`` is drawn from
    ``default_rng(seed + i)``, x and y uniform in +-6 cm, yaw in +-0.4 rad."""
    out = [FIXED_OFFSET]
    for i in range(1, n):
        g = np.random.default_rng(seed + i)
        out.append((float(g.uniform(-0.06, 0.06)), float(g.uniform(-0.06, 0.06)), float(g.uniform(-0.4, 0.4))))
    return out[:n]


def _problems(durations, layouts: int = 1):
    """``(name, problem)``: per duration, scenario and layout, paper stamping with the stamp displaced."""
    for dur in durations:
        for sc in ("sim", "com"):
            d = _generated("paper_stamping", sc, 0, 0, float(dur))
            o = d.scene_obj().object("stamp")
            for i, (dx, dy, dyaw) in enumerate(stamp_offsets(layouts)):
                name = f"paper_stamping_{sc}_{dur:.0f}s" + (f"_L{i}" if i else "")
                yield name, make_problem(d, {"stamp": [o.x + dx, o.y + dy, o.yaw + dyaw]})


def problem_tol(problem) -> float:
    """Keyframe errors are reported as distance to the keyframe: violation + tolerance."""
    return problem.tolerances.keyframe_position


def _rigid(problem: TransferProblem, sp: SymbolicPanda) -> tuple[float, dict[str, tuple[float, float]]]:
    """Rigid retargeting: IK along the demonstration moved with the first grasped object's transform."""
    plan = build_plan(problem)
    first = next(s.obj for s in problem.segments if s.obj is not None)
    T = frame_transform(problem.X_WO_new[first], problem.X_WO_demo[first])
    t0 = time.perf_counter()
    r = sp.kin.ik_track(T @ plan.X_demo, plan.q_demo[0], max_joint_step=1.0)
    dt = time.perf_counter() - t0
    return dt, _measure_families(problem, plan, sp, r.q)


def _measure_families(problem: TransferProblem, plan: Plan, sp: SymbolicPanda, Q) -> dict[str, tuple[float, float]]:
    """Worst violation and smallest margin of every constraint family on a baseline's joint path."""
    out = {}
    for f in build_families(problem, plan, sp):
        g, rows = evaluate_numeric(f, np.asarray(Q), sp)
        v, m = f.measure(g, rows.lb, rows.ub)
        out[f.name] = (float(v.max(initial=0.0)), float(m.min(initial=np.inf)))
    return out


def _pq(X: np.ndarray) -> np.ndarray:
    """``(N, 7)`` positions and unit quaternions ``(w, x, y, z)`` (continuous sign) of poses ``X (N, 4, 4)``."""
    q = Rotation.from_matrix(X[:, :3, :3]).as_quat()  # x, y, z, w
    q = np.c_[q[:, 3], q[:, :3]]
    for i in range(1, len(q)):  # continuous sign
        if q[i] @ q[i - 1] < 0:
            q[i] = -q[i]
    return np.c_[X[:, :3, 3], q]


def _dmp(problem: TransferProblem, sp: SymbolicPanda) -> tuple[float, dict[str, tuple[float, float]]]:
    """DMP transfer (movement_primitives' CartesianDMP): one DMP per segment, imitating the demonstrated
    TCP path of the segment, started where the previous one ended and aimed at the segment's retargeted
    end pose; joints by IK along the result."""
    from movement_primitives.dmp import CartesianDMP  # an optional dependency of the benchmark only

    plan = build_plan(problem)
    t0 = time.perf_counter()
    X_out = np.empty_like(plan.X_ref)
    start = None
    for i, s in enumerate(plan.knot_segments):
        ks = np.arange(s.start, s.stop)
        Y = _pq(plan.X_demo[ks])
        T = plan.t[ks] - plan.t[ks[0]]
        if ks.size < 3 or T[-1] <= 0:
            X_out[ks] = plan.X_ref[ks]
            start = _pq(plan.X_ref[ks[-1:]])[0]
            continue
        dmp = CartesianDMP(execution_time=float(T[-1]), dt=float(np.min(np.diff(T))), n_weights_per_dim=20)
        dmp.imitate(T, Y)
        goal = _pq(plan.X_ref[ks[-1:]])[0]
        dmp.configure(start_y=Y[0] if start is None else start, goal_y=goal)
        tt, P = dmp.open_loop()
        idx = np.clip(np.searchsorted(tt, T), 0, len(tt) - 1)
        P = P[idx]
        X = np.tile(np.eye(4), (ks.size, 1, 1))
        X[:, :3, 3] = P[:, :3]
        X[:, :3, :3] = Rotation.from_quat(np.c_[P[:, 4:], P[:, 3]]).as_matrix()
        X_out[ks] = X
        start = goal
    r = sp.kin.ik_track(X_out, plan.q_demo[0], max_joint_step=1.0)
    dt = time.perf_counter() - t0
    return dt, _measure_families(problem, plan, sp, r.q)




def duration_summary(rows: list[dict], durations: dict[str, float]) -> list[str]:
    """One line per demonstration length: the median (and the range) of ``total_s`` and ``cpu_s`` of the
    ``planner/casadi`` rows of that length, and how many solved."""
    by: dict[float, list[dict]] = {}
    for r in rows:
        if r["method"] == "planner/casadi":
            by.setdefault(round(durations[r["problem"]]), []).append(r)
    out = []
    for dur in sorted(by):
        rs = by[dur]
        tot = np.array([r["total_s"] for r in rs], float)
        cpu = np.array([r["cpu_s"] for r in rs], float)
        solved = sum(r["status"] == "solved" for r in rs)
        out.append(f"{dur:.0f}-s demonstration: median total {np.median(tot):.3f} s (range {tot.min():.3f}-"
                   f"{tot.max():.3f}), median CPU {np.median(cpu):.3f} s, over {len(rs)} problems; "
                   f"{solved}/{len(rs)} solved")
    return out


def _parse(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--durations", type=float, nargs="+", default=[30.0, 60.0, 120.0], metavar="S")
    ap.add_argument("--drake", type=float, nargs="*", default=None, metavar="S",
                    help="also run the Drake back-end (slow) on the demonstrations of these durations (none: all)")
    ap.add_argument("--repeat", type=int, default=3, help="planner solves per problem (the median is shown)")
    ap.add_argument("--layouts", type=int, default=1,
                    help="stamp displacements per scenario and duration: the fixed one, then seeded random ones "
                         "(+-6 cm, +-0.4 rad); the summary's median is over all of them")
    ap.add_argument("--plain", action="store_true",
                    help="also time the CasADi back-end's direct ('plain') formulation, CasADi's own derivatives "
                         "of the whole NLP, next to the default lifted one (row planner/casadi-plain)")
    ap.add_argument("--out", default="out/bench_transfer")
    return ap.parse_args(argv)


def _planner_row(name: str, prob: TransferProblem, label: str, kw: dict, repeat: int) -> dict:
    """The table row of the planner with back-end ``label`` on ``prob`` (the median of ``repeat`` solves
    for CasADi, one for Drake)."""
    be = label.split("-")[0]
    times, totals, cpus = [], [], []
    r: TransferResult | None = None
    for _ in range(repeat if be == "casadi" else 1):
        c0 = time.process_time()
        r = solve(prob, backend=be, diagnose=False, **kw)
        cpus.append(time.process_time() - c0)
        times.append(r.stats.get("solve_time_s", float("nan")) + r.stats.get("build_time_s", 0)
                     + r.stats.get("warm_start_time_s", 0))
        totals.append(r.stats.get("total_time_s", float("nan")))
    rep = r.report
    return {"problem": name, "method": f"planner/{label}", "status": r.status.value,
            "knots": r.stats.get("knots"), "keyframes": r.stats.get("keyframes"),
            "time_s": round(float(np.median(times)), 3),
            "total_s": round(float(np.median(totals)), 3),
            "cpu_s": round(float(np.median(cpus)), 3),
            "solver_s": round(r.stats.get("solve_time_s", float("nan")), 3),
            "keyframe_err_m": rep.worst("keyframe_position") if rep else None,
            "dq_viol_rad_s": rep.worst("joint_velocity") if rep else None,
            "ddq_viol_rad_s2": rep.worst("joint_acceleration") if rep else None,
            "tau_viol_Nm": rep.worst("torque") if rep else None,
            "min_clearance_margin_m": rep.min_margin("object_clearance") if rep else None}


def _baseline_row(name: str, prob: TransferProblem, label: str, fn, sp: SymbolicPanda) -> dict:
    """The table row of a baseline (:func:`_rigid`, :func:`_dmp`) on ``prob``."""
    try:
        dt, m = fn(prob, sp)
    except Exception as exc:  # noqa: BLE001 - a baseline failing is a table row, not a crash
        return {"problem": name, "method": label, "status": f"failed: {exc}"[:40], "knots": None,
                "keyframes": None, "time_s": None, "total_s": None, "cpu_s": None, "solver_s": None,
                "keyframe_err_m": None, "dq_viol_rad_s": None,
                "ddq_viol_rad_s2": None, "tau_viol_Nm": None,
                "min_clearance_margin_m": None}
    return {"problem": name, "method": label, "status": "-", "knots": None, "keyframes": None,
            "time_s": round(dt, 3), "total_s": round(dt, 3), "cpu_s": None, "solver_s": None,
            "keyframe_err_m": m["keyframe_position"][0] + problem_tol(prob),
            "dq_viol_rad_s": m["joint_velocity"][0], "ddq_viol_rad_s2": m["joint_acceleration"][0],
            "tau_viol_Nm": m["torque"][0],
            "min_clearance_margin_m": m["object_clearance"][1]}


def _write(rows: list[dict], durations: dict[str, float], out: Path) -> None:
    """Print the table and the summary; write ``transfer_benchmark.csv`` and ``.md`` into ``out``."""
    machine = describe_machine()
    t = Table(title=f"transfer benchmark ({machine})")
    for c in rows[0]:
        t.add_column(c)
    for r in rows:
        t.add_row(*[f"{v:.4g}" if isinstance(v, float) else str(v) for v in r.values()])
    Console().print(t)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    (out / "transfer_benchmark.csv").write_text(buf.getvalue())
    md = [f"# Transfer benchmark\n\nMachine: {machine}\n", "| " + " | ".join(rows[0]) + " |",
          "|" + "---|" * len(rows[0])]
    md += ["| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in r.values()) + " |" for r in rows]
    verdict = {}
    for r in rows:
        if r["method"] in ("planner/casadi", "planner/drake"):
            verdict.setdefault(r["problem"], {})[r["method"]] = r["status"] == "solved"
    both = {k: v for k, v in verdict.items() if len(v) == 2}
    if both:
        agree = sum(v["planner/casadi"] == v["planner/drake"] for v in both.values())
        line = f"Drake vs CasADi feasibility verdicts: {agree}/{len(both)} problems agree"
        Console().print(line)
        md += ["", line]
    md += ["", "Per demonstration length, over its problems (scenarios x layouts), the CasADi back-end:", ""]
    for line in duration_summary(rows, durations):
        Console().print(line)
        md.append(f"- {line}")
    (out / "transfer_benchmark.md").write_text("\n".join(md) + "\n")


def main(argv=None) -> int:
    a = _parse(argv)
    sp = symbolic_panda()
    rows = []
    durations = {}
    for name, prob in _problems(a.durations, a.layouts):
        dur = float(prob.demo.duration + prob.demo.dt)
        durations[name] = dur
        use_drake = a.drake is not None and (not a.drake or any(abs(dur - d) < 1.0 for d in a.drake))
        runs = [("casadi", {})] + ([("casadi-plain", {"formulation": "plain"})] if a.plain else []) \
            + ([("drake", {})] if use_drake else [])
        for label, kw in runs:
            rows.append(_planner_row(name, prob, label, kw, a.repeat))
        for label, fn in (("rigid", _rigid), ("dmp", _dmp)):
            rows.append(_baseline_row(name, prob, label, fn, sp))
    _write(rows, durations, Path(a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
