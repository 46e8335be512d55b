"""A grasp followed by a transport near the table: the retimed path must not take the closed hand (and
the object it holds) lower than the transfer's knots.

The knots are those of a paper-stamping transfer (a stamp grasped from the table, then carried to the
ink pad), rounded to 1e-5 rad: the Grasp's last knots descend 1 mm after a slower knot two knots before
the close, and the Transport's first step is short (0.1 s) before a long one (0.6 s, 6 cm sideways). A
close moved back to that slower knot, and a transport cubic left to swing below its first chord, take
the held stamp 5.7 mm below where it was grasped: in the simulation that presses it into the table with
about 110 N, and joint 6 reaches 1.22 of its torque limit, a load the timing's inverse dynamics (the
payload's weight only) does not model.
"""

import numpy as np
import pytest

from tbbf_planner.robot import PandaKinematics
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.timing import TimingConfig, TimingStatus, retime
from tbbf_planner.timing.segments import rest_boundaries
from tbbf_planner.trajectory import GripperEvent, JointPath

Q = np.array([
    [0.63142, 0.41332, 0.01677, -2.28927, -0.00810, 2.68258, 1.40620],
    [0.63132, 0.42341, 0.01903, -2.29111, -0.00983, 2.69867, 1.40763],
    [0.63081, 0.42266, 0.02186, -2.29395, -0.01176, 2.70283, 1.40697],
    [0.62871, 0.42331, 0.02329, -2.29286, -0.01246, 2.70517, 1.40709],
    [0.62593, 0.42111, 0.02325, -2.29584, -0.01319, 2.70612, 1.40788],
    [0.62386, 0.42143, 0.02323, -2.29799, -0.01394, 2.70861, 1.40936],
    [0.62335, 0.42263, 0.02317, -2.29729, -0.01419, 2.71051, 1.41008],
    [0.62291, 0.42511, 0.02413, -2.29538, -0.01395, 2.70455, 1.40996],
    [0.65749, 0.57996, 0.06618, -1.89279, -0.05964, 2.48888, 1.34395],
    [0.69744, 0.47995, 0.11287, -1.78471, -0.05736, 2.28871, 1.37442],
    [0.53812, 0.27945, 0.09240, -2.13737, -0.03207, 2.41524, 1.18836],
    [0.36108, 0.26727, 0.07036, -2.29346, -0.04604, 2.55867, 0.86789],
    [0.33553, 0.26765, 0.07483, -2.30443, -0.04434, 2.57389, 0.83321],
])
T_DEMO = np.array([8.6, 8.9, 9.2, 9.5, 9.8, 10.1, 10.2, 10.3, 10.9, 11.5, 12.1, 12.7, 12.9])
CLOSE = 6  # the transfer's close: the Grasp's last knot (its lowest)


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def _path() -> JointPath:
    segs = (Segment(Therblig.GRASP, 0, CLOSE + 1, "stamp"), Segment(Therblig.TRANSPORT_LOADED, CLOSE + 1, len(Q), "ink_pad"))
    seg = np.r_[np.zeros(CLOSE + 1, int), np.ones(len(Q) - CLOSE - 1, int)]
    return JointPath(q=Q, t_demo=T_DEMO, segment=seg, segments=segs, events=(GripperEvent(CLOSE, "close", "stamp"),))


def test_the_fingers_close_at_the_transfers_close_knot():
    """The Grasp/Transport boundary stays at the close's knot, although a slower knot lies two before it."""
    path = _path()
    assert rest_boundaries(path, 3)[CLOSE + 1] == CLOSE


