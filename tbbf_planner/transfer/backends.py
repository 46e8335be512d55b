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
        "refined_knot": "linear equality rows of the shared family",
        "keyframe_position": "shared family rows (CasADi, exact derivatives, per-knot kinematics mapped)",
        "keyframe_orientation": "shared family rows (CasADi, exact derivatives, per-knot kinematics mapped)",
        "path_position": "shared family rows (CasADi, exact derivatives, per-knot kinematics mapped)",
        "path_orientation": "shared family rows (CasADi, exact derivatives, per-knot kinematics mapped)",
        "singularity": "shared family rows (CasADi), active set",
        "torque": "shared family rows (CasADi), active set",
        "table_clearance": "shared family rows (CasADi sphere model), active set",
        "object_clearance": "shared family rows (CasADi sphere model vs object cylinders), active set",
        "retreat": "shared family rows (CasADi, per-knot kinematics mapped)",
    },
    "drake": {
        "joint_position": "Drake BoundingBoxConstraint",
        "joint_velocity": "Drake LinearConstraint per row (read off the shared family rows)",
        "joint_acceleration": "Drake LinearConstraint per row (read off the shared family rows)",
        "hold_still": "Drake LinearConstraint per row (read off the shared family rows)",
        "refined_knot": "Drake LinearConstraint per row (read off the shared family rows)",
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
        "retreat": "shared family rows evaluated by CasADi, one Drake constraint per knot (no Drake equivalent)",
    },
}


