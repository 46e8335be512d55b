"""Retiming invariants on demonstrations' own joint paths (seeded)."""

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.robot import PandaKinematics
from tbbf_planner.therbligs import Therblig
from tbbf_planner.timing import TimingConfig, TimingStatus, retime
from tbbf_planner.trajectory import JointPath, TimedTrajectory

LIMIT_TOL = 1.01  # the 1 % at 1 kHz


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


@pytest.fixture(scope="module")
def timed(kin):
    demo = generate_demonstration("cup_pouring", "sim", 4, kin=kin, config=GeneratorConfig(render_image=False))
    path = JointPath.from_demonstration(demo, stride=2)
    res = retime(path, kin=kin, payload_masses={"cup": 0.4})
    return demo, path, res


def _resample(traj: TimedTrajectory, rate=1000.0):
    t = np.arange(0.0, traj.duration, 1.0 / rate)
    return t, *traj.at(t)


def test_limits_hold_at_1khz(timed, kin):
    _, _, res = timed
    assert res.status is TimingStatus.OK, res.message
    lim = kin.limits
    for v in res.verification:
        assert v["max_ratio"] <= LIMIT_TOL, v
    # and independently, on the stored trajectory's own interpolation
    t, q, dq, ddq = _resample(res.trajectory)
    assert (q >= lim.q_min - 1e-6).all() and (q <= lim.q_max + 1e-6).all()
    assert (np.abs(dq) <= lim.dq_max * LIMIT_TOL).all()


def test_use_rest_delay_keep_their_demo_durations(timed):
    _, _, res = timed
    checked = 0
    for p in res.pieces:
        if p["therblig"] in ("U", "D", "R"):
            assert p["method"] == "demo-timing"
            assert p["duration_s"] == pytest.approx(p["demo_span_s"] * p["slowdown"], abs=1e-9)
            assert p["slowdown"] == 1.0  # the demonstration's Use timing is within the limits here
            checked += 1
    assert checked >= 3


def test_arm_stops_at_grasp_and_release(timed):
    _, _, res = timed
    traj = res.trajectory
    assert [e.action for e in traj.events] == ["close", "open"]
    for e in traj.events:
        _, dq, _ = traj.at(e.at + 0.01)
        assert np.abs(dq).max() < 1e-6  # still during the gripper dwell


def test_transports_are_faster_than_the_demo_and_cross_checked(timed):
    demo, path, res = timed
    assert 0 < res.duration < demo.duration
    assert res.toppra_duration is not None and res.drake_toppra_duration is not None
    # same path, same kinematic limits: the two TOPPRA implementations agree roughly (ours adds torque limits)
    assert 0.6 < res.toppra_duration / res.drake_toppra_duration < 1.6


def test_deterministic_and_round_trip(timed, kin, tmp_path):
    _, path, res = timed
    again = retime(path, kin=kin, payload_masses={"cup": 0.4})
    np.testing.assert_array_equal(again.trajectory.q, res.trajectory.q)
    p = res.trajectory.save(tmp_path / "traj.npz")
    back = TimedTrajectory.load(p)
    np.testing.assert_array_equal(back.q, res.trajectory.q)
    assert back.events == res.trajectory.events


def test_use_speed_scale_slows_use(kin):
    demo = generate_demonstration("surface_wiping", "sim", 1, kin=kin, config=GeneratorConfig(render_image=False))
    path = JointPath.from_demonstration(demo, stride=3)
    fast = retime(path, kin=kin, config=TimingConfig(use_speed_scale=1.0, cross_check_drake=False))
    slow = retime(path, kin=kin, config=TimingConfig(use_speed_scale=0.5, cross_check_drake=False))
    use = lambda r: sum(p["duration_s"] for p in r.pieces if p["therblig"] == "U")  # noqa: E731
    assert use(slow) == pytest.approx(2 * use(fast), rel=0.02)


def test_bad_config_is_named():
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError, match="velocity_fraction"):
        TimingConfig(velocity_fraction=1.5)


