"""The force loop's response to a planned force ramp, without a Drake simulation.

The real :class:`~tbbf_planner.sim.force_loop.ForceLoop` is stepped at its own period against a
one-dimensional contact along the world's z: the hand, a mass on the arm's spring and damper about the
set-point (the plan at the surface plus the loop's offset ``z``), presses a surface of stiffness ``K_C``
that lies 0.3 mm below the plan; the contact feed-forward pushes with the loop's share of the planned
force. The arm is heavily damped, so that it follows its set-point slowly (as the simulated Panda does
under contact): an integral loop alone winds its offset up while the force lags on a short press's
ramp, and the force then overshoots the plan's peak where the ramp flattens (a stamp's inking, 12 N,
peaked 6-9 % over the plan in the simulation). A few seconds in all.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")

from tbbf_planner.sim.config import ForceConfig  # noqa: E402
from tbbf_planner.therbligs import Segment, Therblig  # noqa: E402
from tbbf_planner.trajectory import TimedTrajectory  # noqa: E402

K_C = 4000.0  # N/m, the surface: 3 mm deep at 12 N, as the stamp's ink pad
K_ARM, MASS, ZETA = 5000.0, 2.0, 4.0  # N/m, kg, damping ratio of the hand on its set-point
GAP = 0.0003  # m, the surface below the planned contact
H = 0.0005  # s, the plant's integration step
Q = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8)  # rad, a press posture (the plan holds it)


def _press(peak: float, rise: float, hold: float, fall: float = 0.6, t_on: float = 0.5) -> TimedTrajectory:
    """A Use whose planned force ``peak`` N (the environment on the hand, up) ramps in over ``rise`` s
    (raised cosine), holds ``hold`` s and ramps out over ``fall`` s."""
    t = np.arange(0.0, t_on + rise + hold + fall + 0.5, 0.01)
    up = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - t_on) / rise, 0.0, 1.0))
    down = 0.5 + 0.5 * np.cos(np.pi * np.clip((t - t_on - rise - hold) / fall, 0.0, 1.0))
    W = np.zeros((t.size, 6))
    W[:, 2] = peak * up * down
    q = np.tile(Q, (t.size, 1))
    zero = np.zeros_like(q)
    return TimedTrajectory(t, q, zero, zero, np.zeros(t.size, dtype=np.int64), (Segment(Therblig.USE, 0, t.size),),
                           wrench_W=W)


def _run(cfg: ForceConfig, traj: TimedTrajectory, k_c: float = K_C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, planned force, contact force)`` (s, N, N) of the press under the loop ``cfg`` on a surface of
    stiffness ``k_c`` N/m."""
    from tbbf_planner.sim.force_loop import ForceLoop

    loop = ForceLoop(traj, cfg, 0.004, 14)
    ctx = loop.CreateDefaultContext()
    xd = loop.AllocateDiscreteVariables()
    c = 2.0 * ZETA * np.sqrt(K_ARM * MASS)
    depth, speed = -GAP, 0.0  # m, m/s: the hand's depth below the surface
    loop._measured = lambda context: np.array([0.0, 0.0, k_c * max(depth, 0.0)])
    T, Fp, Fc = [], [], []
    t = 0.0
    while t < traj.t[-1]:
        ctx.SetTime(t)
        loop._update(ctx, xd)
        x = xd.get_vector(0).value().copy()
        ctx.SetDiscreteState(x)
        z, share = float(x[0]), float(x[5])
        f_plan = float(np.interp(t, traj.t, traj.wrench_W[:, 2]))
        for _ in range(int(round(loop.dt / H))):
            f_c = k_c * max(depth, 0.0)
            acc = (share * f_plan + K_ARM * (z - GAP - depth) - c * speed - f_c) / MASS
            speed += acc * H
            depth += speed * H
            T.append(t)
            Fp.append(f_plan)
            Fc.append(f_c)
            t += H
    return np.array(T), np.array(Fp), np.array(Fc)


def test_a_short_press_does_not_overshoot_the_planned_peak():
    """A 12-N press without a plateau: the contact force peaks within 2 % of the plan's peak, and
    reaches 80 % of it (a loop that never pushes fails too)."""
    _, Fp, Fc = _run(ForceConfig(), _press(12.0, 0.45, 0.0))
    assert Fc.max() <= 1.02 * Fp.max(), Fc.max() / Fp.max()
    assert Fc.max() >= 0.8 * Fp.max(), Fc.max() / Fp.max()


def test_a_held_press_settles_on_the_planned_force():
    """The same ramp held 1 s: the integral action brings the force to the plan (within 3 % over the
    last 0.3 s of the hold), without overshooting it by more than 2 %."""
    rise, hold, t_on = 0.45, 1.0, 0.5
    T, Fp, Fc = _run(ForceConfig(), _press(12.0, rise, hold, t_on=t_on))
    end = t_on + rise + hold
    late = (T > end - 0.3) & (T < end)
    assert np.abs(Fc[late] - 12.0).max() <= 0.03 * 12.0, (Fc[late].min(), Fc[late].max())
    assert Fc.max() <= 1.02 * 12.0, Fc.max()