class CasadiBackend:
    """IPOPT through CasADi, exact first and second derivatives.

    Default formulation ``"lifted"`` (:meth:`build_lifted`): the families are evaluated on symbols for the
    per-knot kinematic vectors, the NLP substitutes ONE per-knot CasADi function mapped over the knots,
    and the constraint Jacobian and the Hessian of the Lagrangian are assembled knot by knot from mapped
    per-knot kernels (exact; equal to CasADi's own AD of the same NLP to rounding, see the tests) —
    about 3-6 times cheaper per Hessian than AD through the whole graph, which IPOPT spends most of its
    time in. ``formulation: "plain"`` (or ``symbolic: "SX"``) builds the NLP the direct way, with CasADi's
    own derivatives.

    Options: ``max_iter`` (300), ``tol`` (1e-4: IPOPT's optimality tolerance on the scaled NLP error; the
    constraints are held to ``constr_viol_tol``, 1e-7, whatever it is, and the cost only keeps the
    demonstration's shape: from 1e-6 to 1e-4 the 60-s benchmark problems' costs agree to 5 digits and
    IPOPT stops 3-4 of its ~22 iterations earlier), ``print_level`` (0), ``max_cpu_time`` s (20), ``hessian``
    (``"exact"`` or ``"limited-memory"``; limited memory reaches the 300-iteration limit on the
    benchmark problems), ``formulation`` (``"lifted"`` / ``"plain"``), ``custom_jacobian`` (True), ``ipopt``
    (a dict of further IPOPT options)."""

    name = "casadi"

    def solve(self, families: list[Family], sp, plan, Q0: np.ndarray, options: dict,
              masks: dict | None = None) -> BackendResult:
        if str(options.get("formulation", "lifted")) == "plain" or options.get("symbolic", "MX") == "SX":
            return self._solve_plain(families, sp, plan, Q0, options, masks)
        return self._solve_lifted(families, sp, plan, Q0, options, masks)

    @staticmethod
    def _family_rows(families, Q, sp, masks):
        """``(lbx, ubx, g list, lbg list, ubg list, expressed, linear list)`` of the families evaluated on
        ``Q``; ``linear[i]``: block ``i`` of rows is linear in ``Q`` (a joint family)."""
        n = Q.shape[1]
        lbx, ubx = np.full(7 * n, -INF), np.full(7 * n, INF)
        gs, lbg, ubg, lin = [], [], [], []
        expressed = {}
        for f in families:
            mask = masks.get(f.name)
            if mask is not None and hasattr(f, "active") and f.name in ("singularity", "torque"):
                per = mask.reshape(f.n, -1)
                f.active = per.any(axis=1)
                rows = f.evaluate(Q, sp)
                f.active = None
                mask = per[per.any(axis=1)].ravel()
            elif mask is not None and getattr(f, "row_active", False):
                # the family computes its active rows only (its expression graph holds no others)
                f.active = mask
                try:
                    rows = f.evaluate(Q, sp)
                finally:
                    f.active = None
                mask = None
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
                lin.append(bool(f.linear))
                continue
            gs.append(rows.g)
            lbg.append(rows.lb)
            ubg.append(rows.ub)
            lin.append(bool(f.linear))
        return lbx, ubx, gs, lbg, ubg, expressed, lin

    @staticmethod
    def _dyn_knots(families, n, masks, name) -> np.ndarray:
        """Knots whose ``name`` ("singularity" / "torque") rows reach the solver."""
        used = np.zeros(n, bool)
        for f in families:
            if f.name != name:
                continue
            mask = masks.get(f.name)
            used |= np.ones(n, bool) if mask is None else mask.reshape(n, -1).any(axis=1)
        return np.flatnonzero(used)

    def _ipopt_opts(self, options) -> dict:
        extra = {f"ipopt.{k}": v for k, v in dict(options.get("ipopt", {}) or {}).items()}
        return {**self._ipopt_base(options), **extra}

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

    def build_lifted(self, families: list[Family], sp, plan, masks: dict | None = None,
                     custom_derivatives: bool = True):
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
        ``Q`` and ``Y`` nonlinearly, the rows are linear in ``Y_torque`` / ``Y_manip``; ``B`` outside its
        per-knot pattern raises. The cost's gradient is assembled the same way (``grad_f``). With
        ``custom_derivatives`` the NLP's values read the compiled chain (``knot_chain_value``; only its
        first reverse derivative is compiled with it, so IPOPT is to be given ``jac_g``, ``grad_f`` and
        ``hess_lag``); without, the interpreted ``knot_chain`` (CasADi's own derivatives, the tests' reference).
        Returns ``(nlp, hess_lag, jac_g, grad_f, lbx, ubx, lbg, ubg, expressed)``."""
        import casadi as ca

        from tbbf_planner.transfer.constraints import objective

        masks = masks or {}
        n = plan.n
        nyc, nyt = sp.ny_chain, sp.ny_torque
        kt = self._dyn_knots(families, n, masks, "torque")
        km = self._dyn_knots(families, n, masks, "singularity")
        X = ca.MX.sym("q", 7 * n)
        Q = ca.reshape(X, 7, n)
        yc = ca.MX.sym("y_chain", nyc * n)
        yt = ca.MX.sym("y_torque", nyt * kt.size)
        ym = ca.MX.sym("y_manip", km.size)
        sp.bind(Q, ca.reshape(yc, nyc, n), ca.reshape(yt, nyt, kt.size), kt, ca.reshape(ym, 1, km.size), km)
        try:
            lbx, ubx, gs, lbg, ubg, expressed, lin = self._family_rows(families, Q, sp, masks)
            J = objective(Q, sp, plan)
        finally:
            sp.unbind()
        # the rows linear in Q (joint families: most rows, none reading the lifted symbols) first, so that
        # the derivatives in the lifted symbols are taken of the other rows only (the order of g is the
        # NLP's own: lbg / ubg follow it and only x leaves the solver)
        order = [i for i in range(len(gs)) if lin[i]] + [i for i in range(len(gs)) if not lin[i]]
        gs, lbg, ubg = [gs[i] for i in order], [lbg[i] for i in order], [ubg[i] for i in order]
        n_lin = int(sum(int(gs[i].shape[0]) for i in range(len(gs)) if lin[order[i]]))
        g = ca.vertcat(*gs) if gs else ca.MX(0, 1)
        g_nl = ca.vertcat(*[gs[i] for i in range(len(gs)) if not lin[order[i]]]) if gs else ca.MX(0, 1)
        ng = int(g.shape[0])

        def ymap(name, knots):
            if knots.size == 0:
                return ca.MX(0, 1)
            return ca.vec(sp.mapped(name, int(knots.size))(Q[:, list(knots)]))

        # the chain's values compiled: every derivative IPOPT asks for is assembled below from the kernels,
        # so CasADi never differentiates them (an interpreted chain where it must: custom_derivatives off)
        chain = "knot_chain_value" if custom_derivatives else "knot_chain"
        Y = [ymap(chain, np.arange(n)), ymap("knot_torque", kt), ymap("knot_manip", km)]
        G = ca.Function("transfer_fg", [X, yc, yt, ym], [J, g])
        f_x, g_x = G(X, *Y)
        nlp = {"x": X, "f": f_x, "g": g_x}
        pp = ca.MX.sym("p", 0)

        def knot_blocks(knots, ny, Jk):
            """``(ny K, 7n)`` with the ``ny x 7`` blocks ``Jk (ny, 7K)`` at (row block j, column block knot j)."""
            K = len(knots)
            if K == n:  # every knot: block diagonal (built in C++, 40x faster than from triplets)
                return ca.MX(ca.diagcat(*([ca.Sparsity.dense(ny, 7)] * n)), ca.vec(Jk))
            jb, j, i = np.meshgrid(np.arange(K), np.arange(7), np.arange(ny), indexing="ij")
            r_ = (ny * jb + i).ravel()
            c_ = (7 * np.asarray(knots, int)[jb] + j).ravel()
            return ca.MX(ca.Sparsity.triplet(ny * K, 7 * n, r_.tolist(), c_.tolist()), ca.vec(Jk))

        # Jacobian of the constraints: dG/dQ + sum over the lifted y of dG/dy * dy/dQ (block per knot)
        ys = [yc, yt, ym]
        dG = ca.Function("transfer_dg", [X, yc, yt, ym],
                         [g, ca.jacobian(g, X)] + [ca.vertcat(ca.MX(n_lin, y.numel()), ca.jacobian(g_nl, y))
                                                   for y in ys])(X, *Y)
        Jg = dG[1]
        for (name, knots, ny), dGy in zip((("knot_chain_jac", np.arange(n), nyc), ("knot_torque_jac", kt, nyt),
                                           ("knot_manip_jac", km, 1)), dG[2:]):
            if knots.size:
                Jy = sp.mapped(name, int(knots.size))(Q[:, list(knots)])
                Jg = Jg + ca.mtimes(dGy, knot_blocks(knots, ny, Jy))
        jac_g = ca.Function("nlp_jac_g", [X, pp], [dG[0], Jg], ["x", "p"], ["g", "jac_g_x"])
        # gradient of the cost: dJ/dQ + the chain rule through the TCP poses it reads (12 entries of y_chain
        # at the knots it weighs)
        gJ_X, gJ_y = ca.gradient(J, X), ca.gradient(J, yc)
        rows_y = np.flatnonzero(ca.which_depends(J, yc, 1, False))
        kf = np.unique(rows_y // nyc)
        if rows_y.size and (rows_y % nyc).max() >= 12:
            raise RuntimeError("the cost reads more of the chain than the TCP pose the lifted gradient assumes")
        sel_y = (nyc * kf[:, None] + np.arange(12)[None, :]).ravel().tolist()
        GF = ca.Function("transfer_gf", [X, yc, yt, ym], [J, gJ_X, gJ_y[sel_y]])(X, *Y)
        grad = GF[1]
        if kf.size:
            grad = grad + ca.mtimes(knot_blocks(kf, 12, sp.mapped("knot_pose_jac", int(kf.size))(Q[:, list(kf)])).T,
                                    GF[2])
        grad_f = ca.Function("nlp_grad_f", [X, pp], [GF[0], grad], ["x", "p"], ["f", "grad_f_x"])
        # Hessian of the Lagrangian, knot by knot
        lf = ca.MX.sym("lam_f")
        lg = ca.MX.sym("lam_g", ng)
        # the joint rows are linear in Q and free of the Y symbols: L's derivatives in Y see the others only
        L = lf * J + (ca.dot(lg[n_lin:], g_nl) if ng > n_lin else 0)
        # Q enters the rows only linearly (joint families; the kinematic families see Q through the Y
        # symbols), so the Q-Q block is the cost's (smoothness, posture)
        H_QQ = lf * ca.hessian(J, X)[0]
        B, dL_dyc = ca.hessian(L, yc)
        Bc_sp = ca.diagcat(*([sp.chain_B_sparsity] * n))
        Bs_sp = ca.diagcat(*([sp.sphere_B_sparsity] * n))
        if not B.sparsity().is_subset(Bc_sp + Bs_sp):
            raise RuntimeError("a family's rows are not of the per-knot form the lifted Hessian assumes")
        # knots with sphere-distance rows: a nonzero in their sphere blocks
        rr, cc = B.sparsity().get_triplet()
        rr, cc = np.asarray(rr, int), np.asarray(cc, int)
        sph = (rr % nyc) >= 12
        ks = np.unique(cc[sph] // nyc)
        parts = [H_QQ, ca.reshape(dL_dyc, nyc, n),
                 ca.reshape(ca.project(B, Bc_sp).nz[:], sp.chain_B_sparsity.nnz(), n)]
        if ks.size:
            nzs = sp.sphere_B_sparsity.nnz()
            Bs = ca.reshape(ca.project(B, Bs_sp).nz[:], nzs, n)
            parts.append(Bs[:, list(ks)])
        if kt.size:
            parts.append(ca.reshape(ca.gradient(L, yt), nyt, kt.size))
        if km.size:
            parts.append(ca.reshape(ca.gradient(L, ym), 1, km.size))
        P = ca.Function("hess_parts", [X, yc, yt, ym, lf, lg], parts)
        out = list(P(X, *Y, lf, lg))
        H = out.pop(0)
        mu_c, Bc = out.pop(0), out.pop(0)

        def blockdiag(knots, Hk):
            """``(7n, 7n)`` with the 7 x 7 blocks ``Hk (7, 7K)`` at ``knots``."""
            if len(knots) == n:
                return ca.MX(ca.diagcat(*([ca.Sparsity.dense(7, 7)] * n)), ca.vec(Hk))
            kk, j, i = np.meshgrid(np.asarray(list(knots), int), np.arange(7), np.arange(7), indexing="ij")
            r_, c_ = (7 * kk + i).ravel(), (7 * kk + j).ravel()
            return ca.MX(ca.Sparsity.triplet(7 * n, 7 * n, r_.tolist(), c_.tolist()), ca.vec(Hk))

        H = H + blockdiag(range(n), sp.mapped("knot_chain_hess", n)(Q, mu_c, Bc))
        if ks.size:
            H = H + blockdiag(ks, sp.mapped("knot_sphere_hess", int(ks.size))(Q[:, list(ks)], out.pop(0)))
        if kt.size:
            H = H + blockdiag(kt, sp.mapped("knot_torque_hess", int(kt.size))(Q[:, list(kt)], out.pop(0)))
        if km.size:
            H = H + blockdiag(km, sp.mapped("knot_manip_hess", int(km.size))(Q[:, list(km)], out.pop(0)))
        hess = ca.Function("nlp_hess_l", [X, pp, lf, lg], [ca.triu(H)], ["x", "p", "lam_f", "lam_g"],
                           ["triu_hess_gamma_x_x"])
        cat = (lambda v: np.concatenate(v) if v else np.zeros(0))
        return nlp, hess, jac_g, grad_f, lbx, ubx, cat(lbg), cat(ubg), expressed

    def _solve_lifted(self, families, sp, plan, Q0, options, masks) -> BackendResult:
        import casadi as ca

        t0 = time.perf_counter()
        n = plan.n
        opts = self._ipopt_opts(options)
        custom = bool(options.get("custom_jacobian", True)) and opts["ipopt.hessian_approximation"] == "exact"
        nlp, hess, jac_g, grad_f, lbx, ubx, lbg, ubg, expressed = self.build_lifted(
            families, sp, plan, masks, custom_derivatives=custom)
        if options.get("custom_jacobian", True):
            opts["jac_g"] = jac_g
            opts["grad_f"] = grad_f
        if custom:
            # the bound multipliers are not used (and their gradient function would not be built)
            opts["calc_lam_p"] = False
            opts["calc_lam_x"] = False
        if opts["ipopt.hessian_approximation"] == "exact":
            opts["hess_lag"] = hess
        solver = ca.nlpsol("transfer", "ipopt", nlp, opts)
        x0 = np.clip(Q0.reshape(-1), lbx, ubx)
        return self._run_ipopt(solver, x0, lbx, ubx, lbg, ubg, n, time.perf_counter() - t0, expressed)

    def _solve_plain(self, families: list[Family], sp, plan, Q0: np.ndarray, options: dict,
                     masks: dict | None = None) -> BackendResult:
        import casadi as ca

        masks = masks or {}
        t0 = time.perf_counter()
        n = plan.n
        sym = ca.SX if options.get("symbolic", "MX") == "SX" else ca.MX
        X = sym.sym("q", 7 * n)
        Q = ca.reshape(X, 7, n)
        lbx, ubx, gs, lbg, ubg, expressed, _ = self._family_rows(families, Q, sp, masks)
        J = objective(Q, sp, plan)
        nlp = {"x": X, "f": J, "g": ca.vertcat(*gs) if gs else sym(0, 1)}
        # expand: faster iterations, slower build
        opts = {**self._ipopt_opts(options), "expand": bool(options.get("expand", False))}
        solver = ca.nlpsol("transfer", "ipopt", nlp, opts)
        x0 = np.clip(Q0.reshape(-1), lbx, ubx)  # (N, 7) row-major == vec of Q (7, N)
        return self._run_ipopt(solver, x0, lbx, ubx, np.concatenate(lbg) if lbg else np.zeros(0),
                               np.concatenate(ubg) if ubg else np.zeros(0), n, time.perf_counter() - t0, expressed)

    @staticmethod
    def _run_ipopt(solver, x0, lbx, ubx, lbg, ubg, n: int, build: float, expressed) -> BackendResult:
        """Solve with a built IPOPT ``solver`` from ``x0``; the result with its outcome and timings."""
        t1 = time.perf_counter()
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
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

    Two phases (``two_phase``, default True), both Drake's own solves of this program: (1) feasibility,
    the program without its cost, from the IK warm start — each SQP step is then the least change that
    satisfies the linearised constraints, so the solver stays near the warm start and is feasible within a
    few major iterations; (2) the cost added, from the feasible point, with its own iteration budget
    (``optimality_iters``, 40); its point is kept unless it is less feasible than phase 1's. Without
    phase 1 (the former single solve), SNOPT's first quasi-Newton steps left the warm start's
    neighbourhood (merit function up 10^4 within two major iterations) and it crawled back for 100+
    major iterations, ending with table_clearance violated on some demonstrations.

    Options: ``solver`` (``"snopt"`` default, ``"ipopt"``), ``max_iter`` (SNOPT major iterations of phase
    1, 100), ``optimality_iters`` (phase 2, 40), ``optimality_tol`` (1e-3), ``two_phase`` (True),
    ``snopt`` (a dict of further SNOPT options), ``print_file`` (SNOPT's print file).
    """

    name = "drake"
    NATIVE = ("joint_position", "joint_velocity", "joint_acceleration", "hold_still", "refined_knot", "keyframe_position",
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
        for name in ("joint_velocity", "joint_acceleration", "hold_still", "refined_knot"):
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
        # the other families (singularity, torque, clearances): the shared rows, one Drake constraint per
        # knot with the exact Jacobian. The family is evaluated once on symbols standing for every knot's
        # kinematic vectors (SymbolicPanda.bind); the rows of knot k, composed with the per-knot kinematics
        # of ONE configuration, make that knot's CasADi function (linear in the number of knots)
        masks = masks or {}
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
                prog.AddConstraint(_autodiff_wrap(G), np.maximum(r.lb[sel], -1e20), np.minimum(r.ub[sel], 1e20),
                                   q[int(k)], description=f"{f.name}[{k}]")
        cs = float(options.get("cost_scale", 1.0))

        def add_costs():
            out = []
            for k in plan.free:
                X = plan.X_ref[k]
                out.append(prog.AddCost(PositionCost(plant, W, X[:3, 3], E, np.zeros(3), cs * 100.0 * np.eye(3), ctx),
                                        full(k)))
                out.append(prog.AddCost(OrientationCost(plant, W, RotationMatrix(X[:3, :3]), E, RotationMatrix(), cs * 2.0,
                                                        ctx), full(k)))
            dt = np.diff(plan.t)
            with np.errstate(invalid="ignore"):  # numpy on arrays of symbolic variables
                for k in range(n - 1):
                    w = cs / (dt[k] * max(plan.t[-1], 1e-9))
                    d = q[k + 1] - q[k]
                    out.append(prog.AddQuadraticCost(w * d.dot(d), is_convex=True))
                out.append(prog.AddQuadraticCost(cs * 0.01 / n * ((q - plan.q_demo) ** 2).sum(), is_convex=True))
            return out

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
            if options.get("print_file"):
                from pydrake.solvers import CommonSolverOption

                so.SetOption(CommonSolverOption.kPrintFileName, str(options["print_file"]))
            for k, v in dict(options.get("snopt", {}) or {}).items():
                so.SetOption(solver.solver_id(), str(k), v)
        else:
            so.SetOption(solver.solver_id(), "max_iter", int(options.get("max_iter", 300)))
            so.SetOption(solver.solver_id(), "print_level", 0)
        build = time.perf_counter() - t0
        t1 = time.perf_counter()
        outcome_of = {"kSolutionFound": "solved", "kInfeasibleConstraints": "infeasible",
                      "kIterationLimit": "iteration_limit"}
        sid = solver.solver_id().name()
        if not options.get("two_phase", True):
            add_costs()
            res = solver.Solve(prog, None, so)
            info = res.get_solution_result()
            return BackendResult(np.asarray(res.GetSolution(q), float), outcome_of.get(info.name, "numerical_failure"),
                                 f"{sid}: {info.name}", -1, time.perf_counter() - t1, build, expressed,
                                 float(res.get_optimal_cost()))
        # phase 1, feasibility: no cost, so each step is the least change of the iterate that satisfies the
        # linearised constraints — from the IK warm start the solver stays near it and is feasible within a
        # few major iterations (with the cost, a quasi-Newton SQP / interior point's first steps can leave
        # the warm start's neighbourhood and crawl back for hundreds of iterations: a table clearance of a
        # transport left violated at the iteration limit)
        res1 = solver.Solve(prog, None, so)
        info1 = res1.get_solution_result()
        Q1 = np.asarray(res1.GetSolution(q), float)
        if info1.name != "kSolutionFound":  # no feasible point: the cost cannot help; the report says why
            return BackendResult(Q1, outcome_of.get(info1.name, "numerical_failure"), f"{sid}: feasibility {info1.name}",
                                 -1, time.perf_counter() - t1, build, expressed, float("nan"))
        # phase 2, the shape-keeping cost from the feasible point (its own, smaller iteration budget: a
        # quasi-Newton method improves this ill-conditioned cost slowly; what it reaches is kept if it
        # stays feasible, otherwise the feasible point is)
        add_costs()
        if solver.solver_id() == SnoptSolver.id():
            so.SetOption(solver.solver_id(), "Major iterations limit", int(options.get("optimality_iters", 40)))
        prog.SetInitialGuess(q, Q1)
        if others:
            prog.SetInitialGuess(fingers, res1.GetSolution(fingers))
        res2 = solver.Solve(prog, None, so)
        info2 = res2.get_solution_result()
        Q2 = np.asarray(res2.GetSolution(q), float)
        dts = time.perf_counter() - t1
        v1, v2 = _worst_scaled_violation(families, sp, Q1), _worst_scaled_violation(families, sp, Q2)
        # the optimised point unless it is worse than the feasible one (the report decides the verdict)
        use2 = v2 <= max(v1, 1.0)
        res, info, Qs = (res2, info2, Q2) if use2 else (res1, info1, Q1)
        raw = f"{sid}: feasibility {info1.name}, optimality {info2.name}" + ("" if use2 else " (feasibility point kept)")
        outcome = outcome_of.get(info.name, "numerical_failure")
        if not use2 and info1.name == "kSolutionFound":
            outcome = "solved"
        cost = float(res2.get_optimal_cost()) / cs if use2 else float("nan")
        return BackendResult(Qs, outcome, raw, -1, dts, build, expressed, cost)


def _worst_scaled_violation(families, sp, Q) -> float:
    """Largest violation over all families, in units of each family's report tolerance (<= 1: satisfied)."""
    from tbbf_planner.transfer.constraints import evaluate_numeric

    worst = 0.0
    for f in families:
        saved = getattr(f, "active", None)
        if hasattr(f, "active"):
            f.active = None
        try:
            g, rows = evaluate_numeric(f, Q, sp)
        finally:
            if hasattr(f, "active"):
                f.active = saved
        if g.size:
            v, _ = f.measure(g, rows.lb, rows.ub)
            worst = max(worst, float(v.max()) / f.report_tol)
    return worst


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