def test_boundaries_never_collapse_a_segment():
    """Moving boundaries to rest points keeps every piece at least one knot interval long."""
    from tbbf_planner.therbligs import Segment
    from tbbf_planner.timing.segments import rest_boundaries

    rng = np.random.default_rng(3)
    n = 40
    q = np.cumsum(rng.normal(0, 0.01, (n, 7)), axis=0)
    bounds = [0, 10, 11, 12, 25, n]  # two one-knot segments in a row
    th = [Therblig.REST, Therblig.TRANSPORT_EMPTY, Therblig.GRASP, Therblig.TRANSPORT_LOADED, Therblig.REST]
    segs = tuple(Segment(t, a, b) for t, a, b in zip(th, bounds[:-1], bounds[1:]))
    seg_idx = np.concatenate([np.full(b - a, i) for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))])
    path = JointPath(q=q, t_demo=np.arange(n) * 0.2, segment=seg_idx, segments=segs)
    moved = rest_boundaries(path, 3)
    new = [0] + [moved.get(b, b) for b in bounds[1:-1]] + [n - 1]
    assert all(b > a for a, b in zip(new, new[1:])), new
    res = retime(path, config=TimingConfig(cross_check_drake=False))
    assert res.status is not TimingStatus.FAILED or res.message


def _chord_deviation(f, T, q):
    """Largest distance of the timed path from the polyline through the knots ``q`` (rad)."""
    qs = f(np.linspace(0.0, T, 2000))[0]
    best = np.full(len(qs), np.inf)
    for a, b in zip(q[:-1], q[1:]):
        d = b - a
        lam = np.clip((qs - a) @ d / max(d @ d, 1e-18), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(qs - (a + lam[:, None] * d), axis=1))
    return float(best.max())


def test_blend_parameter_keeps_uneven_steps_near_their_chords(kin):
    """A retreat-like path: a 5-mrad step, then 0.1 and 0.3-rad steps around a corner, at even
    demonstration times. Parameterised by demonstration time the cubic swings off the polyline; the
    blend of time and joint arc length (the default) keeps closer to it."""
    from tbbf_planner.robot import PandaLimits
    from tbbf_planner.timing.toppra_piece import ToppraRetimer

    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    e1, e2 = np.eye(7)[0], np.eye(7)[3]
    q = np.array([q0, q0 + 0.005 * e1, q0 + 0.1 * e1, q0 + 0.1 * e1 + 0.3 * e2, q0 + 0.1 * e1 + 0.6 * e2])
    t = np.arange(5) * 0.5
    dev = {}
    for mode in ("demo_time", "blend"):
        rt = ToppraRetimer(TimingConfig(path_parameter=mode, cross_check_drake=False), kin, PandaLimits.load())
        f, T = rt.toppra(q, 1.0, np.zeros(6), t)
        dev[mode] = _chord_deviation(f, T, q)
    assert dev["blend"] < 0.8 * dev["demo_time"], dev  # 2.8 vs 3.8 cm
    with pytest.raises(Exception, match="path_parameter"):
        TimingConfig(path_parameter="arc")
    with pytest.raises(Exception, match="slowdown_warning"):
        TimingConfig(slowdown_warning=0.5)


