"""Optimisation back-ends behind one interface: :class:`CasadiBackend` (IPOPT, exact first and second
derivatives through CasADi's algorithmic differentiation) and the Drake back-end
(:class:`tbbf_planner.transfer.drake_backend.DrakeBackend`: Drake ``MathematicalProgram``, SNOPT or IPOPT).

A back-end gets the families (the same objects the report evaluates), the warm start and the solver's
row ``masks`` (family name -> bool over the family's full rows; see :attr:`Family.row_mask`) and returns
a :class:`BackendResult`; ``expressed`` says, per family, whether the back-end optimised it (a family it
cannot express is still checked by the report, which says so). How each back-end expresses a family is
the family's :attr:`~tbbf_planner.transfer.family.Family.formulation`.
"""

from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.budget import Budget, ipopt_build_work, ipopt_iteration_work, ipopt_work
from tbbf_planner.transfer.constraints import objective
from tbbf_planner.transfer.duals import Duals, KeyedDuals, from_solver, to_solver
from tbbf_planner.transfer.family import INF, Family
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import Plan

__all__ = ["Backend", "BackendOutcome", "BackendResult", "CasadiBackend", "get_backend"]

log = logging.getLogger(__name__)


class BackendOutcome(enum.StrEnum):
    """How a back-end's solve ended, in the transfer's words (the back-end's own in ``raw_status``)."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    ITERATION_LIMIT = "iteration_limit"
    NUMERICAL_FAILURE = "numerical_failure"


@dataclass
class BackendResult:
    """``Q (N, 7)`` rad the solver ended at; ``outcome`` how it ended, ``raw_status`` in its own words."""

    Q: np.ndarray
    outcome: BackendOutcome
    raw_status: str
    iterations: int
    solve_time: float
    build_time: float
    expressed: dict[str, bool] = field(default_factory=dict)
    cost: float = float("nan")
    #: the multipliers at ``Q`` (IPOPT's; ``None`` from a back-end that does not return them)
    duals: Duals | None = None
    #: the same keyed by what each row constrains, for a solve of another plan (set by the active set,
    #: :func:`~tbbf_planner.transfer.active_set.solve_active_set`, where multipliers are carried)
    keyed_duals: KeyedDuals | None = None
    #: the solve stopped at an iteration limit the transfer's budget set below the options' own
    budget_limited: bool = False


class Backend(Protocol):
    """What the transfer asks of a back-end."""

    name: str

    def solve(self, families: list[Family], sp: SymbolicPanda, plan: Plan, Q0: np.ndarray, options: dict,
              masks: dict[str, np.ndarray] | None = None, budget: Budget | None = None) -> BackendResult: ...


#: IPOPT's options for a start from a previous solve's multipliers (:attr:`BackendResult.duals`): the
#: primal point, its slacks and the bound multipliers pushed off the bounds by 1e-6 (IPOPT's warm start
#: reads ``bound_push`` / ``bound_frac`` where these are not set, 1e-8 here), so that the barrier starts
#: near the complementarity the previous solve ended at
WARM_DUALS_IPOPT = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6, "warm_start_bound_frac": 1e-6,
                    "warm_start_slack_bound_push": 1e-6, "warm_start_slack_bound_frac": 1e-6,
                    "warm_start_mult_bound_push": 1e-6}

#: s, the least time a solver is given on a clock budget (a budget spent to the last few milliseconds still
#: gets one short solve, so that a result exists; a work budget gives at least
#: :data:`~tbbf_planner.transfer.budget.MIN_SOLVER_ITERS` iterations)
MIN_SOLVER_TIME_S = 0.1

_IPOPT_OUTCOME = {
    "Solve_Succeeded": BackendOutcome.SOLVED, "Solved_To_Acceptable_Level": BackendOutcome.SOLVED,
    "Infeasible_Problem_Detected": BackendOutcome.INFEASIBLE,
    "Maximum_Iterations_Exceeded": BackendOutcome.ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": BackendOutcome.ITERATION_LIMIT,
    "Maximum_WallTime_Exceeded": BackendOutcome.ITERATION_LIMIT,
    "Restoration_Failed": BackendOutcome.INFEASIBLE,
    "Search_Direction_Becomes_Too_Small": BackendOutcome.NUMERICAL_FAILURE,
}


def family_rows(families: list[Family], Q, sp: SymbolicPanda, masks: dict[str, np.ndarray],
                ids: list | None = None):
    """``(lbx, ubx, g list, lbg list, ubg list, expressed, linear list)`` of the families evaluated on
    ``Q`` with the solver's row ``masks``; ``linear[i]``: block ``i`` of rows is linear in ``Q`` (a joint
    family). ``joint_position`` gives the variable bounds. With a list ``ids``, ``(family name, indices
    of the family's full rows)`` is appended to it per block of rows (which full row each solver row is:
    the multipliers' map, :mod:`tbbf_planner.transfer.duals`)."""
    n = Q.shape[1]
    lbx, ubx = np.full(7 * n, -INF), np.full(7 * n, INF)
    gs, lbg, ubg, lin = [], [], [], []
    expressed = {}
    for f in families:
        mask = masks.get(f.name)
        if mask is not None and f.row_mask == "knots":
            per = mask.reshape(f.n, -1)
            rows = f.evaluate(Q, sp, active=per.any(axis=1))
            full = np.flatnonzero(mask)
            mask = per[per.any(axis=1)].ravel()
        elif mask is not None and f.row_mask == "rows":
            # the family computes its active rows only (its expression graph holds no others)
            rows = f.evaluate(Q, sp, active=mask)
            full = np.flatnonzero(mask)
            mask = None
        else:
            rows = f.evaluate(Q, sp)
            full = np.flatnonzero(mask) if mask is not None else None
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
            lin.append(bool(f.linear))
            if ids is not None:
                ids.append((f.name, full))  # the full rows' mask selected these
            continue
        if ids is not None:
            ids.append((f.name, np.arange(rows.lb.size) if full is None else full))
        gs.append(rows.g)
        lbg.append(rows.lb)
        ubg.append(rows.ub)
        lin.append(bool(f.linear))
    return lbx, ubx, gs, lbg, ubg, expressed, lin


def _dyn_knots(families: list[Family], n: int, masks: dict[str, np.ndarray], name: str) -> np.ndarray:
    """Knots whose ``name`` ("singularity" / "torque") rows reach the solver."""
    used = np.zeros(n, bool)
    for f in families:
        if f.name != name:
            continue
        mask = masks.get(f.name)
        used |= np.ones(n, bool) if mask is None else mask.reshape(n, -1).any(axis=1)
    return np.flatnonzero(used)


def _knot_blocks(n: int, knots, ny: int, Jk):
    """``(ny K, 7n)`` with the ``ny x 7`` blocks ``Jk (ny, 7K)`` at (row block j, column block knot j)."""
    K = len(knots)
    if K == n:  # every knot: block diagonal (built in C++, 40x faster than from triplets)
        return ca.MX(ca.diagcat(*([ca.Sparsity.dense(ny, 7)] * n)), ca.vec(Jk))
    jb, j, i = np.meshgrid(np.arange(K), np.arange(7), np.arange(ny), indexing="ij")
    r_ = (ny * jb + i).ravel()
    c_ = (7 * np.asarray(knots, int)[jb] + j).ravel()
    return ca.MX(ca.Sparsity.triplet(ny * K, 7 * n, r_.tolist(), c_.tolist()), ca.vec(Jk))


def _block_diag(n: int, knots, Hk):
    """``(7n, 7n)`` with the 7 x 7 blocks ``Hk (7, 7K)`` at ``knots``."""
    if len(knots) == n:
        return ca.MX(ca.diagcat(*([ca.Sparsity.dense(7, 7)] * n)), ca.vec(Hk))
    kk, j, i = np.meshgrid(np.asarray(list(knots), int), np.arange(7), np.arange(7), indexing="ij")
    r_, c_ = (7 * kk + i).ravel(), (7 * kk + j).ravel()
    return ca.MX(ca.Sparsity.triplet(7 * n, 7 * n, r_.tolist(), c_.tolist()), ca.vec(Hk))


@dataclass(frozen=True)
class _Lifted:
    """The symbols and expressions of the lifted NLP (:meth:`CasadiBackend.build_lifted`): the variables
    ``X (7n)`` (``Q`` reshaped), the lifted symbols ``yc, yt, ym`` and the per-knot kinematics ``Y`` they
    stand for, the knots with torque / singularity rows, the cost ``J``, the rows ``g`` (the ``n_lin``
    rows linear in Q first) and ``g_nl`` (the others)."""

    n: int
    X: Any
    Q: Any
    yc: Any
    yt: Any
    ym: Any
    Y: list
    kt: np.ndarray
    km: np.ndarray
    J: Any
    g: Any
    g_nl: Any
    n_lin: int

    @property
    def ys(self) -> list:
        return [self.yc, self.yt, self.ym]


def _pair_pattern(rr: np.ndarray, cc: np.ndarray, nyc: int):
    """The entries of the lifted Hessian's ``B = d²L/dY_chain²`` (its triplets ``rr, cc``) outside the
    (p, R) block and the per-sphere 3 x 3 blocks: rows coupling two sphere centres, or a centre and the
    hand's pose (the self-clearance's pairs; the held object's spheres move with the hand). ``(pattern
    (nyc x nyc, one knot's, the union over knots), knots holding such entries, rows of y_chain they
    read)``, or ``None`` where there are none.

    Raises:
        RuntimeError: an entry couples two knots (no family's row does; the per-knot assembly assumes it).
    """
    if np.any(rr // nyc != cc // nyc):
        raise RuntimeError("a family's rows are not of the per-knot form the lifted Hessian assumes")
    rl, cl = rr % nyc, cc % nyc
    chain = (rl < 12) & (cl < 12)
    sphere = (rl >= 12) & (cl >= 12) & ((rl - 12) // 3 == (cl - 12) // 3)
    extra = ~(chain | sphere)
    if not extra.any():
        return None
    used = np.unique(np.r_[rl[extra], cl[extra]])
    ij = sorted({(int(a), int(b)) for a, b in zip(rl[extra], cl[extra])})
    pattern = ca.Sparsity.triplet(nyc, nyc, [a for a, _ in ij], [b for _, b in ij])
    return pattern, np.unique(cc[extra] // nyc), used


def _pair_kernel(pattern, used: np.ndarray):
    """``(J (len(used), 7), B_nz) -> Jᵀ B J (7, 7)``: one knot's pair term of the lifted Hessian, ``B``
    on ``pattern`` restricted to the rows and columns ``used`` of y_chain, ``J`` their rows of dy/dq."""
    rows, cols = pattern.get_triplet()
    loc = {int(r): i for i, r in enumerate(used)}
    m = len(used)
    sub = ca.Sparsity.triplet(m, m, [loc[int(r)] for r in rows], [loc[int(c)] for c in cols])
    Jk = ca.SX.sym("J", m, 7)
    bnz = ca.SX.sym("B", pattern.nnz())
    # the nonzeros of pattern and of sub come in the same (column-major) order: sub keeps pattern's order
    Bk = ca.SX(sub, bnz)
    return ca.Function("knot_pair_hess", [Jk, bnz], [ca.densify(ca.mtimes([Jk.T, Bk, Jk]))], ["J", "B_nz"], ["H"])


class CasadiBackend:
    """IPOPT through CasADi, exact first and second derivatives.

    Default formulation ``"lifted"`` (:meth:`build_lifted`): the families are evaluated on symbols for the
    per-knot kinematic vectors, the NLP substitutes ONE per-knot CasADi function mapped over the knots,
    and the constraint Jacobian and the Hessian of the Lagrangian are assembled knot by knot from mapped
    per-knot kernels (exact; equal to CasADi's own AD of the same NLP to rounding, see the tests) —
    several times cheaper per Hessian than AD through the whole graph, which IPOPT spends most of its
    time in. ``formulation: "plain"`` (or ``symbolic: "SX"``) builds the NLP the direct way, with CasADi's
    own derivatives.

    Options: ``max_iter`` (300), ``tol`` (1e-4: IPOPT's optimality tolerance on the scaled NLP error; the
    constraints are held to ``constr_viol_tol``, 1e-7, whatever it is, and the cost only keeps the
    demonstration's shape), ``print_level`` (0), ``max_cpu_time`` s (20), ``hessian`` (``"exact"`` or
    ``"limited-memory"``), ``formulation`` (``"lifted"`` / ``"plain"``), ``custom_jacobian`` (True),
    ``ipopt`` (a dict of further IPOPT options). ``solver: "fatrop"`` solves the same NLP written in
    stages with Fatrop instead (:mod:`tbbf_planner.transfer.fatrop_backend`; ``fatrop``: further Fatrop
    options; the IPOPT-only options are not read there)."""

    name = "casadi"

    def solve(self, families: list[Family], sp: SymbolicPanda, plan: Plan, Q0: np.ndarray, options: dict,
              masks: dict[str, np.ndarray] | None = None, budget: Budget | None = None,
              duals: Duals | None = None) -> BackendResult:
        """Solve; with a work ``budget`` (the transfer's, :mod:`~tbbf_planner.transfer.budget`), IPOPT's
        ``max_iter`` is at most what is left of it after the build (and ``max_cpu_time``, read as ws, bounds
        the solve's work too; IPOPT's own CPU-time limit is what is left of the budget's clock net), and
        the solve's work is charged to it; with a clock budget, IPOPT's ``max_cpu_time`` (and, for a
        wall-clock budget, ``max_wall_time``) is at most what is left of it. With ``duals`` (a previous
        solve's multipliers over the families' full rows, :mod:`~tbbf_planner.transfer.duals`), IPOPT starts from them as well
        as from ``Q0``, with the warm start's pushes off the bounds small (:data:`WARM_DUALS_IPOPT`;
        an ``ipopt`` mapping in ``options`` overrides them). IPOPT's results carry their multipliers
        (:attr:`BackendResult.duals`); Fatrop's do not, and take no ``duals``."""
        self._budget = budget
        self._duals = duals
        self._cut = False
        if options.get("solver", "ipopt") == "fatrop":
            from tbbf_planner.transfer.fatrop_backend import solve_fatrop  # the staged NLP: only for Fatrop

            return solve_fatrop(families, sp, plan, Q0, options, masks, budget)
        if str(options.get("formulation", "lifted")) == "plain" or options.get("symbolic", "MX") == "SX":
            res = self._solve_plain(families, sp, plan, Q0, options, masks)
        else:
            res = self._solve_lifted(families, sp, plan, Q0, options, masks)
        if budget is not None:
            budget.charge("ipopt", ipopt_work(*self._size, res.iterations))
            res.budget_limited = self._cut and res.outcome is BackendOutcome.ITERATION_LIMIT
        return res

    _budget: Budget | None = None
    _duals: Duals | None = None
    _cut = False
    _size = (0, 0)

    def _ipopt_opts(self, options, n_knots: int, n_rows: int) -> dict:
        """IPOPT's options for an NLP of ``n_knots`` knots and ``n_rows`` constraint rows, within the budget."""
        extra = {f"ipopt.{k}": v for k, v in dict(options.get("ipopt", {}) or {}).items()}
        warm = {f"ipopt.{k}": v for k, v in WARM_DUALS_IPOPT.items()} if self._duals is not None else {}
        out = {**self._ipopt_base(options), **warm, **extra}
        self._size = (int(n_knots), int(n_rows))
        b = self._budget
        if b is not None and b.clock == "work":
            cap = int(out["ipopt.max_iter"])
            it = b.iterations(ipopt_iteration_work(n_knots, n_rows), ipopt_build_work(n_knots, n_rows), cap,
                              float(options.get("max_cpu_time", 20.0)))
            out["ipopt.max_iter"], self._cut = it, it < cap
            net = max(b.net_left(), MIN_SOLVER_TIME_S)
            out["ipopt.max_cpu_time"] = min(float(extra.get("ipopt.max_cpu_time", net)), net)
        elif b is not None:
            left = max(b.left(), MIN_SOLVER_TIME_S)
            out["ipopt.max_cpu_time"] = min(float(out["ipopt.max_cpu_time"]), left)
            if b.clock == "wall":
                out["ipopt.max_wall_time"] = min(float(out.get("ipopt.max_wall_time", left)), left)
        return out

    @staticmethod
    def _ipopt_base(options) -> dict:
        return {"ipopt.print_level": int(options.get("print_level", 0)), "print_time": False,
                "ipopt.sb": "yes", "ipopt.max_iter": int(options.get("max_iter", 300)),
                "ipopt.tol": float(options.get("tol", 1e-4)),
                "ipopt.constr_viol_tol": float(options.get("constr_viol_tol", 1e-7)),
                "ipopt.max_cpu_time": float(options.get("max_cpu_time", 20.0)),
                "ipopt.hessian_approximation": str(options.get("hessian", "exact")),
                "ipopt.mu_strategy": "adaptive", "ipopt.warm_start_init_point": "yes",
                "ipopt.bound_push": 1e-8, "ipopt.bound_frac": 1e-8}

    def build_lifted(self, families: list[Family], sp: SymbolicPanda, plan: Plan,
                     masks: dict[str, np.ndarray] | None = None, custom_derivatives: bool = True,
                     ids: list | None = None):
        """The NLP in lifted form, for :meth:`_solve_lifted` and the tests.

        Every nonlinear family reads the kinematics only through :class:`KnotView`, and each of its rows
        depends on ONE knot. The families are evaluated on symbols standing for the per-knot kinematic
        vectors — ``Y_chain (ny_chain, N)`` (TCP pose, sphere centres), ``Y_torque`` / ``Y_manip`` at the
        knots with torque / singularity rows — and the NLP substitutes the ONE per-knot function of a
        single configuration (``knot_chain``, ``knot_torque``, ``knot_manip``) mapped over the knots.
        Derivatives are assembled knot by knot: the Jacobian ``dG/dQ + dG/dY · blockdiag_k(dy/dq_k)``, the
        Hessian of the Lagrangian ``H = H_QQ + blockdiag_k(J_kᵀ B_k J_k + sum_j mu_kj d²y_kj/dq_k²)``
        with ``mu = dL/dY``, ``B = d²L/dY_chain²`` (block diagonal and cheap: the rows are simple in
        ``Y``) and the second-order kernels of :class:`SymbolicPanda` mapped over knots; ``H_QQ`` holds
        the terms in ``Q`` itself (the joint families are linear, the smoothness / posture costs
        quadratic). Assumed, and checked by the tests against CasADi's own AD of the NLP: no row mixes
        ``Q`` and ``Y`` nonlinearly, the rows are linear in ``Y_torque`` / ``Y_manip``; ``B`` is block
        diagonal by knots (an entry coupling two knots raises). Its entries outside the (p, R) block and
        the per-sphere blocks (rows coupling two spheres, the self-clearance's) are assembled as
        ``J_kᵀ B_pair,k J_k`` on the rows of y_chain they read (:func:`_pair_pattern`). The cost's gradient is assembled the same way (``grad_f``). With
        ``custom_derivatives`` the NLP's values read the compiled chain (``knot_chain_value``; only its
        first reverse derivative is compiled with it, so IPOPT is to be given ``jac_g``, ``grad_f`` and
        ``hess_lag``); without, the interpreted ``knot_chain`` (CasADi's own derivatives, the tests' reference).
        With a list ``ids``, which full row of which family each row of ``g`` is
        (:func:`family_rows`) is appended to it. Returns ``(nlp, hess_lag, jac_g, grad_f, lbx, ubx, lbg,
        ubg, expressed)``."""
        L, lbx, ubx, lbg, ubg, expressed = self._lifted_rows(families, sp, plan, masks or {}, custom_derivatives,
                                                             ids=ids)
        G = ca.Function("transfer_fg", [L.X, L.yc, L.yt, L.ym], [L.J, L.g])
        f_x, g_x = G(L.X, *L.Y)
        nlp = {"x": L.X, "f": f_x, "g": g_x}
        cat = (lambda v: np.concatenate(v) if v else np.zeros(0))
        jac_g, grad_f = self._lifted_jacobian(L, sp), self._lifted_gradient(L, sp)
        return nlp, self._lifted_hessian(L, sp), jac_g, grad_f, lbx, ubx, cat(lbg), cat(ubg), expressed

    @staticmethod
    def _lifted_rows(families, sp: SymbolicPanda, plan: Plan, masks: dict, custom_derivatives: bool,
                     w_smooth: float = 1.0, ids: list | None = None):
        """The families' rows and the cost (its smoothness term weighted by ``w_smooth``, see
        :func:`~tbbf_planner.transfer.constraints.objective`) on the lifted symbols: ``(_Lifted, lbx, ubx,
        lbg list, ubg list, expressed)``; with a list ``ids``, the blocks' ``(family, full rows)`` in the
        NLP's row order are appended to it (:func:`family_rows`)."""
        n = plan.n
        nyc, nyt = sp.ny_chain, sp.ny_torque
        kt = _dyn_knots(families, n, masks, "torque")
        km = _dyn_knots(families, n, masks, "singularity")
        X = ca.MX.sym("q", 7 * n)
        Q = ca.reshape(X, 7, n)
        yc = ca.MX.sym("y_chain", nyc * n)
        yt = ca.MX.sym("y_torque", nyt * kt.size)
        ym = ca.MX.sym("y_manip", km.size)
        sp.bind(Q, ca.reshape(yc, nyc, n), ca.reshape(yt, nyt, kt.size), kt, ca.reshape(ym, 1, km.size), km)
        try:
            blocks: list = []
            lbx, ubx, gs, lbg, ubg, expressed, lin = family_rows(families, Q, sp, masks, blocks)
            J = objective(Q, sp, plan, w_smooth=w_smooth)
        finally:
            sp.unbind()
        # the rows linear in Q (joint families: most rows, none reading the lifted symbols) first, so that
        # the derivatives in the lifted symbols are taken of the other rows only (the order of g is the
        # NLP's own: lbg / ubg follow it and only x leaves the solver)
        order = [i for i in range(len(gs)) if lin[i]] + [i for i in range(len(gs)) if not lin[i]]
        gs, lbg, ubg = [gs[i] for i in order], [lbg[i] for i in order], [ubg[i] for i in order]
        if ids is not None:
            ids.extend(blocks[i] for i in order)
        n_lin = int(sum(int(gs[i].shape[0]) for i in range(len(gs)) if lin[order[i]]))
        g = ca.vertcat(*gs) if gs else ca.MX(0, 1)
        g_nl = ca.vertcat(*[gs[i] for i in range(len(gs)) if not lin[order[i]]]) if gs else ca.MX(0, 1)

        def ymap(name, knots):
            if knots.size == 0:
                return ca.MX(0, 1)
            return ca.vec(sp.mapped(name, int(knots.size))(Q[:, list(knots)]))

        # the chain's values compiled: every derivative IPOPT asks for is assembled from the kernels, so
        # CasADi never differentiates them (an interpreted chain where it must: custom_derivatives off)
        chain = "knot_chain_value" if custom_derivatives else "knot_chain"
        Y = [ymap(chain, np.arange(n)), ymap("knot_torque", kt), ymap("knot_manip", km)]
        return _Lifted(n, X, Q, yc, yt, ym, Y, kt, km, J, g, g_nl, n_lin), lbx, ubx, lbg, ubg, expressed

    @staticmethod
    def _lifted_jacobian(L: _Lifted, sp: SymbolicPanda):
        """``nlp_jac_g``: dG/dQ + sum over the lifted y of dG/dy * dy/dQ (a block per knot)."""
        n, X, Q = L.n, L.X, L.Q
        pp = ca.MX.sym("p", 0)
        dG = ca.Function("transfer_dg", [X, L.yc, L.yt, L.ym],
                         [L.g, ca.jacobian(L.g, X)] + [ca.vertcat(ca.MX(L.n_lin, y.numel()), ca.jacobian(L.g_nl, y))
                                                       for y in L.ys])(X, *L.Y)
        Jg = dG[1]
        for (name, knots, ny), dGy in zip((("knot_chain_jac", np.arange(n), sp.ny_chain),
                                           ("knot_torque_jac", L.kt, sp.ny_torque),
                                           ("knot_manip_jac", L.km, 1)), dG[2:]):
            if knots.size:
                Jy = sp.mapped(name, int(knots.size))(Q[:, list(knots)])
                Jg = Jg + ca.mtimes(dGy, _knot_blocks(n, knots, ny, Jy))
        return ca.Function("nlp_jac_g", [X, pp], [dG[0], Jg], ["x", "p"], ["g", "jac_g_x"])

    @staticmethod
    def _lifted_gradient(L: _Lifted, sp: SymbolicPanda):
        """``nlp_grad_f``: dJ/dQ + the chain rule through the TCP poses the cost reads (12 entries of
        y_chain at the knots it weighs)."""
        X, Q, J, yc, nyc = L.X, L.Q, L.J, L.yc, sp.ny_chain
        pp = ca.MX.sym("p", 0)
        gJ_X, gJ_y = ca.gradient(J, X), ca.gradient(J, yc)
        rows_y = np.flatnonzero(ca.which_depends(J, yc, 1, False))
        kf = np.unique(rows_y // nyc)
        if rows_y.size and (rows_y % nyc).max() >= 12:
            raise RuntimeError("the cost reads more of the chain than the TCP pose the lifted gradient assumes")
        sel_y = (nyc * kf[:, None] + np.arange(12)[None, :]).ravel().tolist()
        GF = ca.Function("transfer_gf", [X, yc, L.yt, L.ym], [J, gJ_X, gJ_y[sel_y]])(X, *L.Y)
        grad = GF[1]
        if kf.size:
            Jp = sp.mapped("knot_pose_jac", int(kf.size))(Q[:, list(kf)])
            grad = grad + ca.mtimes(_knot_blocks(L.n, kf, 12, Jp).T, GF[2])
        return ca.Function("nlp_grad_f", [X, pp], [GF[0], grad], ["x", "p"], ["f", "grad_f_x"])

    @staticmethod
    def _lifted_hessian(L: _Lifted, sp: SymbolicPanda):
        """``nlp_hess_l``: the Hessian of the Lagrangian, knot by knot (see :meth:`build_lifted`)."""
        n, X, Q, J, yc, yt, ym = L.n, L.X, L.Q, L.J, L.yc, L.yt, L.ym
        kt, km, nyc, nyt = L.kt, L.km, sp.ny_chain, sp.ny_torque
        pp = ca.MX.sym("p", 0)
        ng = int(L.g.shape[0])
        lf = ca.MX.sym("lam_f")
        lg = ca.MX.sym("lam_g", ng)
        # the joint rows are linear in Q and free of the Y symbols: L's derivatives in Y see the others only
        Lag = lf * J + (ca.dot(lg[L.n_lin:], L.g_nl) if ng > L.n_lin else 0)
        # Q enters the rows only linearly (joint families; the kinematic families see Q through the Y
        # symbols), so the Q-Q block is the cost's (smoothness, posture)
        H_QQ = lf * ca.hessian(J, X)[0]
        B, dL_dyc = ca.hessian(Lag, yc)
        Bc_sp = ca.diagcat(*([sp.chain_B_sparsity] * n))
        Bs_sp = ca.diagcat(*([sp.sphere_B_sparsity] * n))
        rr, cc = B.sparsity().get_triplet()
        rr, cc = np.asarray(rr, int), np.asarray(cc, int)
        pair = _pair_pattern(rr, cc, nyc)  # rows coupling two spheres (or a sphere and the hand's pose)
        # knots with sphere-distance rows: a nonzero in their sphere blocks
        sph = (rr % nyc) >= 12
        ks = np.unique(cc[sph] // nyc)
        parts = [H_QQ, ca.reshape(dL_dyc, nyc, n),
                 ca.reshape(ca.project(B, Bc_sp).nz[:], sp.chain_B_sparsity.nnz(), n)]
        if ks.size:
            nzs = sp.sphere_B_sparsity.nnz()
            Bs = ca.reshape(ca.project(B, Bs_sp).nz[:], nzs, n)
            parts.append(Bs[:, list(ks)])
        if pair is not None:
            Bp = ca.reshape(ca.project(B, ca.diagcat(*([pair[0]] * n))).nz[:], pair[0].nnz(), n)
            parts.append(Bp[:, list(pair[1])])
        if kt.size:
            parts.append(ca.reshape(ca.gradient(Lag, yt), nyt, kt.size))
        if km.size:
            parts.append(ca.reshape(ca.gradient(Lag, ym), 1, km.size))
        P = ca.Function("hess_parts", [X, yc, yt, ym, lf, lg], parts)
        out = list(P(X, *L.Y, lf, lg))
        H = out.pop(0)
        mu_c, Bc = out.pop(0), out.pop(0)
        H = H + _block_diag(n, range(n), sp.mapped("knot_chain_hess", n)(Q, mu_c, Bc))
        if ks.size:
            H = H + _block_diag(n, ks, sp.mapped("knot_sphere_hess", int(ks.size))(Q[:, list(ks)], out.pop(0)))
        if pair is not None:  # (dy/dq)ᵀ B_pair (dy/dq), on the rows of y the pairs read
            pat, kp, used = pair
            Jy = sp.mapped("knot_chain_jac", int(kp.size))(Q[:, list(kp)])[list(used), :]
            H = H + _block_diag(n, kp, _pair_kernel(pat, used).map(int(kp.size))(Jy, out.pop(0)))
        if kt.size:
            H = H + _block_diag(n, kt, sp.mapped("knot_torque_hess", int(kt.size))(Q[:, list(kt)], out.pop(0)))
        if km.size:
            H = H + _block_diag(n, km, sp.mapped("knot_manip_hess", int(km.size))(Q[:, list(km)], out.pop(0)))
        return ca.Function("nlp_hess_l", [X, pp, lf, lg], [ca.triu(H)], ["x", "p", "lam_f", "lam_g"],
                           ["triu_hess_gamma_x_x"])

    def _solve_lifted(self, families: list[Family], sp: SymbolicPanda, plan: Plan, Q0: np.ndarray, options: dict,
                      masks: dict[str, np.ndarray] | None) -> BackendResult:
        t0 = time.perf_counter()
        n = plan.n
        hessian = str(dict(options.get("ipopt", {}) or {}).get("hessian_approximation",
                                                              options.get("hessian", "exact")))
        custom = bool(options.get("custom_jacobian", True)) and hessian == "exact"
        ids: list = []
        nlp, hess, jac_g, grad_f, lbx, ubx, lbg, ubg, expressed = self.build_lifted(
            families, sp, plan, masks, custom_derivatives=custom, ids=ids)
        opts = self._ipopt_opts(options, n, len(lbg))
        if options.get("custom_jacobian", True):
            opts["jac_g"] = jac_g
            opts["grad_f"] = grad_f
        if custom:
            # the parameters' multipliers are not used (and their gradient function would not be built);
            # IPOPT returns the bounds' own
            opts["calc_lam_p"] = False
            opts["calc_lam_x"] = False
        if opts["ipopt.hessian_approximation"] == "exact":
            opts["hess_lag"] = hess
        solver = ca.nlpsol("transfer", "ipopt", nlp, opts)
        x0 = np.clip(Q0.reshape(-1), lbx, ubx)
        return self._run_ipopt(solver, x0, lbx, ubx, lbg, ubg, n, time.perf_counter() - t0, expressed,
                               self._duals, ids)

    def _solve_plain(self, families: list[Family], sp: SymbolicPanda, plan: Plan, Q0: np.ndarray, options: dict,
                     masks: dict[str, np.ndarray] | None = None) -> BackendResult:
        masks = masks or {}
        t0 = time.perf_counter()
        n = plan.n
        sym = ca.SX if options.get("symbolic", "MX") == "SX" else ca.MX
        X = sym.sym("q", 7 * n)
        Q = ca.reshape(X, 7, n)
        ids: list = []
        lbx, ubx, gs, lbg, ubg, expressed, _ = family_rows(families, Q, sp, masks, ids)
        J = objective(Q, sp, plan)
        nlp = {"x": X, "f": J, "g": ca.vertcat(*gs) if gs else sym(0, 1)}
        # expand: faster iterations, slower build
        opts = {**self._ipopt_opts(options, n, sum(len(b) for b in lbg)), "expand": bool(options.get("expand", False))}
        solver = ca.nlpsol("transfer", "ipopt", nlp, opts)
        x0 = np.clip(Q0.reshape(-1), lbx, ubx)  # (N, 7) row-major == vec of Q (7, N)
        return self._run_ipopt(solver, x0, lbx, ubx, np.concatenate(lbg) if lbg else np.zeros(0),
                               np.concatenate(ubg) if ubg else np.zeros(0), n, time.perf_counter() - t0, expressed,
                               self._duals, ids)

    @staticmethod
    def _run_ipopt(solver, x0, lbx, ubx, lbg, ubg, n: int, build: float, expressed,
                   duals: Duals | None = None, ids: list | None = None) -> BackendResult:
        """Solve with a built IPOPT ``solver`` from ``x0`` (and the multipliers ``duals``, their rows
        ``ids`` as :func:`family_rows` gives them); the result with its outcome, timings and multipliers."""
        t1 = time.perf_counter()
        warm = {}
        if duals is not None and ids is not None:
            warm["lam_g0"] = to_solver(duals, ids)
            if duals.lam_x is not None:
                warm["lam_x0"] = np.asarray(duals.lam_x, float).reshape(-1)
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **warm)
        dt = time.perf_counter() - t1
        st = solver.stats()
        log.debug("ipopt timings: %s", {k: v for k, v in st.items() if k.startswith("t_wall")})
        raw = str(st.get("return_status", "unknown"))
        Qs = np.asarray(sol["x"], dtype=float).reshape(n, 7)
        out = from_solver(np.asarray(sol["lam_g"], float), ids, np.asarray(sol["lam_x"], float), n) \
            if ids is not None else None
        return BackendResult(Qs, _IPOPT_OUTCOME.get(raw, BackendOutcome.NUMERICAL_FAILURE), raw, int(st.get("iter_count", 0)),
                             dt, build, expressed, float(sol["f"]), out)


def get_backend(name: str) -> Backend:
    """The back-end called ``name`` (``"casadi"`` or ``"drake"``).

    Raises:
        ValidationError: another name.
    """
    if name == "casadi":
        return CasadiBackend()
    if name == "drake":
        from tbbf_planner.transfer.drake_backend import DrakeBackend  # pydrake: loaded only for Drake

        return DrakeBackend()
    raise ValidationError(f"got {name!r}", field="backend.name", expected="'casadi' or 'drake'")
