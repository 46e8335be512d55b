"""Optimisation back-ends behind one interface: :class:`CasadiBackend` (IPOPT, exact first and second
derivatives through CasADi's algorithmic differentiation) and :class:`DrakeBackend` (Drake
``MathematicalProgram`` with Drake's own ``PositionConstraint`` / ``OrientationConstraint`` for the pose
families, linear constraints for the linear families, SNOPT or IPOPT).

A back-end gets the families (the same objects the report evaluates) and returns a
:class:`BackendResult`; ``expressed`` says, per family, whether the back-end optimised it (a family it
cannot express is still checked by the report, which says so).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from tbbf_planner.transfer.constraints import INF, Family, objective

__all__ = ["BackendResult", "CasadiBackend", "DrakeBackend", "get_backend"]

log = logging.getLogger(__name__)


@dataclass
class BackendResult:
    """``Q (N, 7)`` rad the solver ended at; ``raw_status`` its own words; ``outcome`` one of
    ``"solved"``, ``"infeasible"``, ``"iteration_limit"``, ``"numerical_failure"``."""

    Q: np.ndarray
    outcome: str
    raw_status: str
    iterations: int
    solve_time: float
    build_time: float
    expressed: dict[str, bool] = field(default_factory=dict)
    cost: float = float("nan")


_IPOPT_OUTCOME = {
    "Solve_Succeeded": "solved", "Solved_To_Acceptable_Level": "solved",
    "Infeasible_Problem_Detected": "infeasible", "Maximum_Iterations_Exceeded": "iteration_limit",
    "Maximum_CpuTime_Exceeded": "iteration_limit", "Maximum_WallTime_Exceeded": "iteration_limit",
    "Restoration_Failed": "infeasible", "Search_Direction_Becomes_Too_Small": "numerical_failure",
}


#: How each back-end expresses each family (the report carries it as ``meta["formulation"]``).
FORMULATION = {
    "casadi": {
        "joint_position": "IPOPT variable bounds",
        "joint_velocity": "linear rows (finite differences) of the shared family, every row",
        "joint_acceleration": "linear rows (finite differences) of the shared family, every row",
        "hold_still": "linear equality rows of the shared family",
        "keyframe_position": "shared family rows (CasADi, exact derivatives)",
        "keyframe_orientation": "shared family rows (CasADi, exact derivatives)",
        "path_position": "shared family rows (CasADi, exact derivatives)",
        "path_orientation": "shared family rows (CasADi, exact derivatives)",
        "singularity": "shared family rows (CasADi), active set",
        "torque": "shared family rows (CasADi), active set",
        "table_clearance": "shared family rows (CasADi sphere model), active set",
        "object_clearance": "shared family rows (CasADi sphere model vs object cylinders), active set",
    },
    "drake": {
        "joint_position": "Drake BoundingBoxConstraint",
        "joint_velocity": "Drake LinearConstraint per row (read off the shared family rows)",
        "joint_acceleration": "Drake LinearConstraint per row (read off the shared family rows)",
        "hold_still": "Drake LinearConstraint per row (read off the shared family rows)",
        "keyframe_position": "Drake PositionConstraint (box of half-width tol/sqrt(3), inside the reported ball)",
        "keyframe_orientation": "Drake OrientationConstraint (0.98 tol)",
        "path_position": "Drake PositionConstraint (box of half-width tol/sqrt(3), inside the reported ball)",
        "path_orientation": "Drake OrientationConstraint (0.98 tol)",
        "singularity": "shared family rows evaluated by CasADi, one Drake constraint per knot (no Drake equivalent)",
        "torque": "shared family rows evaluated by CasADi, one Drake constraint per knot (no Drake equivalent)",
        "table_clearance": ("NOT Drake's MinimumDistanceLowerBoundConstraint: the shared sphere-vs-table rows "
                            "evaluated by CasADi, one Drake constraint per knot (the table is not in the "
                            "optimisation plant)"),
        "object_clearance": ("NOT Drake's MinimumDistanceLowerBoundConstraint: the shared sphere-vs-object-"
                             "cylinder rows evaluated by CasADi, one Drake constraint per knot (the scene "
                             "objects are not in the optimisation plant)"),
    },
}


class CasadiBackend:
    """IPOPT through CasADi. Options: ``max_iter`` (300), ``tol`` (1e-6), ``print_level`` (0),
    ``max_cpu_time`` s (60), ``hessian`` (``"exact"`` or ``"limited-memory"``)."""

    name = "casadi"

    def solve(self, families: list[Family], sp, plan, Q0: np.ndarray, options: dict,
              masks: dict | None = None) -> BackendResult:
        import casadi as ca

        masks = masks or {}
        t0 = time.perf_counter()
        n = plan.n
        sym = ca.SX if options.get("symbolic", "MX") == "SX" else ca.MX
        X = sym.sym("q", 7 * n)
        Q = ca.reshape(X, 7, n)
        lbx, ubx = np.full(7 * n, -INF), np.full(7 * n, INF)
        gs, lbg, ubg = [], [], []
        expressed = {}
        for f in families:
            mask = masks.get(f.name)
            if mask is not None and hasattr(f, "active") and f.name in ("singularity", "torque"):
                # per-knot families: build only the knots that have an active row
                per = mask.reshape(f.n, -1)
                f.active = per.any(axis=1)
                rows = f.evaluate(Q, sp)
                f.active = None
                mask = per[per.any(axis=1)].ravel()
            else:
                rows = f.evaluate(Q, sp)
            expressed[f.name] = True
            if f.name == "joint_position":
                lbx, ubx = rows.lb.copy(), rows.ub.copy()
                continue
            if rows.lb.size == 0:
                continue
            if mask is not None:
                idx = np.flatnonzero(mask)
                if idx.size == 0:
                    continue
                gs.append(rows.g[list(idx)])
                lbg.append(rows.lb[idx])
                ubg.append(rows.ub[idx])
                continue
            gs.append(rows.g)
            lbg.append(rows.lb)
            ubg.append(rows.ub)
        J = objective(Q, sp, plan)
        nlp = {"x": X, "f": J, "g": ca.vertcat(*gs) if gs else sym(0, 1)}
        opts = {"ipopt.print_level": int(options.get("print_level", 0)), "print_time": False,
                "expand": bool(options.get("expand", False)),  # True: faster iterations, slower build
                "ipopt.sb": "yes", "ipopt.max_iter": int(options.get("max_iter", 300)),
                "ipopt.tol": float(options.get("tol", 1e-6)),
                "ipopt.constr_viol_tol": float(options.get("constr_viol_tol", 1e-7)),
                "ipopt.max_cpu_time": float(options.get("max_cpu_time", 20.0)),
                "ipopt.hessian_approximation": str(options.get("hessian", "exact")),
                "ipopt.mu_strategy": "adaptive", "ipopt.warm_start_init_point": "yes",
                "ipopt.bound_push": 1e-8, "ipopt.bound_frac": 1e-8}
        solver = ca.nlpsol("transfer", "ipopt", nlp, opts)
        x0 = np.clip(Q0.reshape(-1), lbx, ubx)  # (N, 7) row-major == vec of Q (7, N)
        build = time.perf_counter() - t0
        t1 = time.perf_counter()
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate(lbg) if lbg else np.zeros(0),
                     ubg=np.concatenate(ubg) if ubg else np.zeros(0))
        dt = time.perf_counter() - t1
        st = solver.stats()
        log.debug("ipopt timings: %s", {k: v for k, v in st.items() if k.startswith("t_wall")})
        raw = str(st.get("return_status", "unknown"))
        Qs = np.asarray(sol["x"], dtype=float).reshape(n, 7)
        return BackendResult(Qs, _IPOPT_OUTCOME.get(raw, "numerical_failure"), raw, int(st.get("iter_count", 0)),
                             dt, build, expressed, float(sol["f"]))


class DrakeBackend:
    """Drake ``MathematicalProgram``.

    * pose families: Drake's ``PositionConstraint`` (a box of half-width tol/√3, inside the report's
      ball) and ``OrientationConstraint`` (bound 0.98 tol, like the CasADi bounds), one per knot;
    * linear families (velocity, acceleration, hold still): ``LinearConstraint`` s read off the shared
      family rows (their exact Jacobian); joint positions: bounding boxes;
    * singularity, torque and the clearances: the shared family rows evaluated by CasADi with exact
      Jacobians, one sparse Drake constraint per knot. Drake's ``MinimumDistanceLowerBoundConstraint`` is
      NOT used: the table and the scene's objects are not collision geometry of this plant (it holds the
      arm only), so the clearance families are the same sphere-model rows the CasADi back-end uses, which
      keeps both back-ends' verdicts comparable. Every report says so per family
      (``report.meta["formulation"]``, :data:`FORMULATION`);
    * cost: Drake's ``PositionCost`` / ``OrientationCost`` on the free knots plus quadratic smoothness.

    Options: ``solver`` (``"snopt"`` default, ``"ipopt"``), ``max_iter`` (SNOPT major iterations, 100),
    ``optimality_tol`` (1e-3).
    """

    name = "drake"
    NATIVE = ("joint_position", "joint_velocity", "joint_acceleration", "hold_still", "keyframe_position",
              "keyframe_orientation", "path_position", "path_orientation")

    def solve(self, families: list[Family], sp, plan, Q0: np.ndarray, options: dict,
              masks: dict | None = None) -> BackendResult:
        import casadi as ca
        from pydrake.math import RotationMatrix
        from pydrake.multibody.inverse_kinematics import (OrientationConstraint, OrientationCost,
                                                          PositionConstraint, PositionCost)
        from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

        t0 = time.perf_counter()
        n = plan.n
        pp = _drake_plant()
        plant = pp.plant
        ctx = plant.CreateDefaultContext()
        W, E = plant.world_frame(), pp.tcp_frame
        nq_plant = plant.num_positions()
        arm = pp.arm_q_indices
        prog = MathematicalProgram()
        q = prog.NewContinuousVariables(n, 7, "q")
        expressed = {f.name: f.name in self.NATIVE for f in families}
        # per-knot families: build only knots with an active row (as in the CasADi back-end)
        masks = dict(masks or {})
        others = [i for i in range(nq_plant) if i not in set(int(a) for a in arm)]
        fingers = prog.NewContinuousVariables(n, len(others), "finger") if others else None
        opening = pp.handles.description.finger_opening

        def full(k):
            """Plant-ordered decision variables of knot k (fingers fixed at the model's opening)."""
            v = np.empty(nq_plant, dtype=object)
            v[np.asarray(arm, int)] = q[k]
            if others:
                v[others] = fingers[k]
            return v

        fam = {f.name: f for f in families}
        # joint bounds
        rows = fam["joint_position"].evaluate(ca.DM(Q0.T), sp)
        lo, hi = rows.lb.reshape(n, 7), rows.ub.reshape(n, 7)
        for k in range(n):
            prog.AddBoundingBoxConstraint(lo[k], hi[k], q[k])
            if others:
                prog.AddBoundingBoxConstraint(np.full(len(others), opening), np.full(len(others), opening),
                                              fingers[k])
        # linear families: A x + b from the shared rows
        xs = ca.MX.sym("x", 7 * n)
        Qs = ca.reshape(xs, 7, n)
        xflat = q.reshape(-1)  # row-major (knot, joint) == column-major of (7, n)
        for name in ("joint_velocity", "joint_acceleration", "hold_still"):
            if name not in fam:
                continue
            r = fam[name].evaluate(Qs, sp)
            if r.lb.size == 0:
                continue
            F = ca.Function("lin", [xs], [r.g, ca.jacobian(r.g, xs)])
            b, A = F(np.zeros(7 * n))
            A = np.asarray(ca.DM(A).full())
            b = np.asarray(b).ravel()
            for i in range(A.shape[0]):
                nz = np.flatnonzero(A[i])
                prog.AddLinearConstraint(A[i, nz][None, :], [r.lb[i] - b[i]], [r.ub[i] - b[i]], xflat[nz])
        # pose families with Drake's kinematic constraints on a plant holding only the arm
        for name in ("keyframe_position", "path_position"):
            f = fam.get(name)
            if f is None:
                continue
            h = f.tol / np.sqrt(3.0)
            for j, k in enumerate(f.knots):
                p_ref = f.p_ref[:, j]
                c = PositionConstraint(plant, W, p_ref - h, p_ref + h, E, np.zeros(3), ctx)
                prog.AddConstraint(c, full(k))
        for name in ("keyframe_orientation", "path_orientation"):
            f = fam.get(name)
            if f is None:
                continue
            for j, k in enumerate(f.knots):
                R_ref = RotationMatrix(f.R_ref[:, 3 * j:3 * j + 3])
                c = OrientationConstraint(plant, W, R_ref, E, RotationMatrix(), 0.98 * f.tol, ctx)
                prog.AddConstraint(c, full(k))
        # the other families (singularity, torque, clearances): the shared rows, evaluated by CasADi with
        # their exact Jacobian, wrapped as one Drake constraint per family
        masks = masks or {}
        for f in families:
            if f.name in self.NATIVE:
                continue
            mask = masks.get(f.name)
            r = f.evaluate(Qs, sp)
            idx = np.arange(r.lb.size) if mask is None else np.flatnonzero(mask)
            if idx.size == 0:
                expressed[f.name] = True
                continue
            # rows of these families depend on their own knot only: one sparse constraint per knot
            G_all = ca.Function(f"g_{f.name}", [xs], [r.g[list(idx)]])
            qk = ca.MX.sym("qk", 7)
            for k in np.unique(r.knot[idx]):
                sel = np.flatnonzero(r.knot[idx] == k)
                x_k = ca.vertcat(ca.MX.zeros(7 * int(k)), qk, ca.MX.zeros(7 * (n - int(k) - 1)))
                g_k = G_all(x_k)[list(sel)]
                G = ca.Function(f"g_{f.name}_{k}", [qk], [g_k, ca.jacobian(g_k, qk)]).expand()
                prog.AddConstraint(_autodiff_wrap(G), np.maximum(r.lb[idx][sel], -1e20),
                                   np.minimum(r.ub[idx][sel], 1e20), q[int(k)], description=f"{f.name}[{k}]")
            expressed[f.name] = True
        for k in plan.free:
            X = plan.X_ref[k]
            prog.AddCost(PositionCost(plant, W, X[:3, 3], E, np.zeros(3), 200.0 * np.eye(3), ctx), full(k))
            prog.AddCost(OrientationCost(plant, W, RotationMatrix(X[:3, :3]), E, RotationMatrix(), 2.0, ctx), full(k))
        dt = np.diff(plan.t)
        for k in range(n - 1):
            w = 1.0 / (dt[k] * max(plan.t[-1], 1e-9))
            d = q[k + 1] - q[k]
            prog.AddQuadraticCost(w * d.dot(d), is_convex=True)
        prog.AddQuadraticCost(0.01 / n * ((q - plan.q_demo) ** 2).sum(), is_convex=True)
        prog.SetInitialGuess(q, Q0)
        if others:
            prog.SetInitialGuess(fingers, np.full((n, len(others)), opening))
        which = str(options.get("solver", "snopt")).lower()
        solver = SnoptSolver() if which == "snopt" and SnoptSolver().available() else IpoptSolver()
        so = SolverOptions()
        if solver.solver_id() == SnoptSolver.id():
            so.SetOption(solver.solver_id(), "Major iterations limit", int(options.get("max_iter", 100)))
            so.SetOption(solver.solver_id(), "Major feasibility tolerance", 1e-7)
            so.SetOption(solver.solver_id(), "Major optimality tolerance", float(options.get("optimality_tol", 1e-3)))
        else:
            so.SetOption(solver.solver_id(), "max_iter", int(options.get("max_iter", 300)))
            so.SetOption(solver.solver_id(), "print_level", 0)
        build = time.perf_counter() - t0
        t1 = time.perf_counter()
        res = solver.Solve(prog, None, so)
        dts = time.perf_counter() - t1
        Qs = res.GetSolution(q)
        info = res.get_solution_result()
        raw = f"{solver.solver_id().name()}: {info.name}"
        outcome = {"kSolutionFound": "solved", "kInfeasibleConstraints": "infeasible",
                   "kIterationLimit": "iteration_limit"}.get(info.name, "numerical_failure")
        return BackendResult(np.asarray(Qs, float), outcome, raw, -1, dts, build, expressed,
                             float(res.get_optimal_cost()))


def _autodiff_wrap(G):
    """A Drake constraint evaluator from a CasADi function ``x -> (g, dg/dx)``."""
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    def evaluate(x):
        if x.dtype == float:
            return np.asarray(G(x)[0], dtype=float).ravel()
        xv = ExtractValue(x).ravel()
        g, J = G(xv)
        return InitializeAutoDiff(np.asarray(g, dtype=float).ravel(), np.asarray(J.full()) @ ExtractGradient(x)).ravel()

    return evaluate


_PLANT = None


def _drake_plant():
    global _PLANT
    if _PLANT is None:
        from tbbf_planner.robot import build_panda_plant

        _PLANT = build_panda_plant()
    return _PLANT


def get_backend(name: str):
    from tbbf_planner.errors import ValidationError

    if name == "casadi":
        return CasadiBackend()
    if name == "drake":
        return DrakeBackend()
    raise ValidationError(f"got {name!r}", field="backend.name", expected="'casadi' or 'drake'")