#: Board rolling, ComScenario layout 9 (session-4 benchmark): the knots of the first Transport Empty,
#: with the plan's boundary holds (three copies of the start, two of the end) and 0.1-s steps beside
#: 0.6-s ones. With the blend parameter, no knot de-duplication and a uniform grid, the 1 kHz check
#: slowed this piece 20x (a 311-s transport).
_REPEATED_KNOTS_Q = np.array([
    [-0.44224, -0.8593, 0.29247, -2.39393, 0.16252, 1.4794, 0.54411],
    [-0.44224, -0.8593, 0.29247, -2.39393, 0.16252, 1.4794, 0.54411],
    [-0.44224, -0.8593, 0.29247, -2.39393, 0.16252, 1.4794, 0.54411],
    [-0.44324, -0.85926, 0.29198, -2.3928, 0.16359, 1.47646, 0.54449],
    [-0.43598, -0.89363, 0.33404, -2.36847, 0.21337, 1.42576, 0.61881],
    [-0.47688, -0.97573, 0.38294, -2.26081, 0.28374, 1.27201, 0.83936],
    [-0.56447, -1.10202, 0.42225, -2.28673, 0.37873, 1.20641, 1.11673],
    [-0.59583, -1.29312, 0.63676, -2.53241, 0.61021, 1.31794, 1.39088],
    [-0.57184, -1.37849, 1.07767, -2.67154, 1.04347, 1.50879, 1.65225],
    [-0.6569, -1.3739, 1.47848, -2.55315, 1.37745, 1.66594, 1.84183],
    [-0.7004, -1.37858, 1.5993, -2.45113, 1.47196, 1.7372, 1.92609],
    [-0.70496, -1.37617, 1.59987, -2.44546, 1.47084, 1.73967, 1.92864],
    [-0.71013, -1.37466, 1.60608, -2.43729, 1.46992, 1.74113, 1.92945],
    [-0.71013, -1.37466, 1.60608, -2.43729, 1.46992, 1.74113, 1.92945]])
_REPEATED_KNOTS_T = np.array([1.0, 2.0, 2.5, 2.6, 3.2, 3.8, 4.4, 5.0, 5.6, 6.2, 6.8, 6.9, 7.0, 8.0])


def test_repeated_knots_do_not_slow_a_transport(kin):
    """The default (blend parameter, repeats dropped, knots in TOPPRA's grid) times the session-4 plan
    that took 311 s in 1.3 s, barely slowed by the 1 kHz check, and faster than demonstration time."""
    from tbbf_planner.therbligs import Segment

    q, t = _REPEATED_KNOTS_Q, _REPEATED_KNOTS_T
    path = JointPath(q=q, t_demo=t, segment=np.zeros(len(q), int),
                     segments=(Segment(Therblig.TRANSPORT_EMPTY, 0, len(q)),))
    res = {m: retime(path, config=TimingConfig(path_parameter=m, cross_check_drake=False), kin=kin)
           for m in ("blend", "demo_time")}
    assert res["blend"].status is TimingStatus.OK, res["blend"].message
    assert max(p["slowdown"] for p in res["blend"].pieces) < 1.5
    assert res["blend"].duration < res["demo_time"].duration < 3.0
    assert np.allclose(res["blend"].trajectory.q[0], q[0]) and np.allclose(res["blend"].trajectory.q[-1], q[-1])


def test_toppra_grid_holds_every_knot_and_midpoint(kin):
    from tbbf_planner.robot import PandaLimits
    from tbbf_planner.timing.toppra_piece import ToppraRetimer

    s = np.array([0.0, 0.001, 0.0010000001, 0.3, 0.95, 1.0])
    g = ToppraRetimer(TimingConfig(gridpoints=20), kin, PandaLimits.load()).grid(s)
    assert g[0] == 0.0 and g[-1] == 1.0 and np.all(np.diff(g) > 1e-6)
    for x in np.concatenate([s, 0.5 * (s[1:] + s[:-1])]):
        assert np.min(np.abs(g - x)) <= 1e-6
    assert len(ToppraRetimer(TimingConfig(gridpoints=20, grid_at_knots=False), kin, PandaLimits.load()).grid(s)) == 20


def test_a_piece_over_the_torque_limit_is_slowed_until_it_holds():
    """Board rolling, SimScenario layout 11: the time-optimal Ruckig approach of the Grasp (63 ms at 0.9
    of the acceleration limit) needed 103 % of a joint's torque limit and the retiming failed; the
    verification now slows such a piece until the torque holds."""
    from tbbf_planner.data.generator import generate_demonstration
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.transfer import TransferStatus, make_problem, solve

    demo = generate_demonstration("board_rolling", "sim", 0, index=0)
    r = solve(make_problem(demo, new_layout_poses(demo, seed=1011)))
    assert r.status is TransferStatus.SOLVED
    res = retime(r.path, config=TimingConfig(cross_check_drake=False))
    assert res.status is not TimingStatus.FAILED, res.message
    torque = [v["max_ratio"] for v in res.verification if v["family"] == "torque"]
    assert max(torque) <= 1.0


