"""The admittance force loop of planned contact, a Drake ``LeafSystem`` (:class:`ForceLoop`).

Imported only when a simulation is built (it imports pydrake).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.framework import LeafSystem

from tbbf_planner.robot import PandaKinematics
from tbbf_planner.sim.config import ForceConfig
from tbbf_planner.sim.contacts import BodyLabels, env_force_on_robot
from tbbf_planner.therbligs import Therblig

__all__ = ["ForceLoop"]

_UP = np.array([0.0, 0.0, 1.0])


def _sliding(F_k: np.ndarray, on_k: np.ndarray, ratio: float) -> np.ndarray:
    """Per sample, whether it lies in a planned contact (a run of ``on_k``) whose planned tangential force
    reaches ``ratio`` times its normal force (the world's z) somewhere: a stroke, not a press."""
    out = np.zeros(on_k.size, dtype=bool)
    edges = np.flatnonzero(np.diff(np.r_[0, on_k.astype(np.int8), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        tang = float(np.linalg.norm(F_k[a:b, :2], axis=1).max())
        out[a:b] = tang >= ratio * max(float(np.abs(F_k[a:b, 2]).max()), 1e-9)
    return out


def _with_friction(w: np.ndarray, f_t: np.ndarray) -> np.ndarray:
    """The planned contact wrench ``w`` ``[f; tau]`` at the TCP with its tangential force (across the
    surface normal, the world's z) replaced by ``f_t``, applied where the planned force's line of action
    passes nearest the TCP's vertical (a tool's contact lies below the TCP): its moment follows the
    force."""
    f, tau = w[:3], w[3:]
    r = np.cross(f, tau) / max(float(f @ f), 1e-9)  # the line of action's point nearest the TCP
    f_xy = float(f[:2] @ f[:2])
    if f_xy > 1e-9:  # along the line, to the point nearest the TCP's vertical
        r = r - (float(r[:2] @ f[:2]) / f_xy) * f
    f_new = np.r_[f_t[0], f_t[1], f[2]]
    return np.r_[f_new, tau + np.cross(r, f_new - f)]


class ForceLoop(LeafSystem):
    """Admittance force loop of a contact phase: it moves the arm's set-point along the surface normal
    (or the planned force's direction) until the measured contact force is the planned one.

    While the plan expects contact (``|f_plan(t)| > threshold``, ``f_plan`` the force part of
    ``TimedTrajectory.wrench_W``: the force of the environment on the hand), it measures the
    (low-passed) contact force ``f`` of the environment on the hand and the held object, and integrates
    the error of its component along ``n``: ``ż = admittance (e + lead_s ė)`` (m/s, clamped to
    ``±speed``), ``e = F - n·f`` and, in a press (a contact that does not slide, ``slide_min``), ``ė`` its
    rate (the plan's less the filtered force's; 0 in a stroke; in a press on a soft contact the
    admittance is raised to keep the loop's bandwidth at ``press_bandwidth``),
    ``z`` in ``[-offset_max, offset_max]``; with ``ForceConfig.along`` "normal" ``n`` is the surface
    normal (the world's z) and ``F = f_plan·n``, with "plan" ``n = f_plan / |f_plan|`` and
    ``F = |f_plan|``. Beside this integral action, ``force_gain`` ``k`` adds ``-J(q_plan)ᵀ [k (F - n·f) n; 0]``
    to the torques (proportional force feedback on the unfiltered measurement, at most ``F`` either way:
    a spike of a stiff contact does not throw the arm off; only once the feed-forward has ramped in, so
    that the touch-down of a press is not pushed on twice). The set-point of the joint
    controllers moves by ``Δq = J(q_plan)⁺ [-z n; 0]`` (damped least squares): pushing into the surface
    while the force is short of the plan, backing off while it is over. Without measured contact
    (``n·f < contact_min``) it searches at ``search`` times the top speed. Outside contact ``z`` returns
    to 0 at ``speed``. In a guarded phase (Grasp, Release, a Use without planned force) the upward
    support force is kept below ``guard`` by lifting the set-point. A position offset instead of an
    extra torque keeps the loop independent of the joint stiffness, as a Panda's force task is commonly
    run: an admittance outer loop on an impedance-controlled arm. All parameters are those of
    :class:`~tbbf_planner.sim.config.ForceConfig`.

    Discrete, every ``max(period, time_step)`` s: deterministic. Inputs: the plant's state (``nx``) and
    its ``ContactResults``. Outputs: ``dx_desired`` ``[Δq; 0]`` (14), added to the desired state
    ``[q; dq]``, and ``tau_feedforward`` (7), the share of the contact feed-forward ``-J(q_plan)ᵀw`` that
    the measured contact lets in (zeros without ``tau_ff``): ``w`` the planned wrench (``tau_ff``, its
    trajectory) or, with ``friction_ff`` "measured", the planned wrench with its tangential force
    replaced by the measured one on the planned force's line of action, plus the proportional force.

    ``held`` (the held object's name) and ``labels`` (:class:`~tbbf_planner.sim.contacts.BodyLabels`)
    are set by the run loop and the diagram builder.
    """

    def __init__(self, traj, cfg: ForceConfig, time_step: float, nx: int, tau_ff=None) -> None:
        super().__init__()
        self.kin = PandaKinematics()
        self.traj = traj
        self.t_k = np.asarray(traj.t, dtype=float)
        self.F_k = np.asarray(traj.wrench_W, dtype=float)[:, :3]
        self.on_k = np.linalg.norm(self.F_k, axis=1) > cfg.threshold
        self.slide_k = _sliding(self.F_k, self.on_k, cfg.slide_min)
        # guarded samples: Grasp, Release and contact-free Use (the hand or a held object meets a
        # surface by plan, without a planned force)
        codes = np.array([traj.segments[int(i)].therblig for i in np.asarray(traj.segment)], dtype=object)
        self.guard_k = np.isin(codes, [Therblig.GRASP, Therblig.RELEASE, Therblig.USE]) & ~self.on_k
        if cfg.guard is None:
            self.guard_k[:] = False
        self.cfg = cfg
        self.held = ""
        self.labels = BodyLabels({}, {}, {})
        self.dt = max(cfg.period, time_step)
        self.DeclareVectorInputPort("state", nx)
        self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
        # [z (m), filtered measured force along n (N), n (3), feed-forward share s (0..1),
        #  contact latched (0; 1 a press, 2 a stroke, ForceConfig.hold_stroke), planned TCP position at
        #  the contact p0 (3, m), filtered measured
        #  tangential force (3, N), the force loop's proportional force (N, along n)]
        self.xd = self.DeclareDiscreteState(14)
        self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._update)
        # dx_desired reads the plan at the context's time (J(q_plan(t)), the dropped normal motion): it
        # depends on time too, or a value cached at one time would be reused at a later step
        self.DeclareVectorOutputPort("dx_desired", 14, self._out,
                                     {self.discrete_state_ticket(self.xd), self.time_ticket()})
        self.tau_ff = tau_ff
        self.W_k = np.asarray(traj.wrench_W, dtype=float)
        # per knot interval, the planned wrench's slope: _wrench interpolates all six components at once
        self._slope_k = np.diff(self.W_k, axis=0) / np.diff(self.t_k)[:, None]
        self._memo_t: float | None = None  # the time of the plan sample _at holds
        self._memo: list = [None, None, None]  # q_plan, J(q_plan), fk(q_plan) at _memo_t (lazily)
        self._k_plan = self._plan_stiffness() if cfg.soft_from_plan else None
        self.DeclareVectorOutputPort("tau_feedforward", 7, self._out_ff,
                                     {self.discrete_state_ticket(self.xd), self.time_ticket()})

    def _wrench(self, t: float) -> np.ndarray:
        """The planned wrench (6) at ``t``, linear between the knots and held beyond them: the same
        arithmetic as ``np.interp`` per component (bit for bit), with one search for all six."""
        j = int(np.searchsorted(self.t_k, t, side="right")) - 1
        if j < 0:
            return self.W_k[0].copy()
        if j >= self.t_k.size - 1 or self.t_k[j] == t:
            return self.W_k[j].copy()
        return self._slope_k[j] * (t - self.t_k[j]) + self.W_k[j]

    def _plan(self, t: float) -> tuple[np.ndarray, float]:
        f = self._wrench(t)[:3]
        return f, float(np.linalg.norm(f))

    def _at(self, t: float, what: int) -> np.ndarray:
        """The planned joint positions (``what`` 0), their Jacobian (1) or TCP pose (2, 4x4) at ``t``
        clamped to the plan. The outputs and the update ask for them at the same times (each step's, each
        logged sample's), so the last time's values are kept: a pure function of ``t``, computed once."""
        t = float(np.clip(t, self.t_k[0], self.t_k[-1]))
        memo = self._memo
        if t != self._memo_t:
            memo[0], memo[1], memo[2] = self.traj.at(t)[0], None, None
            self._memo_t = t
        if memo[what] is None:
            memo[what] = self.kin.jacobian(memo[0]) if what == 1 else self.kin.fk(memo[0])
        return memo[what]

    def _measured(self, context) -> np.ndarray:
        return env_force_on_robot(self.get_input_port(1).Eval(context), self.labels, self.held)

    def _update(self, context, xd) -> None:
        cfg = self.cfg
        x = np.array(context.get_discrete_state(self.xd).get_value())
        z, f_f, n, share, latched, p0, f_t = x[0], x[1], x[2:5], x[5], x[6], x[7:10], x[10:13]
        self._fp = 0.0
        t = context.get_time()
        k = int(np.searchsorted(self.t_k, t))
        if z == 0.0 and share == 0.0 and latched == 0.0 and not np.any(n) and not self.on_k[max(k - 1, 0):k + 1].any() \
                and not self.guard_k[max(k - 1, 0):k + 1].any():
            return  # idle, and no planned contact or guarded phase around t: the state stays (fast path)
        f_plan, mag = self._plan(t)
        if mag <= cfg.threshold:
            # the planned contact is over: the next one starts without feed-forward, unlatched; the
            # dropped normal motion becomes part of the offset, which then returns to 0 smoothly
            if latched:
                z -= self._dropped(t, p0, latched) / max(float(n[2]), 0.5)
            share, latched, p0, f_t = 0.0, 0.0, np.zeros(3), np.zeros(3)
        guard = mag <= cfg.threshold and bool(self.guard_k[min(max(k - 1, 0), self.guard_k.size - 1)])
        if guard and (z == 0.0 or np.allclose(n, _UP)):
            z, f_f, n = self._guard_step(context, z, f_f)
        elif mag > cfg.threshold:
            if cfg.along == "normal":  # the surface's normal (the world's z) and the plan's force along it
                n_new, target = _UP, float(f_plan[2])
            else:
                n_new, target = f_plan / mag, mag
            z, f_f, n, share, latched, p0, f_t = self._contact_step(context, t, n_new, target, z, f_f, n,
                                                                    share, latched, p0, f_t)
        else:
            dz = cfg.speed * self.dt
            z = float(np.clip(0.0, z - dz, z + dz))
            f_f = 0.0
            if z == 0.0:
                n = np.zeros(3)
        x_new = np.empty(14)
        x_new[0], x_new[1], x_new[2:5], x_new[5], x_new[6] = z, f_f, n, share, latched
        x_new[7:10], x_new[10:13], x_new[13] = p0, f_t, self._fp
        xd.get_mutable_vector(self.xd).SetFromVector(x_new)

    def _guard_step(self, context, z: float, f_f: float) -> tuple[float, float, np.ndarray]:
        """Force guard: the upward support force of the environment on the hand and the held object is
        kept below ``guard`` by lifting the set-point (as an impedance-controlled arm yields when a
        placed object meets its surface a few millimetres early). Returns ``(z, f_f, n)``."""
        cfg, dt = self.cfg, self.dt
        dz = cfg.speed * dt
        a = dt / (cfg.filter_s + dt)
        f_f = f_f + a * (float(_UP @ self._measured(context)) - f_f)
        n = _UP
        if f_f > cfg.guard:
            z = float(max(z + max(cfg.admittance * (cfg.guard - f_f) * dt, -dz), -cfg.offset_max))
        elif f_f < 0.5 * cfg.guard:
            z = float(min(z + dz, 0.0))
        if z == 0.0 and f_f < 0.5 * cfg.guard:
            n, f_f = np.zeros(3), 0.0
        return z, f_f, n

    def _contact_step(self, context, t: float, n_new: np.ndarray, mag: float, z: float, f_f: float,
                      n: np.ndarray, share: float, latched: float, p0: np.ndarray, f_t: np.ndarray):
        """Planned contact along ``n_new`` with ``mag`` N: search for the surface until the measured force
        along ``n_new`` reaches ``contact_min``, then ramp the feed-forward in, latch the contact point
        (``hold_normal``) and move ``z`` by the force error; low-pass the measured force's tangential
        part ``f_t`` (across ``n_new``). Returns ``(z, f_f, n, share, latched, p0, f_t)``."""
        cfg, dt = self.cfg, self.dt
        dz = cfg.speed * dt
        a = dt / (cfg.filter_s + dt)
        f_m = self._measured(context)
        fn = float(n_new @ f_m)
        k = int(np.searchsorted(self.t_k, t))
        f_t = f_t + a * ((f_m - fn * n_new) - f_t)
        f_f_old = f_f
        f_f = fn if not np.any(n) else f_f + a * (fn - f_f)
        if f_f < cfg.contact_min and share == 0.0:  # no contact yet: search towards it
            z = max(z, min(z + cfg.search * dz, cfg.search_depth))
        else:
            if cfg.ff_ramp is not None:  # contact made: the feed-forward ramps in and stays
                share = min(1.0, share + dt / cfg.ff_ramp)
            if latched == 0.0 and cfg.hold_normal:  # 2: a stroke's, whose plan's normal motion is all dropped
                slide0 = bool(self.slide_k[max(k - 1, 0):k + 1].any())  # either end of t's knot interval
                latched, p0 = (2.0 if slide0 and cfg.hold_stroke else 1.0), self._p_plan(t)
            if f_f < cfg.contact_min:  # contact lost: search again
                z = max(z, min(z + cfg.search * dz, cfg.search_depth))
            else:
                slide = bool(self.slide_k[min(max(k - 1, 0), self.slide_k.size - 1)])
                if share >= 1.0 and slide:
                    self._fp = float(np.clip(cfg.force_gain * (mag - fn), -mag, mag))
                err = mag - f_f
                if cfg.lead_s > 0.0 and not slide:  # a press: the error predicted lead_s ahead
                    err += cfg.lead_s * ((mag - self._target(t - dt, n_new)) - (f_f - f_f_old)) / dt
                adm = cfg.admittance if slide or latched == 0.0 else self._press_admittance(t, z, f_f, n_new, p0)
                step = float(np.clip(adm * err * dt, -dz, dz))
                z = float(np.clip(z + step, -cfg.offset_max, cfg.offset_max))
        return z, f_f, n_new, share, latched, p0, f_t

    def _plan_stiffness(self) -> np.ndarray:
        """Per sample, N/m: the stiffness a planned press implies, its peak normal force over how far the
        planned TCP descends from the run's start to that peak (inf where it does not descend or in no run)."""
        k_out = np.full(self.on_k.size, np.inf)
        edges = np.flatnonzero(np.diff(np.r_[0, self.on_k.astype(np.int8), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            j = a + int(np.argmax(self.F_k[a:b, 2]))
            za = self.kin.fk(self.traj.q[a])[2, 3]
            zj = self.kin.fk(self.traj.q[j])[2, 3]
            drop = za - zj
            if drop > 1e-5:
                k_out[a:b] = float(self.F_k[j, 2]) / drop
        return k_out

    def _press_admittance(self, t: float, z: float, f_f: float, n: np.ndarray, p0: np.ndarray) -> float:
        """m/(N·s), the admittance of a latched press: ``ForceConfig.admittance``, or, with
        ``press_bandwidth`` ``ω``, ``ω / k`` where that is larger, ``k = f_f / d`` the contact's secant
        stiffness as the loop sees it (the filtered force per metre the set-point has moved into the
        surface along ``n`` since the latch at ``p0``), while ``d`` lies in ``soft_depth``, at most
        ``press_gain_max`` times the admittance: the loop's bandwidth ``admittance·k`` rises towards ``ω``
        on a soft contact (on a stiff one, where ``admittance·k`` exceeds ``ω``, the admittance is
        unchanged). With ``soft_from_plan``, before ``d`` reaches ``soft_depth[0]`` (the contact's stiffness
        not yet measured), ``k`` is the plan's own (:meth:`_plan_stiffness`), within the same bounds."""
        cfg = self.cfg
        if cfg.press_bandwidth is None or f_f <= 0.0:
            return cfg.admittance
        # the set-point is the plan, less the dropped motion down (hold_normal), less z along n
        d = z - float(n @ (self._p_plan(t) - p0)) - self._dropped(t, p0, 1.0) * float(n[2])
        if self._k_plan is not None and d < cfg.soft_depth[0]:  # not yet measured: the plan's own stiffness
            k = float(self._k_plan[min(int(np.searchsorted(self.t_k, t)), self._k_plan.size - 1)])
            return float(np.clip(cfg.press_bandwidth / k, cfg.admittance, cfg.press_gain_max * cfg.admittance))
        if not cfg.soft_depth[0] <= d <= cfg.soft_depth[1]:
            return cfg.admittance
        return float(np.clip(cfg.press_bandwidth * d / f_f, cfg.admittance, cfg.press_gain_max * cfg.admittance))

    def _target(self, t: float, n: np.ndarray) -> float:
        """N, the planned force the loop regulates at ``t`` along ``n`` (``ForceConfig.along``)."""
        f_plan, mag = self._plan(t)
        return float(f_plan @ n) if self.cfg.along == "normal" else mag

    def _p_plan(self, t: float) -> np.ndarray:
        return self._at(t, 2)[:3, 3].copy()

    def _dropped(self, t: float, p0: np.ndarray, latched: float) -> float:
        """m, how far the plan has moved down into the surface since the contact at ``p0`` (``latched``
        1: a press's, 0 if it moved up; 2: a stroke's, negative if it moved up)."""
        d = float(p0[2] - self._p_plan(t)[2])
        return d if latched == 2.0 else max(d, 0.0)

    def _out_ff(self, context, output) -> None:
        x = context.get_discrete_state(self.xd).get_value()
        share = float(x[5])
        if self.tau_ff is None or share == 0.0:
            output.SetFromVector(np.zeros(7))
            return
        t = context.get_time()
        fp = float(x[13])
        if (self.cfg.friction_ff != "measured" and fp == 0.0) or t > self.t_k[-1]:
            output.SetFromVector(share * np.asarray(self.tau_ff.value(t)).ravel())
            return
        w = self._wrench(t)
        if self.cfg.friction_ff == "measured" and self.slide_k[min(int(np.searchsorted(self.t_k, t)),
                                                                    self.slide_k.size - 1)]:
            w = _with_friction(w, np.asarray(x[10:13]))
        w[:3] += fp * np.asarray(x[2:5])  # the proportional force along n
        output.SetFromVector(-share * (self._at(t, 1).T @ w))

    def _out(self, context, output) -> None:
        x = context.get_discrete_state(self.xd).get_value()
        if (x[0] == 0.0 and x[6] == 0.0) or not np.any(x[2:5]):
            output.SetFromVector(np.zeros(14))
            return
        t = context.get_time()
        J = self._at(t, 1)
        n = np.asarray(x[2:5])
        dx = np.zeros(6)
        dx[:3] = -float(x[0]) * n
        if x[6] > 0.0:  # contact latched: drop the plan's motion down into the surface (a stroke's: up too)
            dx[2] += self._dropped(t, x[7:10], float(x[6]))
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), dx)
        out = np.zeros(14)
        out[:7] = dq
        output.SetFromVector(out)