def test_the_integral_loop_alone_overshoots_the_press():
    """The regime the test's plant stands for: without the lead (``lead_s`` 0) the held press peaks
    more than 4 % over the plan."""
    _, Fp, Fc = _run(dataclasses.replace(ForceConfig(), lead_s=0.0), _press(12.0, 0.45, 1.0))
    assert Fc.max() > 1.04 * Fp.max(), Fc.max() / Fp.max()


def test_a_press_into_a_soft_content_reaches_the_planned_force():
    """A 3-N dip into a soft content (800 N/m: a spoon in sugar, 0.2 MPa, sinks about 4 mm), held 0.5 s:
    with the loop's press bandwidth (capped at ``press_gain_max`` times the admittance) the force peaks
    within 8 % under to 5 % over the plan; the fixed admittance alone
    (``press_bandwidth`` None), whose bandwidth ``admittance·k`` is then 1.6/s, stays more than 15 %
    short (the loop the spoon's scoops had)."""
    traj = _press(3.0, 0.45, 0.5, fall=0.35)
    _, Fp, Fc = _run(ForceConfig(), traj, k_c=800.0)
    assert 0.92 <= Fc.max() / Fp.max() <= 1.05, Fc.max() / Fp.max()
    _, Fp, Fc = _run(ForceConfig(press_bandwidth=None), traj, k_c=800.0)
    assert Fc.max() < 0.85 * Fp.max(), Fc.max() / Fp.max()


def test_the_press_admittance_rises_only_on_a_soft_contact():
    """``ForceConfig.admittance`` outside ``soft_depth`` (the set-point's depth into the surface), and where
    the contact's stiffness ``k`` (force per set-point depth) gives ``admittance·k >= press_bandwidth``
    (12 N at 2 mm: 6 kN/m); ``press_bandwidth / k`` on a soft one (8 N at 4 mm: 2 kN/m), at most
    ``press_gain_max`` times the admittance (1 N at 4 mm); the fixed admittance with ``press_bandwidth``
    None."""
    from tbbf_planner.sim.force_loop import ForceLoop

    cfg = ForceConfig()
    traj = _press(12.0, 0.45, 0.3)  # a plan that holds its posture: the set-point's depth is the offset z
    loop = ForceLoop(traj, cfg, 0.004, 14)
    p0, up = loop._p_plan(1.0), np.array([0.0, 0.0, 1.0])
    assert loop._press_admittance(1.0, 0.0005, 3.0, up, p0) == cfg.admittance  # shallower than soft_depth
    assert loop._press_admittance(1.0, 0.002, 12.0, up, p0) == cfg.admittance  # stiff
    assert loop._press_admittance(1.0, 0.004, 8.0, up, p0) == pytest.approx(cfg.press_bandwidth * 0.004 / 8.0)
    assert loop._press_admittance(1.0, 0.004, 1.0, up, p0) == pytest.approx(cfg.press_gain_max * cfg.admittance)
    assert loop._press_admittance(1.0, 0.008, 3.0, up, p0) == cfg.admittance  # deeper than soft_depth's top
    fixed = ForceLoop(traj, dataclasses.replace(cfg, press_bandwidth=None), 0.004, 14)
    assert fixed._press_admittance(1.0, 0.004, 3.0, up, p0) == cfg.admittance


def test_a_scoops_drag_and_a_rolling_pin_press_a_sponge_slides():
    """The default ``slide_min`` (0.2) tells a stroke from a press by its planned tangential force: a
    scoop dragged through sugar (0.11-0.13 of its normal force in the spoon's plans) and a rolling pin
    (0.05 planned, up to 0.18 measured) press; a sponge (0.45) and a glued brick (0.3) slide."""
    from tbbf_planner.sim.force_loop import _sliding

    on = np.r_[np.zeros(5), np.ones(20), np.zeros(5)].astype(bool)
    for mu, slides in ((0.05, False), (0.125, False), (0.18, False), (0.3, True), (0.45, True)):
        F = np.zeros((on.size, 3))
        F[on, 2] = 3.0 * np.sin(np.linspace(0.1, 3.0, 20))
        F[on, 0] = mu * 3.0
        assert _sliding(F, on, ForceConfig().slide_min)[on].all() == slides, mu


@pytest.mark.parametrize(("kwargs", "field"), [({"soft_depth": (0.005, 0.001)}, "force.soft_depth"),
                                                ({"soft_depth": (0.001,)}, "force.soft_depth"),
                                                ({"press_gain_max": 0.0}, "force.press_gain_max"),
                                                ({"press_bandwidth": -1.0}, "force.press_bandwidth")])
def test_a_bad_press_bandwidth_setting_is_a_named_error(kwargs, field):
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError) as e:
        ForceConfig(**kwargs)
    assert e.value.field == field


def test_a_negative_lead_is_a_named_error():
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError, match="force.lead_s"):
        ForceConfig(lead_s=-0.1)


