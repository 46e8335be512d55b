"""TOPPRA pieces: the time-optimal parameterisation of a geometric path through a segment's knots,
under joint velocity, acceleration and torque limits, and Drake's ``Toppra`` on the same path as a
cross-check.

The geometric path is a not-a-knot cubic spline through the knots over a path parameter ``s`` from 0 to
1 (:meth:`ToppraRetimer.path_knots`), with midpoints added where the cubic would leave the joint limits,
come closer to an object than the joint-space chords, or take the TCP near the table below them
(:meth:`ToppraRetimer.within_limits`).
TOPPRA's piecewise-constant-acceleration profile is re-fitted as a quintic ``s(t)`` with zero end
velocity and acceleration, so the joint acceleration is continuous and the jerk finite.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
from scipy.interpolate import CubicSpline, make_interp_spline

from tbbf_planner.timing.config import TimingConfig
from tbbf_planner.timing.pieces import Evaluator, PieceError, PlanningLimits, hold

__all__ = ["ToppraRetimer", "PathCheck"]

logger = logging.getLogger(__name__)

#: ``path_check(Q (M, 7), knot (M,)) -> (M,)`` m: the clearance margin (negative: too close) of
#: configurations lying in the knot intervals that start at the path's knot ``knot``.
PathCheck = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _arc_parameter(q: np.ndarray) -> np.ndarray:
    """Joint-space arc length along the knots, normalised to [0, 1] (even steps where all coincide)."""
    d = np.linalg.norm(np.diff(q, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    return s / s[-1] if s[-1] > 0 else np.linspace(0, 1, q.shape[0])


def _dedupe_index(q: np.ndarray) -> np.ndarray:
    """Indices of the knots that remain after dropping repeats (a step under 1e-6 rad from the last kept
    knot); the last knot is kept."""
    keep = [0]
    for i in range(1, q.shape[0]):
        if np.abs(q[i] - q[keep[-1]]).max() > 1e-6:
            keep.append(i)
    if keep[-1] != q.shape[0] - 1 and np.abs(q[-1] - q[keep[-1]]).max() > 0:
        keep[-1] = q.shape[0] - 1
    return np.asarray(keep)


class ToppraRetimer:
    """TOPPRA and Drake-Toppra pieces under ``cfg``'s fractions of ``limits`` (a
    :class:`tbbf_planner.robot.PandaLimits`), with ``kin`` (a :class:`tbbf_planner.robot.PandaKinematics`)
    for the torque limits and an optional clearance ``path_check`` (:data:`PathCheck`)."""

    def __init__(self, cfg: TimingConfig, kin, limits, path_check: PathCheck | None = None) -> None:
        self.cfg, self.kin, self.lim = cfg, kin, limits
        self.path_check = path_check
        self.plan = PlanningLimits.of(limits, cfg)
        self._drake_plant = None

    def toppra(self, q: np.ndarray, vscale: float, wrench: np.ndarray, t_knots: np.ndarray | None = None,
               first: int | None = None) -> tuple[Evaluator, float]:
        """``(evaluate, duration)``: the time-optimal rest-to-rest timing of the path through the knots
        ``q`` (:meth:`path_knots`, with ``t_knots`` their demonstration times and ``first`` the path's knot
        index of ``q[0]``) at ``vscale`` of the velocity limits, with the torque limits counting the
        external ``wrench`` ``[f; tau]`` on the hand (a held payload's weight).

        Raises:
            PieceError: TOPPRA found no feasible parameterisation.
        """
        import toppra as ta
        import toppra.algorithm as algo
        import toppra.constraint as constraint

        ta.setup_logging("WARNING")
        knots = self.path_knots(q, t_knots, first)
        if knots is None:
            return hold(q[0]), 0.0
        q, s = knots
        # not-a-knot ends: a clamped (q' = 0) end makes the last grid points degenerate for TOPPRA
        geo = ta.SplineInterpolator(s, q, bc_type="not-a-knot")
        vmax, amax, tmax = self.plan.dq, self.plan.ddq, self.plan.tau
        vlim = np.stack([-vmax * vscale, vmax * vscale], 1)
        alim = np.stack([-amax, amax], 1)
        kin = self.kin
        w = np.asarray(wrench, dtype=float)

        def inv_dyn(qq, qd, qdd):
            tau = kin.inverse_dynamics(qq, qd, qdd)
            if np.any(w):
                tau = tau - kin.jacobian(qq).T @ w
            return tau

        cons = [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim),
                constraint.JointTorqueConstraint(inv_dyn, np.stack([-tmax, tmax], 1), np.zeros(7))]
        grid = self.grid(s)
        inst = algo.TOPPRA(cons, geo, gridpoints=grid, parametrizer="ParametrizeConstAccel")
        sdd, sd, _ = inst.compute_parameterization(0.0, 0.0)
        if sd is None or np.any(~np.isfinite(sd)):
            raise PieceError("TOPPRA found no feasible parameterisation")
        sd = np.maximum(sd, 0.0)
        ds = np.diff(grid)
        dt = 2 * ds / np.maximum(sd[:-1] + sd[1:], 1e-3 * max(float(sd.max()), 1e-6))
        tg = np.concatenate([[0.0], np.cumsum(dt)])
        # quintic re-fit of s(t): continuous acceleration, finite jerk, zero end velocity/acceleration
        spl = make_interp_spline(tg, grid, k=5, bc_type=([(1, 0.0), (2, 0.0)], [(1, 0.0), (2, 0.0)]))
        T = float(tg[-1])

        def f(t):
            t = np.clip(t, 0, T)
            sv, sdv, sddv = np.clip(spl(t), 0, 1), spl(t, 1), spl(t, 2)
            qs, qss, qsss = geo(sv), geo(sv, 1), geo(sv, 2)
            return qs, qss * sdv[:, None], qsss * (sdv**2)[:, None] + qss * sddv[:, None]

        return f, T

    def path_knots(self, q: np.ndarray, t_knots: np.ndarray | None, first: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray] | None:
        """The knots ``(q, s)`` of the geometric path TOPPRA times, or None where the knots are one
        configuration (a hold). ``first``: the path's knot index of ``q[0]`` (for the path check).

        The path parameter ``s`` runs from 0 to 1 by ``TimingConfig.path_parameter``:

        * ``"demo_time"``: the knots' demonstration times ``t_knots``. An arc-length parameter would turn
          the knots' bunching where the demonstrator slowed down (and its tremor) into large path
          curvature ``q''(s)`` between TOPPRA's grid points; but in a new layout the joint steps between
          knots no longer follow the demonstration's pace, and the cubic through unevenly spaced steps
          overshoots the joint chords.
        * ``"chord"``: joint-space arc length (the steps' own spacing; slower).
        * ``"blend"`` (default): each step's parameter increment is the geometric mean of its share of the
          demonstration time and of the joint arc length (floored at 1e-3 of the time share, so that
          near-repeated knots keep a step). Repeated knots are dropped first: between two copies of one
          point the cubic loops within a tiny parameter step.

        Without increasing ``t_knots`` (or with ``"chord"``) the parameter is the arc length over the
        de-duplicated knots. Joint-limit and clearance midpoints are then added (:meth:`within_limits`).
        """
        if q.shape[0] < 2:
            return None
        idx = np.arange(q.shape[0], dtype=float) + (0 if first is None else first)
        mode = self.cfg.path_parameter
        if t_knots is not None and np.all(np.diff(t_knots) > 0) and mode != "chord":
            s = (t_knots - t_knots[0]) / (t_knots[-1] - t_knots[0])
            if mode == "blend":
                keep = _dedupe_index(q)
                if keep.size < 2:
                    return None
                q, s, idx = q[keep], s[keep], idx[keep]
                s = (s - s[0]) / (s[-1] - s[0])
                c = np.linalg.norm(np.diff(q, axis=0), axis=1)
                dt = np.diff(s)
                c = c / c.sum() if c.sum() > 0 else dt
                ds = np.sqrt(dt * np.maximum(c, 1e-3 * dt))
                s = np.concatenate([[0.0], np.cumsum(ds)])
                s /= s[-1]
        else:
            keep = _dedupe_index(q)
            q, idx = q[keep], idx[keep]
            if q.shape[0] < 2:
                return None
            s = _arc_parameter(q)
        return self.within_limits(q, s, idx if first is not None else None)

    def within_limits(self, q: np.ndarray, s: np.ndarray, idx: np.ndarray | None = None,
                      rounds: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """Knots ``(q, s)`` whose cubic through them stays inside the joint position limits and, with a
        path check and ``idx`` (the path's knot index of each knot, fractional for added ones), no closer
        to the objects than the joint-space chords between the knots, which the transfer checked.

        A cubic through large joint steps overshoots between knots, past a joint limit the knots keep
        or into an object the chords clear. In every knot interval where the cubic leaves the limits, or
        comes too close to an object (the check's margin negative) and closer than the chord does, or
        dips (:meth:`_dips`: near the table, the TCP more than ``TimingConfig.dip_tolerance`` below
        the chord's lowest point), the joint-space midpoint of the interval (inside the limits, as both
        its knots are) becomes a knot; repeated until the cubic keeps all three or ``rounds`` run out
        (the 1 kHz verification then reports the limits)."""
        lo, hi = np.asarray(self.lim.q_min), np.asarray(self.lim.q_max)
        check = self.path_check if idx is not None else None
        for _ in range(rounds):
            if q.shape[0] < 3:  # a cubic through two knots is their straight line
                break
            sp = CubicSpline(s, q, axis=0, bc_type="not-a-knot")
            u = np.linspace(0.0, 1.0, 17)[1:-1]
            ss = (s[:-1, None] + np.diff(s)[:, None] * u[None, :]).ravel()
            x = sp(ss).reshape(s.size - 1, u.size, 7)
            bad = ((x < lo - 1e-6) | (x > hi + 1e-6)).any(axis=(1, 2))
            chord = q[:-1, None, :] + u[None, :, None] * (q[1:] - q[:-1])[:, None, :]
            near = self._dips(x, chord, q)
            if check is not None:
                k = np.repeat(np.floor(idx[:-1] + 1e-9).astype(int), u.size)
                m_c = np.asarray(check(x.reshape(-1, 7), k), float).reshape(bad.size, u.size).min(axis=1)
                m_l = np.asarray(check(chord.reshape(-1, 7), k), float).reshape(bad.size, u.size).min(axis=1)
                near |= (m_c < 0.0) & (m_c < m_l - 1e-3)
            if not (bad | near).any():
                break
            iv = np.flatnonzero(bad | near)
            q = np.insert(q, iv + 1, 0.5 * (q[iv] + q[iv + 1]), axis=0)
            s = np.insert(s, iv + 1, 0.5 * (s[iv] + s[iv + 1]))
            if idx is not None:
                idx = np.insert(idx, iv + 1, 0.5 * (idx[iv] + idx[iv + 1]))
            logger.info("retiming: %d knot interval(s) left the joint limits, %d came closer to an object "
                        "or the table than their chord; midpoints added", int(bad.sum()), int((near & ~bad).sum()))
        return q, s

    def _dips(self, x: np.ndarray, chord: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``(I,)`` bool, per knot interval: the cubic's samples ``x (I, U, 7)`` take the TCP more than
        ``TimingConfig.dip_tolerance`` below the lowest point of the interval (its joint-space chord
        ``chord (I, U, 7)`` and its knots ``q (I + 1, 7)``), where that point is below
        ``TimingConfig.dip_height``.

        The transfer checks the chords; a held object is not checked against the table at a transport's
        first and last knot intervals (it rests on or touches a surface there), so a cubic that swings
        below the chord right after a grasp presses the object into the table, and the contact's
        reaction loads the arm's joints far beyond what the timing's inverse dynamics (payload weight
        only) counts."""
        n, m = x.shape[0], x.shape[1]
        z_c = self.kin.fk_batch(x.reshape(-1, 7))[:, 2, 3].reshape(n, m)
        z_l = self.kin.fk_batch(chord.reshape(-1, 7))[:, 2, 3].reshape(n, m)
        z_k = self.kin.fk_batch(q)[:, 2, 3]
        low = np.minimum(z_l.min(axis=1), np.minimum(z_k[:-1], z_k[1:]))
        return (low < self.cfg.dip_height) & (z_c.min(axis=1) < low - self.cfg.dip_tolerance)

    def grid(self, s: np.ndarray) -> np.ndarray:
        """TOPPRA's grid over the path parameter: ``gridpoints`` uniform points and, with
        ``grid_at_knots``, every knot and the midpoint of every knot interval. A uniform grid alone can
        step over a short knot interval where the cubic bends hard; TOPPRA then never sees that
        curvature, the 1 kHz verification does, and the only remedy left is to slow the WHOLE piece."""
        grid = np.linspace(0, 1, self.cfg.gridpoints)
        if self.cfg.grid_at_knots and s.size > 1:
            grid = np.union1d(grid, np.concatenate([s, 0.5 * (s[1:] + s[:-1])]))
            keep = np.concatenate([[True], np.diff(grid) > 1e-6])
            grid = grid[keep]
            grid[-1] = 1.0
        return grid

    def drake_toppra(self, q: np.ndarray, vscale: float, t_knots: np.ndarray | None = None,
                     first: int | None = None) -> float | None:
        """Duration Drake's Toppra finds on the path :meth:`toppra` times (its knots, parameter and grid,
        ``t_knots`` and ``first`` as there), with the same kinematic limits; None where it fails (the
        cross-check is informative only)."""
        try:
            from pydrake.multibody.optimization import Toppra
            from pydrake.trajectories import PiecewisePolynomial

            from tbbf_planner.robot import build_panda_plant

            if self._drake_plant is None:
                self._drake_plant = build_panda_plant(with_scene_graph=False).plant
            plant = self._drake_plant
            # not-a-knot ends, as in toppra() (Drake's default without end derivatives): clamped q' = 0
            # ends leave a grid point next to the end with a near-zero s-dot, and Drake's Toppra then
            # returns a duration orders of magnitude too long
            knots = self.path_knots(q, t_knots, first)
            if knots is None:
                return 0.0
            q, s = knots
            nq = plant.num_positions()
            Q = np.zeros((nq, q.shape[0]))
            Q[:7] = q.T
            Q[7:] = 0.04 if nq > 7 else 0.0
            pp = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(s, Q, False)
            tp = Toppra(pp, plant, self.grid(s))
            big = np.full(nq - 7, 1e3)
            vmax, amax = self.plan.dq, self.plan.ddq
            tp.AddJointVelocityLimit(np.r_[-vmax * vscale, -big], np.r_[vmax * vscale, big])
            tp.AddJointAccelerationLimit(np.r_[-amax, -big], np.r_[amax, big])
            res = tp.SolvePathParameterization()
            if res is None:
                return None
            T = float(res.end_time() - res.start_time())
            return T if math.isfinite(T) else None
        except Exception as exc:  # noqa: BLE001 - the cross-check is informative only
            logger.info("Drake Toppra cross-check failed: %s", exc)
            return None
