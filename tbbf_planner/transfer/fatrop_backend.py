"""The transfer NLP in stages, solved by Fatrop (CasADi's ``fatrop`` plugin): the CasADi back-end with the
option ``solver: fatrop``.

Fatrop solves optimal-control-structured NLPs: the variables ordered by stage ``k`` as a state ``x_k``
and a control ``u_k``, each stage's constraints depending on ``(x_k, u_k)`` only, and consecutive stages
coupled by gap constraints ``x_{k+1} - F(x_k, u_k) = 0`` alone; the Hessian of the Lagrangian is then
block diagonal by stage and its Riccati recursion costs O(N) per iteration. The transfer's knots are
coupled to their neighbours only (finite-difference speeds and accelerations, the knot refinement's
chord ties, Rest / Delay holds, the smoothness cost), so the staging (:class:`StageLayout`) is:

* knot ``k`` is stage ``k``; the state holds the knot's configuration ``q_k`` and copies of as many
  knots before it as the rows staged there read, ``x_k = (q_k, q_{k-1}, ...)`` (one for the
  accelerations, more where a refined knot's chord tie spans several knots); the control is the next
  knot's configuration, ``u_k = q_{k+1}`` (:class:`StageLayout`);
* the gaps ``x_{k+1} - (u_k, q_k, q_{k-1}, ...) = 0`` (linear, with the identity on ``x_{k+1}`` that
  Fatrop's CasADi interface requires);
* a row linear in the configurations (the joint families) reading knots ``lo..hi`` is written on stage
  ``hi - 1``'s copies (``u = q_hi``, the rest from the state; its coefficients read off the lifted NLP's
  Jacobian, which is constant for these rows);
* the nonlinear rows (pose, singularity, torque, clearance, retreat) read one knot's kinematics each
  (:meth:`CasadiBackend.build_lifted`'s assumption, checked here) and are evaluated on the ``q_k`` of
  the states;
* the cost: the lifted cost without its smoothness term, plus the smoothness written on
  ``(q_k, u_k)`` (the same number, :func:`~tbbf_planner.transfer.constraints.objective`).

Variable bounds (the joint range) sit on ``q_k`` only. Derivatives are CasADi's own AD of this NLP on the
interpreted per-knot kinematics (Fatrop's plugin takes no user Jacobian or Hessian), with the per-knot
kernels mapped over the knots as in the lifted formulation. Option ``expand`` (default false) expands
the graph to SX: measured on 150-knot problems, a Hessian evaluation 2.7x cheaper (21 ms instead of
56) for a build 4.7x dearer (4.4 s CPU instead of 0.9, at every active-set round); over the 20 problems
of :mod:`tbbf_planner.transfer.fatrop_bench` the median transfer took 9.0 s CPU expanded, 7.7 s not.
Fatrop has no time limit: a solve runs to its iteration limit (``max_iter``); on a work budget
(:mod:`~tbbf_planner.transfer.budget`) that limit is at most what is left of it (IPOPT's cost model of the
same NLP times :data:`~tbbf_planner.transfer.budget.FATROP_FACTOR`), and the solve's work is charged to it.

IPOPT stays the default: on those 20 problems (A/B in one run) Fatrop's transfers took a median 7.7 s CPU
against IPOPT's 2.8 s, the staged NLP's build and CasADi's AD Hessian (IPOPT gets the lifted
formulation's assembled derivatives) outweighing Fatrop's cheaper linear algebra, and two verdicts
differed (one failed by both, one transfer that ran out of budget with Fatrop).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.backends import BackendOutcome, BackendResult, CasadiBackend
from tbbf_planner.transfer.budget import FATROP_FACTOR, Budget, ipopt_build_work, ipopt_iteration_work, ipopt_work
from tbbf_planner.transfer.family import INF, Family
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.options import FATROP_OPTIONS
from tbbf_planner.transfer.retarget import Plan

__all__ = ["FatropStructureError", "StageLayout", "solve_fatrop", "stage_layout", "staged_nlp"]

log = logging.getLogger(__name__)

#: Fatrop's initial barrier parameter: the start is the warm start (a retargeted, nearly feasible path).
#: Measured: on the coarse stamping problem Fatrop's default 0.1 did not converge in 300 iterations, 1e-4
#: took 13 (IPOPT 10); the best value varies by problem (board rolling sim: 207 iterations at 1e-4, 24
#: at 1e-3; plate scrubbing com: 23 at 1e-4, the iteration limit at 1e-3)
MU_INIT = 1e-4

#: the smoothness weight of :func:`~tbbf_planner.transfer.constraints.objective` (its default)
W_SMOOTH = 1.0


class FatropStructureError(RuntimeError):
    """A row of the NLP cannot be written on one stage (a nonlinear row that reads two knots): the problem
    is not of the stage form Fatrop takes."""


@dataclass(frozen=True)
class StageLayout:
    """Where each knot's copies lie in the staged variable vector ``w``.

    Stage ``k``'s state is ``x_k = (q_k, q_{k-1}, ..., q_{k-h_k})``: the knot's configuration and copies
    of the ``h_k = hist[k]`` knots before it (as many as the rows staged on ``k`` read, see
    :func:`stage_layout`); its control is ``u_k = q_{k+1}`` (none at the last stage). ``nx[k]``,
    ``nu[k]``: the sizes (Fatrop's ``nx``, ``nu``); ``off[k]``: the offset of stage ``k`` (``x_k`` then
    ``u_k``)."""

    n: int
    hist: tuple[int, ...]
    off: np.ndarray

    @property
    def nx(self) -> tuple[int, ...]:
        return tuple(7 * (1 + h) for h in self.hist)

    @property
    def nu(self) -> tuple[int, ...]:
        return tuple(7 if k < self.n - 1 else 0 for k in range(self.n))

    @property
    def size(self) -> int:
        return int(self.off[-1] + self.nx[-1] + self.nu[-1])

    def q(self, k: int) -> int:
        """Offset of ``q_k`` (in ``x_k``)."""
        return int(self.off[k])

    def column(self, stage: int, knot: int, joint: int) -> int:
        """The column of ``knot``'s joint ``joint`` among stage ``stage``'s copies."""
        if knot == stage + 1 and stage < self.n - 1:
            return int(self.off[stage]) + self.nx[stage] + joint
        if stage - self.hist[stage] <= knot <= stage:
            return int(self.off[stage]) + 7 * (stage - knot) + joint
        raise FatropStructureError(f"knot {knot} has no copy on stage {stage}")

    def w_from_q(self, Q: np.ndarray) -> np.ndarray:
        """The staged vector of knot configurations ``Q (n, 7)``."""
        w = np.zeros(self.size)
        for k in range(self.n):
            for j in range(self.hist[k] + 1):
                w[self.q(k) + 7 * j:self.q(k) + 7 * j + 7] = Q[k - j]
            if k < self.n - 1:
                w[self.q(k) + self.nx[k]:self.q(k) + self.nx[k] + 7] = Q[k + 1]
        return w

    def q_from_w(self, w: np.ndarray) -> np.ndarray:
        """``Q (n, 7)``: the configurations ``q_k`` of the states."""
        w = np.asarray(w, dtype=float).ravel()
        return np.stack([w[self.q(k):self.q(k) + 7] for k in range(self.n)])


def stage_layout(n: int, need: np.ndarray | None = None) -> StageLayout:
    """The staging of ``n`` knots (``n >= 2``; Fatrop's horizon ``N = n - 1``) where stage ``k``'s rows
    read ``need[k]`` knots before it (default none): the history ``h_k`` is that, raised where a later
    stage's copies must be passed through (``h_k >= h_{k+1} - 1``)."""
    if n < 2:
        raise FatropStructureError(f"a staged transfer needs at least 2 knots, got {n}")
    h = np.zeros(n, int) if need is None else np.asarray(need, int).copy()
    for k in range(n - 2, -1, -1):
        h[k] = max(h[k], h[k + 1] - 1)
    h = np.minimum(h, np.arange(n))
    size = 7 * (1 + h) + np.where(np.arange(n) < n - 1, 7, 0)
    off = np.concatenate([[0], np.cumsum(size)[:-1]]).astype(int)
    return StageLayout(n, tuple(int(v) for v in h), off)


def _row_knots(sparsity, nrows: int) -> list[np.ndarray]:
    """Per row of a Jacobian sparsity over ``X = vec(Q)``, the knots it reads."""
    rr, cc = sparsity.get_triplet()
    rr, cc = np.asarray(rr, int), np.asarray(cc, int) // 7
    out: list[list[int]] = [[] for _ in range(nrows)]
    for r, k in zip(rr, cc):
        out[r].append(k)
    return [np.unique(np.asarray(v, int)) for v in out]


def _stage_of(knots: np.ndarray, n: int, row: int, linear: bool) -> int:
    """The stage a row reading ``knots`` is written on: a single knot's own; for a row reading knots
    ``lo..hi``, stage ``hi - 1`` (``u = q_hi``, the others from its history)."""
    if knots.size == 0:
        return 0
    lo, hi = int(knots.min()), int(knots.max())
    if not linear and hi != lo:
        raise FatropStructureError(f"nonlinear row {row} reads knots {lo}..{hi}: not a per-knot row")
    return lo if hi == lo else hi - 1


def _inf(b: np.ndarray) -> np.ndarray:
    """Bounds with the transfer's 'none' (:data:`INF`) as Fatrop's (IEEE infinity: a finite one is a bound)."""
    b = np.asarray(b, dtype=float).copy()
    b[b >= 0.1 * INF] = np.inf
    b[b <= -0.1 * INF] = -np.inf
    return b


@dataclass
class StagedNLP:
    """The staged NLP (:func:`staged_nlp`): ``nlp`` for :func:`casadi.nlpsol`, its bounds, Fatrop's
    ``ng`` per stage, the layout and the families the rows came from."""

    nlp: dict
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    ng: list[int]
    layout: StageLayout
    expressed: dict


def staged_nlp(families: list[Family], sp: SymbolicPanda, plan: Plan, masks: dict | None = None) -> StagedNLP:
    """The transfer NLP of ``families`` (with the solver's row ``masks``) in Fatrop's stage form (see the
    module docstring).

    Long: one pass assembling the stages from the lifted rows (linear rows restaged, nonlinear rows on
    their knot, gaps, cost); split it and the order of the rows would have to travel between the parts.

    Raises:
        FatropStructureError: a row that cannot be written on one stage."""
    n = plan.n
    L, lbx, ubx, lbg_l, ubg_l, expressed = CasadiBackend._lifted_rows(families, sp, plan, masks or {}, False,
                                                                      w_smooth=0.0)
    G = ca.Function("transfer_fg", [L.X, L.yc, L.yt, L.ym], [L.J, L.g])
    f_x, g_x = G(L.X, *L.Y)
    FG = ca.Function("transfer_fg_q", [L.X], [f_x, g_x])
    lbg_all = np.concatenate(lbg_l) if lbg_l else np.zeros(0)
    ubg_all = np.concatenate(ubg_l) if ubg_l else np.zeros(0)
    m, n_lin = int(g_x.shape[0]), L.n_lin
    knots = _row_knots(ca.Function("g_q", [L.X], [g_x]).jac_sparsity(0, 0), m)
    # the linear rows: A X + b, A constant (read at X = 0)
    ins = [L.X, L.yc, L.yt, L.ym]
    lin = ca.Function("g_lin", ins, [L.g[:n_lin], ca.jacobian(L.g[:n_lin], L.X)]) if n_lin else None
    stage = np.array([_stage_of(knots[r], n, r, r < n_lin) for r in range(m)], int)
    need = np.zeros(n, int)
    for r in range(m):
        if knots[r].size:
            need[stage[r]] = max(need[stage[r]], stage[r] - int(knots[r].min()))
    lay = stage_layout(n, need)
    W = ca.MX.sym("w", lay.size)
    X_w = ca.vertcat(*[W[lay.q(k):lay.q(k) + 7] for k in range(n)])
    f_w, g_w = FG(X_w)
    rows_lin = []
    if n_lin:
        b0, A = lin(*[np.zeros(int(v.numel())) for v in ins])
        b0 = np.asarray(b0, float).ravel()
        rr, cc = A.sparsity().get_triplet()
        vals = np.asarray(A.nonzeros(), float)
        cols = [lay.column(int(stage[r]), int(c) // 7, int(c) % 7) for r, c in zip(rr, cc)]
        A_w = ca.DM.triplet(list(rr), cols, ca.DM(vals), n_lin, lay.size)
        rows_lin = [ca.mtimes(A_w, W) + b0]
    g_lin_w = rows_lin[0] if rows_lin else ca.MX(0, 1)
    # stage k's rows: its gaps (x_{k+1} - (u_k, q_k, q_{k-1}, ...) as deep as x_{k+1} reaches), then its
    # linear rows, then its nonlinear rows (idx ascending: the linear rows come first in the lifted g)
    parts, lbg, ubg, ng = [], [], [], []
    for k in range(n):
        if k < n - 1:
            u = lay.q(k) + lay.nx[k]
            nxt = lay.q(k + 1)
            parts.append(W[nxt:nxt + 7] - W[u:u + 7])
            if lay.hist[k + 1]:
                parts.append(W[nxt + 7:nxt + lay.nx[k + 1]] - W[lay.q(k):lay.q(k) + 7 * lay.hist[k + 1]])
            lbg.append(np.zeros(lay.nx[k + 1]))
            ubg.append(np.zeros(lay.nx[k + 1]))
        idx = np.flatnonzero(stage == k)
        ng.append(int(idx.size))
        li, ni = idx[idx < n_lin], idx[idx >= n_lin]
        if li.size:
            parts.append(g_lin_w[list(li)])
        if ni.size:
            parts.append(g_w[list(ni)])
        lbg.append(lbg_all[idx])
        ubg.append(ubg_all[idx])
    dt = np.diff(plan.t)
    smooth = 0
    for k in range(n - 1):
        u = lay.q(k) + lay.nx[k]
        d = W[u:u + 7] - W[lay.q(k):lay.q(k) + 7]
        smooth = smooth + ca.sumsqr(d) / dt[k]
    J = f_w + W_SMOOTH * smooth / max(float(plan.t[-1]), 1e-9)
    lbw, ubw = np.full(lay.size, -np.inf), np.full(lay.size, np.inf)
    for k in range(n):
        lbw[lay.q(k):lay.q(k) + 7] = lbx[7 * k:7 * k + 7]
        ubw[lay.q(k):lay.q(k) + 7] = ubx[7 * k:7 * k + 7]
    nlp = {"x": W, "f": J, "g": ca.vertcat(*parts) if parts else ca.MX(0, 1)}
    return StagedNLP(nlp, _inf(lbw), _inf(ubw), _inf(np.concatenate(lbg)), _inf(np.concatenate(ubg)), ng, lay,
                     expressed)


def _fatrop_opts(options: dict, st: StagedNLP) -> dict:
    extra = dict(options.get("fatrop", {}) or {})
    fat = {"print_level": int(options.get("print_level", 0)), "max_iter": int(options.get("max_iter", 300)),
           "tol": float(options.get("tol", 1e-4)), "constr_viol_tol": float(options.get("constr_viol_tol", 1e-7)),
           "bound_push": 1e-8, "bound_frac": 1e-8, "mu_init": MU_INIT, **extra}
    bad = sorted(set(fat) - set(FATROP_OPTIONS))
    if bad:
        raise ValidationError(f"unknown Fatrop option {bad[0]!r}", field="backend.options.fatrop",
                              expected="one of " + ", ".join(sorted(FATROP_OPTIONS)))
    lay = st.layout
    return {"structure_detection": "manual", "N": lay.n - 1, "nx": list(lay.nx), "nu": list(lay.nu), "ng": st.ng,
            "fatrop": fat, "print_time": False, "expand": bool(options.get("expand", False))}


def _outcome(ret: int, iters: int, max_iter: int) -> BackendOutcome:
    """Fatrop's return code in the transfer's words: 0 converged; 1 stopped unconverged, at the iteration
    limit or before it (its restoration phase failed: Fatrop's flag does not tell an infeasible problem
    from a numerical failure, so neither is claimed infeasible); others numerical."""
    if ret == 0:
        return BackendOutcome.SOLVED
    if ret == 1 and iters >= max_iter:
        return BackendOutcome.ITERATION_LIMIT
    return BackendOutcome.NUMERICAL_FAILURE


def solve_fatrop(families: list[Family], sp: SymbolicPanda, plan: Plan, Q0: np.ndarray, options: dict,
                 masks: dict | None = None, budget: Budget | None = None) -> BackendResult:
    """Build the staged NLP, solve it with Fatrop from ``Q0 (n, 7)``, and map the solution back to knots
    (within a work ``budget``'s iterations, charged to it)."""
    t0 = time.perf_counter()
    st = staged_nlp(families, sp, plan, masks)
    opts = _fatrop_opts(options, st)
    rows = int(np.size(st.lbg))
    cap = int(opts["fatrop"]["max_iter"])
    if budget is not None:
        per, fixed = FATROP_FACTOR * ipopt_iteration_work(plan.n, rows), FATROP_FACTOR * ipopt_build_work(plan.n, rows)
        opts["fatrop"]["max_iter"] = budget.iterations(per, fixed, cap)
    res = _run_fatrop(st, opts, Q0, time.perf_counter() - t0)
    if budget is not None:
        budget.charge("fatrop", FATROP_FACTOR * ipopt_work(plan.n, rows, res.iterations))
        res.budget_limited = opts["fatrop"]["max_iter"] < cap and res.outcome is BackendOutcome.ITERATION_LIMIT
    return res


def _run_fatrop(st: StagedNLP, opts: dict, Q0: np.ndarray, build: float) -> BackendResult:
    """Solve the staged NLP ``st`` with Fatrop's ``opts`` from ``Q0 (n, 7)`` (``build``: s the build took)."""
    t0 = time.perf_counter()
    solver = ca.nlpsol("transfer_fatrop", "fatrop", st.nlp, opts)
    w0 = np.clip(st.layout.w_from_q(np.asarray(Q0, float)), st.lbw, st.ubw)
    t1 = time.perf_counter()
    build += t1 - t0
    try:
        sol = solver(x0=w0, lbx=st.lbw, ubx=st.ubw, lbg=st.lbg, ubg=st.ubg)
    except RuntimeError as exc:  # Fatrop raised inside the plugin: the start point is what there is
        log.warning("fatrop failed: %s", str(exc).splitlines()[-1])
        return BackendResult(np.asarray(Q0, float).copy(), BackendOutcome.NUMERICAL_FAILURE, "fatrop_exception", 0,
                             time.perf_counter() - t1, build, st.expressed)
    dt = time.perf_counter() - t1
    stats = solver.stats()
    ret, iters = int(stats.get("return_status", -1)), int(stats.get("iter_count", 0))
    outcome = _outcome(ret, iters, int(opts["fatrop"]["max_iter"]))
    Q = st.layout.q_from_w(np.asarray(sol["x"], float))
    return BackendResult(Q, outcome, f"fatrop_{ret}", iters, dt, build, st.expressed, float(sol["f"]))