def test_the_plan_samples_are_those_of_the_trajectory_bit_for_bit():
    """The loop's one-search wrench interpolation is ``np.interp`` per component, and its kept plan
    sample is the trajectory's and the kinematics' own, at knots, between them, beyond both ends and when
    asked again after another time (no stale value)."""
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.sim.force_loop import ForceLoop

    rng = np.random.default_rng(7)
    traj = _press(12.0, 0.45, 0.3)
    t_k = np.asarray(traj.t)
    q = np.asarray(Q) + 0.05 * np.sin(np.outer(t_k, np.arange(1, 8)))  # a moving plan
    traj = TimedTrajectory(t_k, q, np.gradient(q, t_k, axis=0), np.zeros_like(q), traj.segment, traj.segments,
                           wrench_W=traj.wrench_W + rng.normal(0.0, 1.0, traj.wrench_W.shape))
    loop = ForceLoop(traj, ForceConfig(), 0.004, 14)
    kin = PandaKinematics()
    times = np.r_[t_k, rng.uniform(t_k[0] - 0.5, t_k[-1] + 0.5, 400), t_k[-1] + 1.0, t_k[0] - 1.0]
    for t in np.r_[times, times[::-1]]:
        ref = np.array([np.interp(t, t_k, traj.wrench_W[:, c]) for c in range(6)])
        assert np.array_equal(loop._wrench(float(t)), ref), t
        tc = float(np.clip(t, t_k[0], t_k[-1]))
        q_ref = traj.at(tc)[0]
        assert np.array_equal(loop._at(float(t), 1), kin.jacobian(q_ref)), t
        assert np.array_equal(loop._at(float(t), 2), kin.fk(q_ref)), t
        assert np.array_equal(loop._at(float(t), 0), q_ref), t


def _wandering_contact(f_t: float) -> TimedTrajectory:
    """A planned contact of 10 N down (and ``f_t`` N along x: a stroke when >= ``slide_min`` x 10 N)
    from 0.2 s to 1.8 s, while the planned TCP wanders up and down by 2 mm (a hand's tremor), from its lowest at the touch."""
    from tbbf_planner.robot import PandaKinematics

    kin = PandaKinematics()
    t = np.arange(0.0, 2.0, 0.01)
    J = kin.jacobian(np.asarray(Q))
    up = J.T @ np.linalg.solve(J @ J.T, np.r_[0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # rad per m of TCP rise
    q = np.asarray(Q) + np.outer(-0.002 * np.cos(2.0 * np.pi * 1.5 * (t - 0.2)), up)  # lowest at the touch
    W = np.zeros((t.size, 6))
    on = (t >= 0.2) & (t < 1.8)
    W[on, 0], W[on, 2] = f_t, 10.0
    zero = np.zeros_like(q)
    return TimedTrajectory(t, q, zero, zero, np.zeros(t.size, dtype=np.int64), (Segment(Therblig.USE, 0, t.size),),
                           wrench_W=W)


def _setpoint_heights(cfg: ForceConfig, traj: TimedTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, z, z_plan)``: the TCP height (m) of the joint set-point (the plan plus the loop's
    ``dx_desired``, to first order) and of the plan at each loop update, the contact measured at exactly
    the planned force."""
    from tbbf_planner.sim.force_loop import ForceLoop

    loop = ForceLoop(traj, cfg, 0.004, 14)
    ctx = loop.CreateDefaultContext()
    xd = loop.AllocateDiscreteVariables()
    T, Z, P = [], [], []
    for t in np.arange(0.0, traj.t[-1], loop.dt):
        ctx.SetTime(float(t))
        loop._measured = lambda context, t=t: np.asarray(loop._wrench(float(t))[:3])
        loop._update(ctx, xd)
        ctx.SetDiscreteState(xd.get_vector(0).value().copy())
        dq = loop.GetOutputPort("dx_desired").Eval(ctx)[:7]
        T.append(t)
        P.append(float(loop._at(float(t), 2)[2, 3]))
        Z.append(P[-1] + float((loop._at(float(t), 1) @ dq)[2]))
    return np.array(T), np.array(Z), np.array(P)


def test_a_strokes_setpoint_holds_its_height_through_the_plans_tremor():
    """In a stroke the set-point stays at the height where the contact was measured (``hold_stroke``):
    the plan's wander up is dropped as its wander down is; without it, and in a press, the set-point
    follows the plan up (by up to the 4 mm of the wander above the touch). Outside the contact it follows the plan."""
    stroke, press = _wandering_contact(5.0), _wandering_contact(0.0)
    for traj, cfg, held in ((stroke, ForceConfig(), True), (stroke, ForceConfig(hold_stroke=False), False),
                            (press, ForceConfig(), False)):
        t, z, z_plan = _setpoint_heights(cfg, traj)
        inside = (t > 0.25) & (t < 1.75)
        spread = float(np.ptp(z[inside]))
        if held:
            assert spread < 1e-4, spread
        else:
            assert spread > 3e-3, spread
        late = t > 1.95  # the offset has returned to 0: the set-point is the plan again
        assert np.abs(z[late] - z_plan[late]).max() < 1e-6
        assert np.abs(z[t < 0.15] - z_plan[t < 0.15]).max() < 1e-9
