"""Time-parameterisation of a transferred joint path, therblig by therblig.

Rules (one segment = one piece; the arm is at rest at every segment boundary, as in the
demonstrations, whose steps each start and end at rest):

* **Use** keeps the demonstration's timing (contact tasks depend on speed), divided by the
  problem's ``use_speed_scale``; **Rest** and **Delay** keep their durations. These pieces are a
  clamped cubic spline through the knots at their demonstration times.
* **Grasp** and **Release** are short rest-to-rest approach moves: **Ruckig** plans them as
  time-optimal, jerk-limited state-to-state motions (the open-source build: no intermediate
  waypoints, so the joint path is the synchronised straight line between the two knots). The TCP's
  deviation from the planned Cartesian piece is checked; above ``approach_path_tolerance`` the piece
  falls back to TOPPRA on the planned path. The arm then stops for ``gripper_dwell`` s while the
  gripper closes/opens (the gripper event sits at the start of the dwell).
* **Transport Empty/Loaded** are as fast as the limits allow: **TOPPRA** over the planned path with
  joint velocity, acceleration and torque limits (Pinocchio inverse dynamics with the held payload's
  weight as an external wrench). TOPPRA's piecewise-constant-acceleration profile is re-fitted as a
  quintic spline ``s(t)`` with zero end derivatives, so acceleration is continuous and jerk finite.
  The geometric path is a cubic spline through the knots over a path parameter that blends their
  demonstration times with their joint arc length (``TimingConfig.path_parameter``; repeated knots
  dropped), and TOPPRA's grid holds every knot and interval midpoint besides its uniform points.

Every piece is then verified on a 1 kHz resampling (velocity, acceleration, jerk and torque against
the Panda's limits); a piece that exceeds a limit by more than ``tolerance`` is slowed by uniform time
scaling (velocity scales with 1/k, acceleration 1/k², jerk 1/k³), which makes the bound hold by
construction for the kinematic limits (TOPPRA's grid is known to leave violations between grid
points). The duration of the TOPPRA pieces is cross-checked with Drake's own ``Toppra`` on the same
path and reported.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline, make_interp_spline

from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.trajectory import GripperEvent, JointPath, TimedTrajectory

__all__ = ["TimingConfig", "TimingStatus", "TimingResult", "retime"]

logger = logging.getLogger(__name__)

_DEMO_TIMED = {Therblig.USE, Therblig.REST, Therblig.DELAY}
_APPROACH = {Therblig.GRASP, Therblig.RELEASE}
GRAVITY = 9.81


class TimingStatus(enum.Enum):
    OK = "ok"
    LIMITS_SLOWED = "limits_slowed"  # a demonstration-timed piece had to be slowed to respect the limits
    FAILED = "failed"


@dataclass(frozen=True)
class TimingConfig:
    """Knobs of the retiming (fractions apply to the datasheet limits of ``models/panda/limits.yaml``)."""

    velocity_fraction: float = 0.9
    acceleration_fraction: float = 0.9
    jerk_fraction: float = 0.9
    torque_fraction: float = 0.9
    approach_speed_fraction: float = 0.4  # Grasp/Release approaches move slower than transports
    use_speed_scale: float = 1.0
    gripper_dwell: float = 0.8  # s: the Franka Hand's 40 mm finger stroke at 0.05 m/s
    approach_path_tolerance: float = 0.005  # m, Ruckig straight-line deviation allowed in Grasp/Release
    gridpoints: int = 120
    verify_rate_hz: float = 1000.0
    output_rate_hz: float = 200.0
    tolerance: float = 0.01  # 1 % over a limit counts as a violation
    slowdown_warning: float = 3.0  # a piece slowed more than this by the verification is named in the message
    boundary_window: int = 3  # knots a segment boundary may move to reach a rest point
    contact_filter_s: float = 0.05  # s, low-pass of the Use contact wrench feed-forward
    contact_force_min: float = 1.0  # N, below this the Use feed-forward is zero (no contact)
    cross_check_drake: bool = True
    path_parameter: str = "blend"  # TOPPRA's path parameter over the knots: see _Retimer.toppra
    grid_at_knots: bool = True  # TOPPRA's grid also holds every knot and interval midpoint (see _Retimer.toppra)

    def __post_init__(self) -> None:
        for name in ("velocity_fraction", "acceleration_fraction", "jerk_fraction", "torque_fraction",
                     "approach_speed_fraction", "use_speed_scale"):
            v = getattr(self, name)
            if not 0.0 < v <= (10.0 if name == "use_speed_scale" else 1.0):
                raise ValidationError(f"{name} = {v}", field=name, expected="in (0, 1] (use_speed_scale in (0, 10])")
        if not self.slowdown_warning >= 1.0:
            raise ValidationError(f"slowdown_warning = {self.slowdown_warning}", field="slowdown_warning",
                                  expected=">= 1 (a slow-down factor)")
        if self.path_parameter not in ("demo_time", "chord", "blend"):
            raise ValidationError(f"path_parameter = {self.path_parameter!r}", field="path_parameter",
                                  expected="'demo_time', 'chord' or 'blend'")


@dataclass
class _Piece:
    seg: Segment
    method: str
    duration: float
    evaluate: Any  # t (k,) -> (q, dq, ddq) each (k, 7)
    scale: float = 1.0
    drake_duration: float | None = None
    note: str = ""
    demo_span: float = 0.0  # s of demonstration time the piece covers
    knots: tuple[int, int] = (0, 0)

    def eval(self, t: np.ndarray):
        q, dq, ddq = self.evaluate(np.clip(t / self.scale, 0.0, self.duration))
        return q, dq / self.scale, ddq / self.scale**2


@dataclass
class TimingResult:
    """Status, the timed trajectory, and the verification table (per segment and limit family)."""

    status: TimingStatus
    trajectory: TimedTrajectory | None
    verification: list[dict] = field(default_factory=list)
    pieces: list[dict] = field(default_factory=list)
    duration: float = 0.0
    drake_toppra_duration: float | None = None
    toppra_duration: float | None = None
    solve_time: float = 0.0
    message: str = ""

    def to_dict(self) -> dict:
        return {"status": self.status.value, "duration_s": self.duration, "toppra_duration_s": self.toppra_duration,
                "drake_toppra_duration_s": self.drake_toppra_duration, "solve_time_s": self.solve_time,
                "pieces": self.pieces, "verification": self.verification, "message": self.message}


# ----------------------------------------------------------------------------- piece builders
def _hold(q0: np.ndarray, duration: float):
    def f(t):
        k = np.size(t)
        return np.repeat(q0[None], k, 0), np.zeros((k, 7)), np.zeros((k, 7))

    return f


def _demo_timed(q: np.ndarray, t: np.ndarray, scale: float):
    tt = (t - t[0]) / scale
    if tt[-1] <= 1e-9 or q.shape[0] < 2:
        return _hold(q[0], 0.0), 0.0
    sp = CubicSpline(tt, q, axis=0, bc_type="clamped")

    def f(x):
        return sp(x), sp(x, 1), sp(x, 2)

    return f, float(tt[-1])


def _arc_parameter(q: np.ndarray) -> np.ndarray:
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


def _dedupe(q: np.ndarray) -> np.ndarray:
    return q[_dedupe_index(q)]


class _Retimer:
    def __init__(self, path: JointPath, cfg: TimingConfig, kin, limits, path_check=None):
        self.path, self.cfg, self.kin, self.lim = path, cfg, kin, limits
        self.path_check = path_check
        self.vmax = limits.dq_max * cfg.velocity_fraction
        self.amax = limits.ddq_max * cfg.acceleration_fraction
        self.jmax = limits.dddq_max * cfg.jerk_fraction
        self.tmax = limits.tau_max * cfg.torque_fraction

    # -- TOPPRA on a geometric path
    def toppra(self, q: np.ndarray, vscale: float, wrench: np.ndarray, t_knots: np.ndarray | None = None,
               first: int | None = None):
        import toppra as ta
        import toppra.algorithm as algo
        import toppra.constraint as constraint

        ta.setup_logging("WARNING")
        # The path parameter (TimingConfig.path_parameter):
        # * "demo_time": the knots' demonstration times. Knots bunch up where the demonstrator slowed
        #   down, and an arc-length parameter would turn that bunching (and tremor) into large path
        #   curvature q''(s) between TOPPRA's grid points. But in a new layout the joint steps between
        #   knots no longer follow the demonstration's speed (a transport 3x as long, a retreat that
        #   rises 3 cm in one step after a 2.5-mm one), and the cubic through unevenly spaced steps
        #   overshoots: 6 mm sideways off the joint chord while the open fingers were still around a
        #   placed block, which they knocked over.
        # * "chord": joint-space arc length (the steps' own spacing; slower, 7 % on that plan).
        # * "blend" (default): each step's parameter increment the geometric mean of its share of the
        #   demonstration time and of the joint arc length (floored at 1e-3 of the time share, so
        #   repeated knots keep a step): 3.4 mm there instead of 6.2, and no slower. Session 4 found
        #   it made the 1 kHz verification slow a transport 10-20x on some cluttered-scene plans: the
        #   near-repeated knots' tiny steps next to large ones bend the cubic hard inside one interval
        #   of TOPPRA's uniform grid, so TOPPRA never saw it. With the knots and interval midpoints in
        #   the grid (``grid_at_knots``, :meth:`_grid`) TOPPRA slows only where the path bends: on the
        #   69 plans of that benchmark the largest piece slow-down fell from 29x to 1.5x and every
        #   trajectory became shorter than with "demo_time".
        knots = self._path_knots(q, t_knots, first)
        if knots is None:
            return _hold(q[0], 0.0), 0.0
        q, s = knots
        # not-a-knot ends: a clamped (q' = 0) end makes the last grid points degenerate for TOPPRA
        geo = ta.SplineInterpolator(s, q, bc_type="not-a-knot")
        vlim = np.stack([-self.vmax * vscale, self.vmax * vscale], 1)
        alim = np.stack([-self.amax, self.amax], 1)
        kin = self.kin
        w = np.asarray(wrench, dtype=float)

        def inv_dyn(qq, qd, qdd):
            tau = kin.inverse_dynamics(qq, qd, qdd)
            if np.any(w):
                tau = tau - kin.jacobian(qq).T @ w
            return tau

        cons = [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim),
                constraint.JointTorqueConstraint(inv_dyn, np.stack([-self.tmax, self.tmax], 1), np.zeros(7))]
        grid = self._grid(s)
        inst = algo.TOPPRA(cons, geo, gridpoints=grid, parametrizer="ParametrizeConstAccel")
        sdd, sd, _ = inst.compute_parameterization(0.0, 0.0)
        if sd is None or np.any(~np.isfinite(sd)):
            raise _PieceError("TOPPRA found no feasible parameterisation")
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

    def _path_knots(self, q: np.ndarray, t_knots: np.ndarray | None, first: int | None = None):
        """The knots ``(q, s)`` of the geometric path TOPPRA times (``s`` from 0 to 1 by
        ``TimingConfig.path_parameter``, see :meth:`toppra`; repeated knots removed, joint-limit and
        clearance midpoints added, :meth:`_within_limits`), or None where the knots are one
        configuration (a hold). ``first``: the path's knot index of ``q[0]`` (for the path check)."""
        if q.shape[0] < 2:
            return None
        idx = np.arange(q.shape[0], dtype=float) + (0 if first is None else first)
        mode = self.cfg.path_parameter
        if t_knots is not None and np.all(np.diff(t_knots) > 0) and mode != "chord":
            s = (t_knots - t_knots[0]) / (t_knots[-1] - t_knots[0])
            if mode == "blend":
                # a repeated knot (a hold the plan kept at a boundary) has no geometry, and between two
                # copies of one point a cubic loops within a tiny parameter step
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
        return self._within_limits(q, s, idx if first is not None else None)

    def _within_limits(self, q: np.ndarray, s: np.ndarray, idx: np.ndarray | None = None,
                       rounds: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """Knots ``(q, s)`` whose cubic through them stays inside the joint position limits and, with a
        path check (:func:`retime`'s ``path_check``) and ``idx`` (the path's knot index of each knot,
        fractional for added ones), no closer to the objects than the joint-space chords between the
        knots, which the transfer checked.

        A cubic through large joint steps overshoots between knots: a Transport plan with its knots
        inside the limits (by the problem's margin) swung joint 4 0.1 rad past its limit between two of
        them, and the simulated arm hit the stop (tracking error 0.24 rad, 3.8x the joint torque); in a
        cluttered layout the cubic of a transport took link 6 3.4 mm into a cereal box that the
        chords and knots cleared by the clearance, and the simulated arm knocked it over. In every knot
        interval where the cubic leaves the limits, or comes too close to an object (the check's margin
        negative) and closer than the chord does, the joint-space midpoint of the interval (inside the
        limits, as both its knots are) becomes a knot; repeated until the cubic keeps both or ``rounds``
        run out (the 1 kHz verification then reports the limits)."""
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
            near = np.zeros_like(bad)
            if check is not None:
                k = np.repeat(np.floor(idx[:-1] + 1e-9).astype(int), u.size)
                chord = q[:-1, None, :] + u[None, :, None] * (q[1:] - q[:-1])[:, None, :]
                m_c = np.asarray(check(x.reshape(-1, 7), k), float).reshape(bad.size, u.size).min(axis=1)
                m_l = np.asarray(check(chord.reshape(-1, 7), k), float).reshape(bad.size, u.size).min(axis=1)
                near = (m_c < 0.0) & (m_c < m_l - 1e-3)
            if not (bad | near).any():
                break
            iv = np.flatnonzero(bad | near)
            q = np.insert(q, iv + 1, 0.5 * (q[iv] + q[iv + 1]), axis=0)
            s = np.insert(s, iv + 1, 0.5 * (s[iv] + s[iv + 1]))
            if idx is not None:
                idx = np.insert(idx, iv + 1, 0.5 * (idx[iv] + idx[iv + 1]))
            logger.info("retiming: %d knot interval(s) left the joint limits, %d came closer to an object "
                        "than their chord; midpoints added", int(bad.sum()), int((near & ~bad).sum()))
        return q, s

    def _grid(self, s: np.ndarray) -> np.ndarray:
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
        """Duration Drake's Toppra finds on the path :meth:`toppra` times (its knots and parameter,
        ``t_knots`` as there), with the same kinematic limits."""
        try:
            from pydrake.multibody.optimization import Toppra
            from pydrake.trajectories import PiecewisePolynomial

            from tbbf_planner.robot import build_panda_plant

            if not hasattr(self, "_drake_plant"):
                self._drake_plant = build_panda_plant(with_scene_graph=False).plant
            plant = self._drake_plant
            # the path this planner's TOPPRA times: the same knots and parameter (with the midpoints that
            # keep the cubic inside the joint limits), not-a-knot ends (Drake's default without end
            # derivatives; clamped q' = 0 ends left a grid point next to the end with s-dot 4e-9, and
            # Drake's Toppra then returned 1.1e6 s for a 1-s transport) and the same grid
            knots = self._path_knots(q, t_knots, first)
            if knots is None:
                return 0.0
            q, s = knots
            nq = plant.num_positions()
            Q = np.zeros((nq, q.shape[0]))
            Q[:7] = q.T
            Q[7:] = 0.04 if nq > 7 else 0.0
            pp = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(s, Q, False)
            tp = Toppra(pp, plant, self._grid(s))
            big = np.full(nq - 7, 1e3)
            tp.AddJointVelocityLimit(np.r_[-self.vmax * vscale, -big], np.r_[self.vmax * vscale, big])
            tp.AddJointAccelerationLimit(np.r_[-self.amax, -big], np.r_[self.amax, big])
            res = tp.SolvePathParameterization()
            if res is None:
                return None
            T = float(res.end_time() - res.start_time())
            return T if math.isfinite(T) else None
        except Exception as exc:  # noqa: BLE001 - the cross-check is informative only
            logger.info("Drake Toppra cross-check failed: %s", exc)
            return None

    # -- Ruckig rest-to-rest
    def ruckig(self, q0: np.ndarray, q1: np.ndarray, vscale: float):
        from ruckig import InputParameter, Result, Ruckig, Trajectory

        inp = InputParameter(7)
        inp.current_position, inp.current_velocity, inp.current_acceleration = q0.tolist(), [0.0] * 7, [0.0] * 7
        inp.target_position, inp.target_velocity, inp.target_acceleration = q1.tolist(), [0.0] * 7, [0.0] * 7
        inp.max_velocity = (self.vmax * vscale).tolist()
        inp.max_acceleration = self.amax.tolist()
        inp.max_jerk = self.jmax.tolist()
        traj = Trajectory(7)
        res = Ruckig(7).calculate(inp, traj)
        if res not in (Result.Working, Result.Finished):
            raise _PieceError(f"Ruckig failed ({res})")
        T = float(traj.duration)

        def f(t):
            out = [traj.at_time(float(x)) for x in np.atleast_1d(t)]
            return (np.array([o[0] for o in out]), np.array([o[1] for o in out]), np.array([o[2] for o in out]))

        return f, T

    # -- verification
    def verify(self, piece: _Piece, payload_w: np.ndarray) -> dict[str, float]:
        T = piece.duration * piece.scale
        if T <= 0:
            return {"position": 0.0, "velocity": 0.0, "acceleration": 0.0, "jerk": 0.0, "torque": 0.0}
        dt = 1.0 / self.cfg.verify_rate_hz
        t = np.arange(0.0, T + 0.5 * dt, dt)
        t[-1] = min(t[-1], T)
        q, dq, ddq = piece.eval(t)
        jerk = np.gradient(ddq, t, axis=0) if t.size > 2 else np.zeros_like(ddq)
        stride = max(1, t.size // 400)  # torque: inverse dynamics on a subsample (it is smooth)
        tau = np.array([self.kin.inverse_dynamics(q[i], dq[i], ddq[i]) -
                        (self.kin.jacobian(q[i]).T @ payload_w if np.any(payload_w) else 0.0)
                        for i in range(0, t.size, stride)])
        lo, hi = np.asarray(self.lim.q_min), np.asarray(self.lim.q_max)
        return {
            # 1 at a position limit: |q - mid-range| / half-range
            "position": float((np.abs(q - 0.5 * (hi + lo)) / (0.5 * (hi - lo))).max()),
            "velocity": float((np.abs(dq) / self.lim.dq_max).max()),
            "acceleration": float((np.abs(ddq) / self.lim.ddq_max).max()),
            "jerk": float((np.abs(jerk) / self.lim.dddq_max).max()),
            "torque": float((np.abs(tau) / self.lim.tau_max).max()),
        }


class _PieceError(RuntimeError):
    pass


def _use_contact_wrench(path: JointPath, pieces: list, starts: list, t_out: np.ndarray, piece_of: np.ndarray,
                        cfg: TimingConfig) -> np.ndarray:
    """The contact part of the demonstrated wrench during each Use piece, on the output samples.

    The recorded wrench also holds the payload's weight and the sensor's bias; both are what it reads
    just before the tool touches, so the contact part is the wrench minus its value at the piece's
    start (the tool is in the air there: the labelled start of the segment, or the piece's if earlier),
    low-passed over ``contact_filter_s`` and zeroed below
    ``contact_force_min`` N.
    """
    from scipy.ndimage import gaussian_filter1d

    W = np.zeros((t_out.size, 6))
    dt = 1.0 / cfg.output_rate_hz
    for j, p in enumerate(pieces):
        if p.seg.therblig is not Therblig.USE or p.method != "demo-timing":
            continue
        a, b = p.knots
        tk = (path.t_demo[a:b + 1] - path.t_demo[a]) / cfg.use_speed_scale * p.scale
        # the baseline is the wrench at the labelled start of the segment or the piece's start, whichever
        # comes first: a boundary moved to a slow knot can sit in the press itself (the tool slows down
        # as it meets the surface), where subtracting the wrench would remove part of the contact
        wk = path.wrench_W[a:b + 1] - path.wrench_W[min(a, p.seg.start)]
        m = piece_of == j
        if not m.any() or tk[-1] <= 0:
            continue
        ts = t_out[m] - starts[j]
        w = np.stack([np.interp(ts, tk, wk[:, c]) for c in range(6)], 1)
        w = gaussian_filter1d(w, max(cfg.contact_filter_s / dt, 1e-3), axis=0, mode="nearest")
        w[np.linalg.norm(w[:, :3], axis=1) < cfg.contact_force_min] = 0.0
        W[m] = w
    return W


def _events_by_segment(path: JointPath) -> dict[int, GripperEvent]:
    """Which segment each gripper event ends: the Grasp (close) or Release (open) segment whose knot
    range holds the event's knot (its last knot or the next segment's first), else the segment holding it."""
    out: dict[int, GripperEvent] = {}
    want = {"close": Therblig.GRASP, "open": Therblig.RELEASE}
    for e in path.events:
        at = int(round(e.at))
        cands = [j for j, s in enumerate(path.segments) if s.start <= at <= s.stop]
        pref = [j for j in cands if path.segments[j].therblig is want[e.action]]
        if pref or cands:
            out[(pref or cands)[0]] = e
    return out


def _rest_boundaries(path: JointPath, window: int) -> dict[int, int]:
    """Move each segment boundary to the slowest knot (in demonstration timing) within ``window``
    knots, so that every piece starts and ends where the demonstrated arm was (nearly) at rest.

    Labelled boundaries come from an annotator or a segmenter and may sit a few frames into a
    motion; a rest-to-rest piece planned from there would have to stop the arm abruptly.

    A boundary at a gripper event (the knot of a close or open event, or the one after it) may move
    back but not past the event's knot: the event is timed at its piece's end. Moved three knots into
    the Transport after a leaning grasp, the fingers closed where the hand had left the block by 24 cm.
    """
    q, t = path.q, path.t_demo
    n = q.shape[0]
    speed = np.full(n, np.inf)
    if n >= 3:
        dt = np.maximum(t[2:] - t[:-2], 1e-9)
        speed[1:-1] = np.linalg.norm(q[2:] - q[:-2], axis=1) / dt
    out: dict[int, int] = {}
    starts = [s.start for s in path.segments] + [n]
    # a boundary at an event's knot or just after it (the event on its segment's last knot) may move
    # back, not past the event's knot
    pinned = {int(round(e.at)) + d: int(round(e.at)) for e in path.events for d in (0, 1)}
    prev = starts[0]
    for j in range(1, len(starts) - 1):
        b = starts[j]
        # every piece keeps at least one knot interval: never reach the previous (moved) boundary
        lo = max(prev + 1, starts[j - 1] + 1, b - window)
        hi = min(starts[j + 1] - 1, b + window, pinned.get(b, n))
        if lo > hi:
            continue
        cand = np.arange(lo, hi + 1)
        out[b] = int(cand[np.argmin(speed[cand])])
        prev = out[b]
    return out


def _payload_wrench(path: JointPath, seg: Segment, masses: dict[str, float] | None, held: str | None) -> np.ndarray:
    """External wrench on the hand during a transport: the held payload's weight at the TCP."""
    if held is None or not masses or held not in masses:
        return np.zeros(6)
    return np.array([0.0, 0.0, -masses[held] * GRAVITY, 0.0, 0.0, 0.0])


def retime(path: JointPath, *, config: TimingConfig | None = None, kin=None, limits=None,
           payload_masses: dict[str, float] | None = None, path_check=None) -> TimingResult:
    """Time-parameterise ``path`` (see the module docstring for the per-therblig rules).

    Args:
        path: the joint knots, their segments and gripper events.
        config: retiming knobs.
        kin: a :class:`tbbf_planner.robot.PandaKinematics` (built when None).
        limits: a :class:`tbbf_planner.robot.PandaLimits` (the kinematics' limits when None).
        payload_masses: kg per object name, for the torque limits while an object is held.
        path_check: optional ``path_check(Q (M, 7), knot (M,)) -> (M,)`` m, a clearance margin
            (negative: too close) of configurations lying in the knot intervals that start at ``knot``
            (:func:`tbbf_planner.pipeline.run_problem` passes the transfer's clearance families). Where
            the cubic of a TOPPRA piece comes closer than its joint-space chord and the margin is
            negative, the interval gets a midpoint knot (:meth:`_Retimer._within_limits`).

    Returns:
        :class:`TimingResult`; a failure is a status with a message, not an exception.
    """
    t_start = time.perf_counter()
    cfg = config or TimingConfig()
    path.validate()
    if kin is None:
        from tbbf_planner.robot import PandaKinematics

        kin = PandaKinematics()
    lim = limits or kin.limits
    rt = _Retimer(path, cfg, kin, lim, path_check)
    event_after = _events_by_segment(path)
    pieces: list[_Piece] = []
    wrenches: list[np.ndarray] = []
    held: str | None = None
    status = TimingStatus.OK
    notes: list[str] = []
    n = path.n_knots
    bounds = _rest_boundaries(path, cfg.boundary_window)
    for i, seg in enumerate(path.segments):
        a = bounds.get(seg.start, seg.start)
        b = bounds.get(seg.stop, seg.stop) if i + 1 < len(path.segments) else n - 1
        b = min(b, n - 1)
        q = path.q[a:b + 1]
        w = _payload_wrench(path, seg, payload_masses, held)
        try:
            if seg.therblig in _DEMO_TIMED:
                scale = cfg.use_speed_scale if seg.therblig is Therblig.USE else 1.0
                f, T = _demo_timed(q, path.t_demo[a:b + 1], scale)
                piece = _Piece(seg, "demo-timing", T, f)
            elif seg.therblig in _APPROACH:
                f, T = rt.ruckig(q[0], q[-1], cfg.approach_speed_fraction)
                piece = _Piece(seg, "ruckig", T, f)
                # straight joint line vs the planned Cartesian piece
                ts = np.linspace(0, T, 25)
                X_lin = kin.fk_batch(f(ts)[0])
                X_plan = kin.fk_batch(q)
                dev = max(float(np.min(np.linalg.norm(X_plan[:, :3, 3] - p, axis=1))) for p in X_lin[:, :3, 3])
                if dev > cfg.approach_path_tolerance and q.shape[0] > 2:
                    f, T = rt.toppra(q, cfg.approach_speed_fraction, w, path.t_demo[a:b + 1], a)
                    piece = _Piece(seg, "toppra", T, f, note=f"Ruckig line deviated {dev * 1e3:.1f} mm")
            else:
                f, T = rt.toppra(q, 1.0, w, path.t_demo[a:b + 1], a)
                piece = _Piece(seg, "toppra", T, f)
                if cfg.cross_check_drake:
                    piece.drake_duration = rt.drake_toppra(q, 1.0, path.t_demo[a:b + 1], a)
        except (_PieceError, ValueError, RuntimeError) as exc:  # toppra/ruckig raise plain errors
            msg = f"segment {i} ({seg.therblig.code}): {exc}"
            return TimingResult(TimingStatus.FAILED, None, message=msg, solve_time=time.perf_counter() - t_start)
        # verify and, where needed, slow the piece uniformly
        for _ in range(6):
            r = rt.verify(piece, w)
            # torque: only over the datasheet limit (Ruckig's pieces know no torque, and a short
            # time-optimal Grasp approach at 0.9 of the acceleration limit can exceed it); slowing by k
            # divides the inertial part by k^2, the static part stays, so this iterates
            k_tau = math.sqrt(r["torque"] / cfg.torque_fraction) if r["torque"] > 1.0 else 1.0
            k = max(r["velocity"] / cfg.velocity_fraction, math.sqrt(r["acceleration"] / cfg.acceleration_fraction),
                    (r["jerk"] / cfg.jerk_fraction) ** (1 / 3), k_tau, 1.0)
            if k <= 1.0 + 1e-9:
                break
            piece.scale *= k * 1.002
            if seg.therblig in _DEMO_TIMED and seg.therblig is not Therblig.REST:
                status = TimingStatus.LIMITS_SLOWED
                notes.append(f"segment {i} ({seg.therblig.code}) slowed by {piece.scale:.2f}x to respect limits")
        if piece.scale > cfg.slowdown_warning:
            fam = max((k for k in r if k != "position"), key=lambda k: r[k] / getattr(cfg, f"{k}_fraction"))
            notes.append(f"segment {i} ({seg.therblig.code}) {piece.method} piece slowed {piece.scale:.1f}x "
                         f"by the 1 kHz check ({fam} limit): its path bends sharply between knots")
            logger.warning(notes[-1])
        piece.demo_span = float(path.t_demo[b] - path.t_demo[a])
        piece.knots = (a, b)
        pieces.append(piece)
        wrenches.append(w)
        # the arm stops while the gripper acts
        if i in event_after or (i + 1 < len(path.segments) and seg.therblig in _APPROACH):
            ev = event_after.get(i)
            pieces.append(_Piece(seg, "gripper-dwell", cfg.gripper_dwell, _hold(path.q[b], cfg.gripper_dwell),
                                 note=f"{ev.action} on {ev.obj}" if ev else "dwell"))
            wrenches.append(w)
            if ev is not None:
                held = ev.obj if ev.action == "close" else None

    # assemble: output samples, segments in sample indices, events in time
    t0 = 0.0
    starts = []
    for p in pieces:
        starts.append(t0)
        t0 += p.duration * p.scale
    total = t0
    dt = 1.0 / cfg.output_rate_hz
    t_out = np.arange(0.0, total + 0.5 * dt, dt)
    if t_out[-1] < total - 1e-9:
        t_out = np.append(t_out, total)
    t_out[-1] = total
    Q = np.empty((t_out.size, 7))
    DQ = np.empty_like(Q)
    DDQ = np.empty_like(Q)
    seg_of = np.empty(t_out.size, dtype=np.int64)
    seg_index = {id(s): j for j, s in enumerate(path.segments)}
    piece_of = np.clip(np.searchsorted(np.array(starts), t_out, side="right") - 1, 0, len(pieces) - 1)
    for j, p in enumerate(pieces):
        m = piece_of == j
        if m.any():
            Q[m], DQ[m], DDQ[m] = p.eval(t_out[m] - starts[j])
            seg_of[m] = seg_index[id(p.seg)]
    new_segs = []
    for j, s in enumerate(path.segments):
        idx = np.flatnonzero(seg_of == j)
        if idx.size:
            new_segs.append(Segment(s.therblig, int(idx[0]), int(idx[-1]) + 1, s.obj))
    events = []
    for j, p in enumerate(pieces):
        if p.method == "gripper-dwell" and p.note.split(" ")[0] in ("close", "open"):
            action, _, obj = p.note.split(" ", 2)
            events.append(GripperEvent(starts[j], action, obj))
    verification = []
    for j, p in enumerate(pieces):
        if p.method == "gripper-dwell":
            continue
        r = rt.verify(p, wrenches[j])
        for fam, ratio in r.items():
            verification.append({"segment": seg_index[id(p.seg)], "therblig": p.seg.therblig.code, "family": fam,
                                 "max_ratio": ratio, "satisfied": ratio <= 1.0 + cfg.tolerance})
    if any(not v["satisfied"] and v["family"] != "torque" for v in verification):
        status = TimingStatus.FAILED
        notes.append("a kinematic limit is still exceeded after retiming")
    if any(not v["satisfied"] and v["family"] == "torque" for v in verification):
        status = TimingStatus.FAILED
        notes.append("a joint torque limit is exceeded (payload or dynamics too demanding)")
    # cross-check on the transport pieces: this TOPPRA (before the verification slow-down) vs Drake's
    transports = [p for p in pieces if p.method == "toppra" and p.seg.therblig not in _APPROACH]
    tp = sum(p.duration for p in transports) if transports else None
    dk = None
    if transports and all(p.drake_duration is not None for p in transports):
        dk = sum(p.drake_duration for p in transports)
    piece_table = [{"segment": seg_index[id(p.seg)], "therblig": p.seg.therblig.code, "method": p.method,
                    "start_s": starts[j], "duration_s": p.duration * p.scale, "slowdown": p.scale,
                    "drake_toppra_s": p.drake_duration, "demo_span_s": p.demo_span, "note": p.note}
                   for j, p in enumerate(pieces)]
    W = _use_contact_wrench(path, pieces, starts, t_out, piece_of, cfg) if path.wrench_W is not None else None
    traj = TimedTrajectory(t=t_out, q=Q, dq=DQ, ddq=DDQ, segment=seg_of, segments=tuple(new_segs),
                           events=tuple(events), wrench_W=W,
                           meta={"method": "toppra+ruckig", "config": {k: v for k, v in cfg.__dict__.items()},
                                 "pieces": piece_table}).validate()
    return TimingResult(status, traj, verification, piece_table, total, dk, tp, time.perf_counter() - t_start,
                        "; ".join(notes))