def test_boundaries_at_gripper_events_stay():
    """A Grasp's end is where the fingers close: moving it to a slower knot of the Transport after it
    timed the close event where the hand had already left the block (foam flipping, sim layout 4)."""
    from tbbf_planner.therbligs import Segment
    from tbbf_planner.timing.segments import rest_boundaries
    from tbbf_planner.trajectory import GripperEvent

    n = 30
    q = np.zeros((n, 7))
    # moving everywhere except a still stretch two knots into the Transport after the Grasp
    q[:, 0] = np.r_[np.linspace(0, 1, 10), np.linspace(1.05, 1.5, 10), [1.6, 1.7, 1.7, 1.7],
                    np.linspace(1.8, 2.3, 6)]
    bounds = [0, 10, 20, n]
    th = [Therblig.TRANSPORT_EMPTY, Therblig.GRASP, Therblig.TRANSPORT_LOADED]
    segs = tuple(Segment(t, a, b) for t, a, b in zip(th, bounds[:-1], bounds[1:]))
    seg_idx = np.concatenate([np.full(b - a, i) for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))])
    free = JointPath(q=q, t_demo=np.arange(n) * 0.2, segment=seg_idx, segments=segs)
    assert rest_boundaries(free, 3).get(20, 20) != 20  # without an event the boundary moves
    held = JointPath(q=q, t_demo=np.arange(n) * 0.2, segment=seg_idx, segments=segs,
                     events=(GripperEvent(19, "close", "block"),))
    assert 17 <= rest_boundaries(held, 3)[20] <= 19  # the piece ends by the time the fingers close
    at_stop = JointPath(q=q, t_demo=np.arange(n) * 0.2, segment=seg_idx, segments=segs,
                        events=(GripperEvent(20, "close", "block"),))
    assert 17 <= rest_boundaries(at_stop, 3)[20] <= 20


def test_transport_cubic_stays_inside_the_joint_limits(kin):
    """Knots inside the limits whose cubic swings past one between them (large uneven steps next to a
    limit) get midpoints until the timed trajectory stays inside; the 1 kHz check reports positions."""
    from tbbf_planner.therbligs import Segment

    lim = kin.limits
    lo, hi = np.asarray(lim.q_min), np.asarray(lim.q_max)
    mid = 0.5 * (lo + hi)
    q = np.tile(mid, (6, 1))
    j = 3  # joint 4, range [-3.07, -0.07]
    q[:, j] = [-1.5, -2.0, hi[j] - 0.05, hi[j] - 0.05, -2.6, -3.0]
    path = JointPath(q=q, t_demo=np.array([0.0, 0.1, 0.2, 1.5, 1.6, 1.7]), segment=np.zeros(6, int),
                     segments=(Segment(Therblig.TRANSPORT_EMPTY, 0, 6),))
    from scipy.interpolate import CubicSpline

    res = retime(path, config=TimingConfig(cross_check_drake=False), kin=kin)
    assert res.status is not TimingStatus.FAILED, res.message
    t, qq, _, _ = _resample(res.trajectory)
    assert (qq >= lo - 1e-6).all() and (qq <= hi + 1e-6).all()
    pos = [v for v in res.verification if v["family"] == "position"]
    assert pos and max(v["max_ratio"] for v in pos) <= 1.0
    # the fixture is a real test: the plain cubic through these knots leaves the limit
    from tbbf_planner.timing.toppra_piece import ToppraRetimer

    rt = ToppraRetimer(TimingConfig(), kin, lim)
    s = np.linspace(0, 1, 6) ** 0.5
    plain = CubicSpline(s, q, axis=0, bc_type="not-a-knot")(np.linspace(0, 1, 2001))
    assert plain[:, j].max() > hi[j]
    q2, s2 = rt.within_limits(q, s)
    fine = CubicSpline(s2, q2, axis=0, bc_type="not-a-knot")(np.linspace(0, 1, 2001))
    assert q2.shape[0] > 6 and fine[:, j].max() <= hi[j] + 1e-6


