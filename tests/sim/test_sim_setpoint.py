"""The tracking error under force control is measured to the set-point the arm was commanded.

A held block pressed with a planned 30 N onto the table, where the block is soft (0.15 MPa) and the press
posture, near the robot's base with the elbow folded, is nearly singular along the contact normal (the
regime of the Use strokes of board rolling and plate scrubbing that failed ``tracking_error`` with 0.06-0.09
rad on joint 5): the force loop moves the set-point a few millimetres down to reach the force, which is
about a tenth of a radian in the joints. The arm follows that set-point; the criterion judges the
following, ``metrics['setpoint_shift']`` reports the shift. An arm too weak to follow still fails.
About 15 s of Drake runs in all.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")

from tbbf_planner.robot import PandaKinematics  # noqa: E402
from tbbf_planner.sim import (ArmControlConfig, SimConfig, UseBand, default_criteria,  # noqa: E402
                              pick_place_example, simulate)

F = 30.0  # N, the planned press force
MODULUS = 1.5e5  # Pa, the block's hydroelastic modulus: about 4-5 mm of press depth at F
PLACE = (0.27, -0.08)  # m, the press spot: the posture is nearly singular along z there


@pytest.fixture(scope="module")
def press():
    """(scene, traj, criteria, Use interval) of the soft press."""
    ex = pick_place_example(place_xy=PLACE, move_time=0.6, hold_time=0.6, press_depth=0.004, press_time=3.0)
    a, b = ex.use_interval
    o = ex.scene.objects[0]
    soft = dataclasses.replace(o, spec=dataclasses.replace(o.spec, contact_modulus=MODULUS))
    scene = dataclasses.replace(ex.scene, objects=(soft,))
    W = np.zeros((ex.traj.t.size, 6))
    W[(ex.traj.t >= a) & (ex.traj.t < b), 2] = F  # the table pushes the held block up on the hand
    traj = dataclasses.replace(ex.traj, wrench_W=W)
    edge = 0.15 * (b - a)
    crit = dataclasses.replace(default_criteria(scene, traj), use_bands=(UseBand(a + edge, b - edge, F / 2, 1.5 * F, 0.9),))
    return scene, traj, crit, (a, b)


@pytest.fixture(scope="module")
def report(press):
    scene, traj, crit, _ = press
    return simulate(scene, traj, criteria=crit)


def _plan(traj, t):
    return np.asarray(traj.at(np.clip(t, traj.t[0], traj.t[-1]))[0], dtype=float)


def test_the_press_posture_is_nearly_singular_along_the_normal(press):
    _, traj, _, (a, b) = press
    kin = PandaKinematics()
    m = (traj.t >= a) & (traj.t < b)
    # joint motion per metre of vertical TCP motion (minimal norm, orientation kept): 2-4 rad/m at a
    # well-conditioned posture
    gain = max(float(np.linalg.norm(np.linalg.pinv(kin.jacobian(q)) @ [0, 0, 1, 0, 0, 0])) for q in traj.q[m])
    assert gain > 25.0


def test_tracking_is_measured_to_the_force_loops_setpoint(press, report):
    _, traj, _, (a, b) = press
    log = report.log
    assert report.criterion("use_force[0]").passed, report.criterion("use_force[0]").detail
    # the arm follows the set-point (plan plus the loop's shift) within the criterion's bound
    tr = report.criterion("tracking_error")
    assert tr.passed, tr.detail
    assert abs(tr.value - float(np.abs(log.q - log.q_des).max())) < 1e-12
    shift = report.metrics["setpoint_shift"]
    # the loop pressed a few millimetres deeper than the plan: a tenth of a radian in the joints
    assert 0.002 < shift["max_tcp_m"] < 0.008
    assert shift["max_rad"] > 0.06 and a <= shift["t"] <= b + 0.5
    q_plan = _plan(traj, log.t)
    moved = np.abs(log.q_des - q_plan).max(axis=1)
    assert abs(float(moved.max()) - shift["max_rad"]) < 1e-9
    assert np.all(moved[log.t < a - 0.5] == 0.0)  # before the press the set-point is the plan
    # the plan itself the arm leaves by more than the criterion's bound: the shift, not a tracking fault
    assert shift["to_plan_rad"] > tr.threshold
    assert abs(shift["to_plan_rad"] - float(np.abs(log.q - q_plan).max())) < 1e-12


def test_an_arm_too_weak_to_follow_the_setpoint_fails(press):
    scene, traj, crit, (a, b) = press
    stiff = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
    damp = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])
    weak = ArmControlConfig(kp=10.0, kd=2 * 10.0 ** 0.5, joint_stiffness=tuple(0.05 * stiff),
                            joint_damping=tuple(0.05 * damp))
    r = simulate(scene, traj, criteria=crit, config=SimConfig(arm=weak))
    tr = r.criterion("tracking_error")
    assert not tr.passed and tr.therblig == "U"
    assert r.metrics["setpoint_shift"]["max_rad"] > 0.0


def test_the_force_loops_setpoint_shift_follows_the_time(press):
    """``dx_desired`` reads the plan at the context's time: a value computed at one time is not reused at
    another (its cache depends on time), so logging it does not change the run."""
    from tbbf_planner.sim.config import ForceConfig
    from tbbf_planner.sim.force_loop import ForceLoop

    _, traj, _, (a, b) = press
    fl = ForceLoop(traj, ForceConfig(), 0.004, 32)
    ctx = fl.CreateDefaultContext()
    t1, t2 = a + 0.2 * (b - a), a + 0.5 * (b - a)
    x = np.zeros(14)
    x[0], x[2:5], x[6] = 0.003, (0.0, 0.0, 1.0), 1.0  # 3 mm down, the contact latched at t1's TCP
    x[7:10] = PandaKinematics().fk(_plan(traj, t1))[:3, 3]
    ctx.SetDiscreteState(x)

    def shift_at(t, c):
        c.SetTime(t)
        return np.asarray(fl.get_output_port(0).Eval(c))[:7].copy()

    first, later = shift_at(t1, ctx), shift_at(t2, ctx)
    fresh = fl.CreateDefaultContext()
    fresh.SetDiscreteState(x)
    assert np.abs(first - later).max() > 1e-4  # the plan moved between t1 and t2
    np.testing.assert_array_equal(later, shift_at(t2, fresh))


def test_shift_metrics_without_a_shift():
    from tbbf_planner.sim.simulate import shift_metrics

    t = np.arange(5) * 0.01
    q_plan = np.zeros((5, 7))
    q = q_plan.copy()
    q[3, 4] = -0.02
    m = shift_metrics(t, q, q_plan, np.zeros((5, 7)))
    assert m["max_rad"] == 0.0 and m["joint"] is None and m["max_tcp_m"] == 0.0
    assert m["to_plan_rad"] == 0.02 and m["to_plan_joint"] == 5 and m["to_plan_t"] == t[3]
