"""The Drake back-end: the transfer NLP as a Drake ``MathematicalProgram``, solved by SNOPT (or IPOPT).

Loaded by :func:`tbbf_planner.transfer.backends.get_backend` only when the Drake back-end is asked for
(it imports pydrake).
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import (OrientationConstraint, OrientationCost, PositionConstraint,
                                                  PositionCost)
from pydrake.solvers import (CommonSolverOption, IpoptSolver, MathematicalProgram, SnoptSolver,
                             SolverOptions)

from tbbf_planner.robot import PandaPlant, build_panda_plant
from tbbf_planner.transfer.backends import MIN_SOLVER_TIME_S, BackendOutcome, BackendResult
from tbbf_planner.transfer.budget import Budget, drake_iteration_work, drake_work
from tbbf_planner.transfer.family import Family, NumericCache, evaluate_numeric
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import Plan

__all__ = ["DrakeBackend", "drake_plant"]

_OUTCOME = {"kSolutionFound": BackendOutcome.SOLVED, "kInfeasibleConstraints": BackendOutcome.INFEASIBLE,
            "kIterationLimit": BackendOutcome.ITERATION_LIMIT}


def _outcome(info) -> BackendOutcome:
    return _OUTCOME.get(info.name, BackendOutcome.NUMERICAL_FAILURE)


@functools.lru_cache(maxsize=1)
def drake_plant() -> PandaPlant:
    """The arm-only Panda plant the Drake back-end's kinematic constraints are built on (built once per
    process)."""
    return build_panda_plant()


@dataclass
class _Program:
    """A transfer NLP under construction: the program, its knot variables ``q (N, 7)`` and finger
    variables (fixed at the model's opening), and the plant the kinematic constraints use."""

    prog: Any
    q: Any
    fingers: Any
    others: list[int]
    arm: Any
    nq_plant: int
    opening: float
    plant: Any
    ctx: Any
    W: Any
    E: Any
    #: the evaluations of the CasADi rows' constraints so far (the solves' work, charged to the budget)
    evals: list = field(default_factory=lambda: [0])

    def full(self, k: int) -> np.ndarray:
        """Plant-ordered decision variables of knot k (fingers fixed at the model's opening)."""
        v = np.empty(self.nq_plant, dtype=object)
        v[np.asarray(self.arm, int)] = self.q[k]
        if self.others:
            v[self.others] = self.fingers[k]
        return v


class DrakeBackend:
    """Drake ``MathematicalProgram``.

    * pose families: Drake's ``PositionConstraint`` (a box of half-width tol/√3, inside the report's
      ball) and ``OrientationConstraint`` (bound 0.98 tol, like the CasADi bounds), one per knot;
    * linear families (velocity, acceleration, hold still, refined knots): ``LinearConstraint`` s read
      off the shared family rows (their exact Jacobian); joint positions: bounding boxes;
    * singularity, torque, retreat and the clearances: the shared family rows evaluated by CasADi with
      exact Jacobians, one sparse Drake constraint per knot. Drake's ``MinimumDistanceLowerBoundConstraint``
      is NOT used: the table and the scene's objects are not collision geometry of this plant (it holds
      the arm only), so the clearance families are the same sphere-model rows the CasADi back-end uses,
      which keeps both back-ends' verdicts comparable. Every report says so per family
      (``report.meta["formulation"]``, :attr:`Family.formulation`);
    * cost: Drake's ``PositionCost`` / ``OrientationCost`` on the free knots plus quadratic smoothness.

    Two phases (``two_phase``, default True), both Drake's own solves of this program: (1) feasibility,
    the program without its cost, from the IK warm start — each SQP step is then the least change that
    satisfies the linearised constraints, so the solver stays near the warm start and is feasible within a
    few major iterations; (2) the cost added, from the feasible point, with its own iteration budget
    (``optimality_iters``, 40); its point is kept unless it is less feasible than phase 1's. With the cost
    from the start, SNOPT's first quasi-Newton steps can leave the warm start's neighbourhood and take
    many major iterations to come back.

    Options: ``solver`` (``"snopt"`` default, ``"ipopt"``), ``max_iter`` (SNOPT major iterations of phase
    1, 100), ``optimality_iters`` (phase 2, 40), ``optimality_tol`` (1e-3), ``two_phase`` (True),
    ``snopt`` (a dict of further SNOPT options), ``print_file`` (SNOPT's print file).
    """

    name = "drake"
    #: the families with a Drake constraint of their own (the others: CasADi rows, one constraint per knot)
    NATIVE = ("joint_position", "joint_velocity", "joint_acceleration", "hold_still", "refined_knot", "keyframe_position",
              "keyframe_orientation", "path_position", "path_orientation")
    #: the linear families, passed as Drake ``LinearConstraint`` s
    LINEAR = ("joint_velocity", "joint_acceleration", "hold_still", "refined_knot")

    def solve(self, families: list[Family], sp: SymbolicPanda, plan: Plan, Q0: np.ndarray, options: dict,
              masks: dict[str, np.ndarray] | None = None, budget: Budget | None = None) -> BackendResult:
        """Solve; with a work ``budget`` (the transfer's, :mod:`~tbbf_planner.transfer.budget`), each
        phase's iteration limit is at most what is left of it (SNOPT's major iterations, IPOPT's
        iterations; their CPU-time limits: what is left of the budget's clock net) and the evaluations of
        the CasADi rows are charged to it (:func:`~tbbf_planner.transfer.budget.drake_work`); with a clock
        budget, each phase's time limit is what is left of it (SNOPT's ``Time limit``, CPU time; IPOPT's
        ``max_cpu_time``, and ``max_wall_time`` for a wall-clock budget)."""
        t0 = time.perf_counter()
        P = self._program(plan.n)
        expressed = {f.name: f.name in self.NATIVE for f in families}
        fam = {f.name: f for f in families}
        self._add_joint_bounds(P, fam["joint_position"], sp, Q0, plan.n)
        self._add_linear(P, fam, sp, plan.n)
        self._add_poses(P, fam)
        self._add_casadi_rows(P, families, sp, plan.n, masks or {}, expressed)
        P.prog.SetInitialGuess(P.q, Q0)
        if P.others:
            P.prog.SetInitialGuess(P.fingers, np.full((plan.n, len(P.others)), P.opening))
        self._budget, self._cut = budget, False
        solver, so = self._solver(options, budget, plan.n)
        build = time.perf_counter() - t0
        res = self._solve_phases(P, families, sp, plan, options, solver, so, build, expressed)
        if budget is not None:
            budget.charge("drake", drake_work(P.evals[0]))
            res.budget_limited = self._cut and res.outcome is BackendOutcome.ITERATION_LIMIT
        return res

    _budget: Budget | None = None
    _cut = False

    def _major_limit(self, cap: int, n: int) -> int:
        """SNOPT's major iterations: ``cap``, at most what is left of a work budget."""
        if self._budget is None:
            return cap
        it = self._budget.iterations(drake_iteration_work(n), 0.0, cap)
        self._cut = self._cut or it < cap
        return it

    @staticmethod
    def _program(n: int) -> _Program:
        pp = drake_plant()
        plant = pp.plant
        ctx = plant.CreateDefaultContext()
        nq_plant = plant.num_positions()
        arm = pp.arm_q_indices
        prog = MathematicalProgram()
        q = prog.NewContinuousVariables(n, 7, "q")
        others = [i for i in range(nq_plant) if i not in set(int(a) for a in arm)]
        fingers = prog.NewContinuousVariables(n, len(others), "finger") if others else None
        return _Program(prog, q, fingers, others, arm, nq_plant, pp.handles.description.finger_opening, plant, ctx,
                        plant.world_frame(), pp.tcp_frame)

    @staticmethod
    def _add_joint_bounds(P: _Program, f: Family, sp: SymbolicPanda, Q0: np.ndarray, n: int) -> None:
        """The joint limits as bounding boxes (and the fingers fixed at the model's opening)."""
        rows = f.evaluate(ca.DM(Q0.T), sp)
        lo, hi = rows.lb.reshape(n, 7), rows.ub.reshape(n, 7)
        for k in range(n):
            P.prog.AddBoundingBoxConstraint(lo[k], hi[k], P.q[k])
            if P.others:
                P.prog.AddBoundingBoxConstraint(np.full(len(P.others), P.opening), np.full(len(P.others), P.opening),
                                                P.fingers[k])

    def _add_linear(self, P: _Program, fam: dict[str, Family], sp: SymbolicPanda, n: int) -> None:
        """The linear families as ``A x + b`` rows read off the shared rows."""
        xs = ca.MX.sym("x", 7 * n)
        Qs = ca.reshape(xs, 7, n)
        xflat = P.q.reshape(-1)  # row-major (knot, joint) == column-major of (7, n)
        for name in self.LINEAR:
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
                P.prog.AddLinearConstraint(A[i, nz][None, :], [r.lb[i] - b[i]], [r.ub[i] - b[i]], xflat[nz])

    @staticmethod
    def _add_poses(P: _Program, fam: dict[str, Family]) -> None:
        """The pose families with Drake's kinematic constraints on a plant holding only the arm."""
        for name in ("keyframe_position", "path_position"):
            f = fam.get(name)
            if f is None:
                continue
            h = f.tol / np.sqrt(3.0)
            for j, k in enumerate(f.knots):
                p_ref = f.p_ref[:, j]
                c = PositionConstraint(P.plant, P.W, p_ref - h, p_ref + h, P.E, np.zeros(3), P.ctx)
                P.prog.AddConstraint(c, P.full(k))
        for name in ("keyframe_orientation", "path_orientation"):
            f = fam.get(name)
            if f is None:
                continue
            for j, k in enumerate(f.knots):
                R_ref = RotationMatrix(f.R_ref[:, 3 * j:3 * j + 3])
                c = OrientationConstraint(P.plant, P.W, R_ref, P.E, RotationMatrix(), 0.98 * f.tol, P.ctx)
                P.prog.AddConstraint(c, P.full(k))

    def _add_casadi_rows(self, P: _Program, families: list[Family], sp: SymbolicPanda, n: int,
                         masks: dict[str, np.ndarray], expressed: dict[str, bool]) -> None:
        """The other families (singularity, torque, clearances, retreat): the shared rows, one Drake
        constraint per knot with the exact Jacobian. The family is evaluated once on symbols standing for
        every knot's kinematic vectors (:meth:`SymbolicPanda.bind`); the rows of knot k, composed with the
        per-knot kinematics of ONE configuration, make that knot's CasADi function (linear in the number
        of knots). A family with ``row_mask == "rows"`` computes its masked rows only."""
        qk = ca.SX.sym("qk", 7)
        yk = [sp.knot_chain(qk), sp.knot_torque(qk), sp.knot_manip(qk)]
        Ysym = [ca.SX.sym("y_chain", sp.ny_chain, n), ca.SX.sym("y_torque", sp.ny_torque, n), ca.SX.sym("y_manip", 1, n)]
        Qsym = ca.SX.sym("q", 7, n)
        for f in families:
            if f.name in self.NATIVE:
                continue
            mask = masks.get(f.name)
            sp.bind(Qsym, Ysym[0], Ysym[1], range(n), Ysym[2], range(n))
            try:
                if mask is not None and f.row_mask == "rows":
                    r, mask = f.evaluate(Qsym, sp, active=mask), None
                else:
                    r = f.evaluate(Qsym, sp)
            finally:
                sp.unbind()
            idx = np.arange(r.lb.size) if mask is None else np.flatnonzero(mask)
            expressed[f.name] = True
            if idx.size == 0:
                continue
            for k in np.unique(r.knot[idx]):
                sel = idx[r.knot[idx] == k]
                g_y = r.g[list(sel)]
                rows_k = ca.Function("rows", [Y[:, int(k)] for Y in Ysym], [g_y])
                g_k = rows_k(*yk)
                G = ca.Function(f"g_{f.name}_{k}", [qk], [g_k, ca.jacobian(g_k, qk)])
                P.prog.AddConstraint(_autodiff_wrap(G, P.evals), np.maximum(r.lb[sel], -1e20),
                                     np.minimum(r.ub[sel], 1e20),
                                     P.q[int(k)], description=f"{f.name}[{k}]")

    @staticmethod
    def _add_costs(P: _Program, plan: Plan, cs: float) -> list:
        """The shape-keeping cost: Drake's position / orientation costs on the free knots, joint
        smoothness and a weak pull to the demonstrated posture (scaled by ``cs``)."""
        prog, q, n = P.prog, P.q, plan.n
        out = []
        for k in plan.free:
            X = plan.X_ref[k]
            out.append(prog.AddCost(PositionCost(P.plant, P.W, X[:3, 3], P.E, np.zeros(3), cs * 100.0 * np.eye(3),
                                                 P.ctx), P.full(k)))
            out.append(prog.AddCost(OrientationCost(P.plant, P.W, RotationMatrix(X[:3, :3]), P.E, RotationMatrix(),
                                                    cs * 2.0, P.ctx), P.full(k)))
        dt = np.diff(plan.t)
        with np.errstate(invalid="ignore"):  # numpy on arrays of symbolic variables
            for k in range(n - 1):
                w = cs / (dt[k] * max(plan.t[-1], 1e-9))
                d = q[k + 1] - q[k]
                out.append(prog.AddQuadraticCost(w * d.dot(d), is_convex=True))
            out.append(prog.AddQuadraticCost(cs * 0.01 / n * ((q - plan.q_demo) ** 2).sum(), is_convex=True))
        return out

    def _solver(self, options: dict, budget: Budget | None = None, n: int = 0):
        """``(solver, SolverOptions)``: SNOPT where available and asked for, else IPOPT; what is left of
        ``budget`` bounds each solve (of ``n`` knots)."""
        work = budget is not None and budget.clock == "work"
        left = None if budget is None else max(budget.net_left() if work else budget.left(), MIN_SOLVER_TIME_S)
        which = str(options.get("solver", "snopt")).lower()
        solver = SnoptSolver() if which == "snopt" and SnoptSolver().available() else IpoptSolver()
        so = SolverOptions()
        if solver.solver_id() == SnoptSolver.id():
            so.SetOption(solver.solver_id(), "Major iterations limit",
                         self._major_limit(int(options.get("max_iter", 100)), n))
            so.SetOption(solver.solver_id(), "Major feasibility tolerance", 1e-7)
            so.SetOption(solver.solver_id(), "Major optimality tolerance", float(options.get("optimality_tol", 1e-3)))
            if options.get("print_file"):
                so.SetOption(CommonSolverOption.kPrintFileName, str(options["print_file"]))
            for k, v in dict(options.get("snopt", {}) or {}).items():
                so.SetOption(solver.solver_id(), str(k), v)
            if left is not None:
                so.SetOption(solver.solver_id(), "Time limit", left)
        else:
            so.SetOption(solver.solver_id(), "max_iter", self._major_limit(int(options.get("max_iter", 300)), n))
            so.SetOption(solver.solver_id(), "print_level", 0)
            if left is not None:
                so.SetOption(solver.solver_id(), "max_cpu_time", left)
                if budget.clock == "wall":
                    so.SetOption(solver.solver_id(), "max_wall_time", left)
        return solver, so

    def _solve_phases(self, P: _Program, families: list[Family], sp: SymbolicPanda, plan: Plan, options: dict,
                      solver, so, build: float, expressed: dict[str, bool]) -> BackendResult:
        """Solve the program: in one go (``two_phase`` off) or feasibility first, then the cost."""
        prog, q = P.prog, P.q
        cs = float(options.get("cost_scale", 1.0))
        t1 = time.perf_counter()
        sid = solver.solver_id().name()
        if not options.get("two_phase", True):
            self._add_costs(P, plan, cs)
            res = solver.Solve(prog, None, so)
            info = res.get_solution_result()
            return BackendResult(np.asarray(res.GetSolution(q), float), _outcome(info), f"{sid}: {info.name}", -1,
                                 time.perf_counter() - t1, build, expressed, float(res.get_optimal_cost()))
        # phase 1, feasibility: no cost, so each step is the least change of the iterate that satisfies the
        # linearised constraints — from the IK warm start the solver stays near it
        res1 = solver.Solve(prog, None, so)
        info1 = res1.get_solution_result()
        Q1 = np.asarray(res1.GetSolution(q), float)
        if info1.name != "kSolutionFound":  # no feasible point: the cost cannot help; the report says why
            return BackendResult(Q1, _outcome(info1), f"{sid}: feasibility {info1.name}",
                                 -1, time.perf_counter() - t1, build, expressed, float("nan"))
        # phase 2, the shape-keeping cost from the feasible point (its own, smaller iteration budget: a
        # quasi-Newton method improves this ill-conditioned cost slowly; what it reaches is kept if it
        # stays feasible, otherwise the feasible point is)
        self._add_costs(P, plan, cs)
        if solver.solver_id() == SnoptSolver.id():
            so.SetOption(solver.solver_id(), "Major iterations limit",
                         self._major_limit(int(options.get("optimality_iters", 40)), plan.n))
        prog.SetInitialGuess(q, Q1)
        if P.others:
            prog.SetInitialGuess(P.fingers, res1.GetSolution(P.fingers))
        res2 = solver.Solve(prog, None, so)
        info2 = res2.get_solution_result()
        Q2 = np.asarray(res2.GetSolution(q), float)
        dts = time.perf_counter() - t1
        v1, v2 = _worst_scaled_violation(families, sp, Q1), _worst_scaled_violation(families, sp, Q2)
        # the optimised point unless it is worse than the feasible one (the report decides the verdict)
        use2 = v2 <= max(v1, 1.0)
        res, info, Qs = (res2, info2, Q2) if use2 else (res1, info1, Q1)
        raw = f"{sid}: feasibility {info1.name}, optimality {info2.name}" + ("" if use2 else " (feasibility point kept)")
        outcome = _outcome(info)
        if not use2 and info1.name == "kSolutionFound":
            outcome = BackendOutcome.SOLVED
        cost = float(res2.get_optimal_cost()) / cs if use2 else float("nan")
        return BackendResult(Qs, outcome, raw, -1, dts, build, expressed, cost)


def _worst_scaled_violation(families: list[Family], sp: SymbolicPanda, Q: np.ndarray) -> float:
    """Largest violation over all families, in units of each family's report tolerance (<= 1: satisfied)."""
    worst = 0.0
    cache = NumericCache()
    for f in families:
        g, rows = evaluate_numeric(f, Q, sp, cache)
        if g.size:
            v, _ = f.measure(g, rows.lb, rows.ub)
            worst = max(worst, float(v.max()) / f.report_tol)
    return worst


def _autodiff_wrap(G, evals: list):
    """A Drake constraint evaluator from a CasADi function ``x -> (g, dg/dx)``, counting its evaluations in
    ``evals[0]``."""

    def evaluate(x):
        evals[0] += 1
        if x.dtype == float:
            return np.asarray(G(x)[0], dtype=float).ravel()
        xv = ExtractValue(x).ravel()
        g, J = G(xv)
        return InitializeAutoDiff(np.asarray(g, dtype=float).ravel(), np.asarray(J.full()) @ ExtractGradient(x)).ravel()

    return evaluate