_PLATE_TRANSPORTS = [  # two plate-scrubbing transports (session 7), joint knots
    [[0.28038, 0.36487, 0.06323, -2.53628, -0.06737, 2.89607, 1.15687],
     [0.27927, 0.36576, 0.06352, -2.53761, -0.0696, 2.90092, 1.15805],
     [0.24833, 0.29149, 0.08738, -2.56287, -0.05579, 2.85816, 1.15346],
     [0.1792, 0.18909, 0.07933, -2.54592, -0.02796, 2.72532, 1.14786],
     [0.03997, 0.18994, 0.01692, -2.38975, -0.00657, 2.57292, 1.06484],
     [-0.10016, 0.42184, -0.04366, -2.05551, 0.01848, 2.47839, 0.9737],
     [-0.16447, 0.55901, -0.06214, -1.88343, 0.04665, 2.4457, 0.95536],
     [-0.18064, 0.56119, -0.06411, -1.8827, 0.05697, 2.43661, 0.95303]],
    [[-0.1121, 0.43732, -0.08195, -2.10161, 0.07136, 2.54084, 0.98779],
     [-0.10128, 0.44425, -0.08703, -2.07857, 0.06, 2.52199, 0.98243],
     [-0.08135, 0.40802, -0.07814, -2.08181, 0.04948, 2.48636, 0.96556],
     [-0.03526, 0.29576, -0.06141, -2.18455, 0.01926, 2.48347, 0.95228],
     [0.0528, 0.14397, -0.01684, -2.38967, -0.00342, 2.53375, 0.98892],
     [0.15916, 0.10478, 0.04655, -2.53659, -0.00566, 2.64381, 1.05351],
     [0.24178, 0.15292, 0.08219, -2.57236, -0.02187, 2.7187, 1.11476],
     [0.2782, 0.18666, 0.07914, -2.56613, -0.03485, 2.75259, 1.14012],
     [0.28043, 0.18586, 0.07679, -2.56747, -0.03668, 2.75449, 1.13821]]]


@pytest.mark.parametrize("k", [0, 1])
def test_drake_toppra_cross_check_on_transports_ending_in_short_knot_intervals(kin, k):
    """With clamped (q' = 0) path ends and a uniform grid Drake's Toppra returned 1.1e6 s (and inf with
    100 grid points) for the first; on the planner's own path and grid the two agree."""
    from tbbf_planner.robot.limits import PandaLimits
    from tbbf_planner.timing.toppra_piece import ToppraRetimer

    q = np.array(_PLATE_TRANSPORTS[k])
    t = np.arange(len(q)) * 0.5
    rt = ToppraRetimer(TimingConfig(), kin, PandaLimits.load())
    for t_knots in (None, t):  # arc-length and blended parameter, as the planner's TOPPRA
        _, T = rt.toppra(q, 1.0, np.zeros(6), t_knots)
        T_drake = rt.drake_toppra(q, 1.0, t_knots)
        assert T_drake is not None and 0.7 < T / T_drake < 1.4, (T, T_drake)