def test_a_close_moves_back_only_to_where_the_hand_is_as_deep(kin):
    """With the kinematics, the transfer's close stays (every knot before it is shallower along the
    approach); a close labelled after the hand has lifted 3 cm (a demonstration's label a few frames into
    the lift) moves back to where the hand was down, and only with the kinematics to tell which is deeper."""
    assert rest_boundaries(_path(), 3, kin)[CLOSE + 1] == CLOSE
    late = CLOSE + 2
    segs = (Segment(Therblig.GRASP, 0, late + 1, "stamp"), Segment(Therblig.TRANSPORT_LOADED, late + 1, len(Q), "ink_pad"))
    seg = np.r_[np.zeros(late + 1, int), np.ones(len(Q) - late - 1, int)]
    path = JointPath(q=Q, t_demo=T_DEMO, segment=seg, segments=segs, events=(GripperEvent(late, "close", "stamp"),))
    moved = rest_boundaries(path, 3, kin)[late + 1]
    X = kin.fk_batch(Q[[moved, late]])
    assert moved < late and (X[0, :3, 3] - X[1, :3, 3]) @ X[1, :3, 2] > 0.02
    assert rest_boundaries(path, 3)[late + 1] == late


def test_the_closed_hand_goes_no_lower_than_the_knots(kin):
    """After the close, the timed TCP stays within the dip tolerance of the lowest knot that follows it."""
    cfg = TimingConfig(cross_check_drake=False)
    res = retime(_path(), config=cfg, kin=kin, payload_masses={"stamp": 0.15})
    assert res.status is TimingStatus.OK, res.message
    traj = res.trajectory
    (ev,) = traj.events
    q_close = traj.at(ev.at)[0]
    assert np.abs(q_close - Q[CLOSE]).max() < 1e-6  # closed where the transfer closes
    t = np.linspace(ev.at, float(traj.t[-1]), 4000)
    z = kin.fk_batch(traj.at(t)[0])[:, 2, 3]
    z_knots = kin.fk_batch(Q[CLOSE:])[:, 2, 3]
    assert z.min() >= z_knots.min() - cfg.dip_tolerance - 1e-4, (z.min(), z_knots.min())


def test_a_dip_in_the_air_is_left_alone(kin):
    """The dip check acts only near the table: with ``dip_height`` below these knots (as if they lay
    high above it) the cubic through them keeps its knots, no midpoints added."""
    from tbbf_planner.timing.toppra_piece import ToppraRetimer

    rt = ToppraRetimer(TimingConfig(cross_check_drake=False, dip_height=-0.5), kin, kin.limits)
    q = Q[CLOSE:]
    knots, _ = rt.path_knots(q, T_DEMO[CLOSE:])
    assert knots.shape[0] == q.shape[0]
    rt_low = ToppraRetimer(TimingConfig(cross_check_drake=False), kin, kin.limits)
    assert rt_low.path_knots(q, T_DEMO[CLOSE:])[0].shape[0] > q.shape[0]


def test_bad_dip_tolerance_is_named():
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError, match="dip_tolerance"):
        TimingConfig(dip_tolerance=0.0)


def test_the_simulated_lift_off_stays_within_the_torque_limits(kin):
    """The plan's torque check and the simulation agree at the lift-off: the stamp, grasped where the
    knots close on it, leaves the table without being pressed into it (joint torques within their
    limits, the table's push on the stamp far below the 110 N of a path that dips)."""
    from tbbf_planner.scene import ObjectSpec, Scene, SceneObject
    from tbbf_planner.sim.simulate import SimConfig, simulate

    res = retime(_path(), config=TimingConfig(cross_check_drake=False), kin=kin, payload_masses={"stamp": 0.15})
    traj = res.trajectory
    p = kin.fk(Q[CLOSE])[:3, 3]
    stamp = ObjectSpec("stamp", "cylinder", (0.025, 0.08), 0.15)
    scene = Scene(objects=(SceneObject(stamp, float(p[0]), float(p[1]), 0.0),))
    r = simulate(scene, traj, config=SimConfig(settle_time=0.2))
    (snap,) = r.metrics["weld_snap"]
    assert snap["welded"], snap
    torque = next(c for c in r.criteria if c.name == "joint_torque")
    assert torque.passed, torque
    lift = next(s for s in r.segments if s.therblig == "TL")
    assert lift.max_env_force < 40.0, lift