def test_grasp_and_release_pass_through_their_knots(timed, kin):
    """The knots of a Grasp / Release carry its keyframes and object-relative path: the timed trajectory
    passes every one of them (where it passes each knot: the pipeline's own ``knot_samples``), also where
    they bend away from the straight joint line between the segment's ends (here a Release on that line,
    its inner knots bent by up to 0.002 rad; the TCP may stray 2 cm, so only the knot rule decides).
    Ruckig's line, allowed to miss them (``knot_tolerance`` opened to 1 rad: the rule before), cuts the
    bend."""
    import dataclasses

    from tbbf_planner.pipeline import knot_samples

    _, path, _ = timed
    i, rl = next((i, s) for i, s in enumerate(path.segments) if s.therblig is Therblig.RELEASE)
    assert rl.stop - rl.start >= 12
    a, b = rl.start + 4, rl.stop - 4  # clear of the boundaries' moves to rest points (3 knots)
    q = path.q.copy()
    u = np.linspace(0.0, 1.0, rl.stop - rl.start + 1)[:, None]  # the Release on its straight joint line,
    q[rl.start:rl.stop + 1] = (1 - u) * q[rl.start] + u * q[rl.stop]
    q[a:b + 1, [0, 2]] += (0.002 * np.sin(np.linspace(0.0, np.pi, b - a + 1)) ** 2)[:, None]  # then bent
    bent = dataclasses.replace(path, q=q).validate()
    cfg = TimingConfig(approach_path_tolerance=0.02, cross_check_drake=False)  # the TCP rule out of the way
    strict = retime(bent, kin=kin, payload_masses={"cup": 0.4}, config=cfg)
    loose = retime(bent, kin=kin, payload_masses={"cup": 0.4}, config=dataclasses.replace(cfg, knot_tolerance=1.0))
    inner = np.arange(a, b + 1)
    _, _, dev = knot_samples(bent, strict.trajectory)
    _, _, dev_loose = knot_samples(bent, loose.trajectory)
    assert strict.status is TimingStatus.OK, strict.message
    assert dev[path.segment == i].max() < 1e-5, dev[path.segment == i].max()
    assert "missed a knot" in next(p["note"] for p in strict.pieces if p["segment"] == i)
    assert dev_loose[inner].max() > 1e-3, dev_loose[inner].max()
    with pytest.raises(Exception, match="knot_tolerance"):
        TimingConfig(knot_tolerance=0.0)


def test_a_use_boundary_stays_outside_its_demonstrated_contact():
    """At the end of a scoop the arm barely moves while it pushes into the content, so the slowest knot
    near the Use's end lies inside the press; moved there, the boundary cut the planned force off while it
    was still rising (spoon tilting sim 1428: planned 2.2 N of a demonstrated 2.9 N, simulated 1.56 N
    under its 1.73-N floor). With the contact threshold the Use keeps its whole contact."""
    from tbbf_planner.therbligs import Segment
    from tbbf_planner.timing.segments import rest_boundaries

    n = 30
    q = np.zeros((n, 7))
    # moving, then nearly still inside the Use's press (knots 15-19), moving again after it
    q[:, 0] = np.r_[np.linspace(0, 1, 10), np.linspace(1.02, 1.1, 5), [1.1005, 1.101, 1.1015, 1.102, 1.1025],
                    np.linspace(1.2, 2.0, 10)]
    bounds = [0, 10, 20, n]
    th = [Therblig.TRANSPORT_LOADED, Therblig.USE, Therblig.TRANSPORT_LOADED]
    segs = tuple(Segment(t, a, b, "sugar_bowl" if t is Therblig.USE else None)
                 for t, a, b in zip(th, bounds[:-1], bounds[1:]))
    seg_idx = np.concatenate([np.full(b - a, i) for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))])
    W = np.zeros((n, 6))
    W[14:20, 2] = [0.5, 1.0, 1.6, 2.2, 2.6, 2.9]  # the press rises to the Use's last knot
    path = JointPath(q=q, t_demo=np.arange(n) * 0.2, segment=seg_idx, segments=segs, wrench_W=W)
    assert rest_boundaries(path, 3)[20] < 20  # the rest point alone: inside the press
    kept = rest_boundaries(path, 3, contact_min=1.0).get(20, 20)
    assert kept > 19  # after the last knot at 1 N or more
    # the same rule at a Use's start: the boundary does not move past its first contact knot
    W2 = np.zeros((n, 6))
    W2[10:15, 2] = [0.0, 1.5, 2.0, 2.5, 2.0]  # the Use starts in the air, its press from knot 11
    q2 = q.copy()
    q2[:, 0] = np.r_[np.linspace(0, 1, 10), [1.0005, 1.0006, 1.0007], np.linspace(1.1, 2.0, 17)]
    path2 = JointPath(q=q2, t_demo=np.arange(n) * 0.2, segment=seg_idx, segments=segs, wrench_W=W2)
    assert rest_boundaries(path2, 3)[10] > 10
    assert rest_boundaries(path2, 3, contact_min=1.0).get(10, 10) <= 10
