"""Success criteria (schema, JSON round trip, named errors) and the objects' mass properties."""

from __future__ import annotations

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import ObjectSpec, Part
from tbbf_planner.sim import SuccessCriteria, TargetPose, UseBand
from tbbf_planner.sim.bodies import mass_properties

ATOL = 1e-12


def _criteria() -> SuccessCriteria:
    X = np.eye(4)
    X[:3, 3] = [0.5, 0.1, 0.0]
    return SuccessCriteria(
        targets=(TargetPose("block", X, position_tol=0.02),),
        use_bands=(UseBand(1.0, 2.0, 5.0, 20.0, obj="paper", segment=3, path_t=np.array([1.0, 2.0]),
                           path_p_OE=np.zeros((2, 3)), path_tol=0.005),),
        untouchable=("bottle",), max_tracking_error=0.03)


def test_json_round_trip(tmp_path):
    c = _criteria()
    c2 = SuccessCriteria.load(c.save(tmp_path / "c.json"))
    assert c2.to_dict() == c.to_dict()
    assert c2.targets[0].position_tol == 0.02 and c2.use_bands[0].path_p_OE.shape == (2, 3)


@pytest.mark.parametrize("kwargs, field", [
    (dict(t_start=2.0, t_stop=1.0, force_lo=1.0, force_hi=2.0), "t_start"),
    (dict(t_start=0.0, t_stop=1.0, force_lo=3.0, force_hi=2.0), "force_hi"),
    (dict(t_start=0.0, t_stop=1.0, force_lo=1.0, force_hi=2.0, min_fraction=1.5), "min_fraction"),
    (dict(t_start=0.0, t_stop=1.0, force_lo=1.0, force_hi=2.0, path_t=np.array([0.0, 1.0])), "path_p_OE"),
])
def test_bad_use_bands_name_the_field(kwargs, field):
    with pytest.raises(ValidationError, match=field):
        UseBand(**kwargs)


def test_bad_target_pose_and_unknown_objects():
    with pytest.raises(ValidationError, match="X_WO"):
        TargetPose("block", np.ones((4, 4)))
    with pytest.raises(ValidationError, match="targets"):
        _criteria().check_objects(["bottle", "paper"])
    _criteria().check_objects(["block", "bottle", "paper"])
    with pytest.raises(ValidationError, match="format"):
        SuccessCriteria.from_dict({"format": "something else"})


def test_composite_mass_properties_match_the_single_box():
    whole = ObjectSpec("w", "box", (0.1, 0.04, 0.06), 0.6)
    halves = ObjectSpec("h", "composite", (), 0.6, parts=(
        Part("box", (0.05, 0.04, 0.06), xyz=(-0.025, 0.0, 0.0)),
        Part("box", (0.05, 0.04, 0.06), xyz=(0.025, 0.0, 0.0))))
    m1, c1, I1 = mass_properties(whole)
    m2, c2, I2 = mass_properties(halves)
    assert m1 == m2 == 0.6
    np.testing.assert_allclose(c1, [0.0, 0.0, 0.03], atol=ATOL, rtol=0)
    np.testing.assert_allclose(c2, c1, atol=ATOL, rtol=0)
    np.testing.assert_allclose(I2, I1, atol=ATOL, rtol=0)


def test_lying_cylinder_inertia_is_rotated():
    upright = ObjectSpec("u", "cylinder", (0.02, 0.2), 0.5)
    lying = ObjectSpec("l", "composite", (), 0.5, parts=(
        Part("cylinder", (0.02, 0.2), xyz=(-0.1, 0.0, 0.021), rpy=(0.0, np.pi / 2, 0.0)),))
    _, _, Iu = mass_properties(upright)
    _, c, Il = mass_properties(lying)
    np.testing.assert_allclose(c, [0.0, 0.0, 0.021], atol=1e-12, rtol=0)
    np.testing.assert_allclose(np.diag(Il), [Iu[2, 2], Iu[0, 0], Iu[1, 1]], atol=1e-12, rtol=0)


def test_criteria_for_task_from_the_script():
    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.sim import criteria_for_task
    from tbbf_planner.therbligs import Segment, Therblig
    from tbbf_planner.trajectory import TimedTrajectory

    task = get_task("paper_stamping")
    scene = sample_layout(task_objects(task), "com", np.random.default_rng(0), distractors=3)
    codes = [(Therblig.REST, None), (Therblig.USE, "ink_pad"), (Therblig.USE, "paper"),
             (Therblig.USE, "ink_pad"), (Therblig.USE, "paper")]
    n = 10 * len(codes)
    t = np.linspace(0.0, 5.0, n)
    segs = tuple(Segment(th, 10 * k, 10 * k + 10, obj) for k, (th, obj) in enumerate(codes))
    seg_idx = np.repeat(np.arange(len(codes)), 10)
    traj = TimedTrajectory(t, np.zeros((n, 7)), np.zeros((n, 7)), np.zeros((n, 7)), seg_idx, segs)
    c = criteria_for_task(task, scene, traj)
    assert [b.force_hi for b in c.use_bands] == [12.0, 52.5, 12.0, 52.5]
    assert [b.force_lo for b in c.use_bands] == [4.0, 17.5, 4.0, 17.5]
    assert all(b.peak for b in c.use_bands) and [b.segment for b in c.use_bands] == [1, 2, 3, 4]
    distractors = {o.name for o in scene.objects} - set(task.object_names)
    assert distractors and set(c.untouchable) == distractors
    assert c.meta["task"] == "paper_stamping"


def test_sustained_contact_band_covers_the_planned_contact():
    """A strokes band lies over the planned contact (wrench_W >= F/2) without its edges, not over the
    whole Use segment (which also holds the descent and lift-off); without planned contact it falls
    back to the segment without its edges."""
    import dataclasses

    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.sim import criteria_for_task
    from tbbf_planner.therbligs import Segment, Therblig
    from tbbf_planner.trajectory import TimedTrajectory

    task = get_task("board_rolling")  # two Use steps: strokes at 30 N
    scene = sample_layout(task_objects(task), "sim", np.random.default_rng(0))
    n = 300
    t = np.linspace(0.0, 30.0, n, endpoint=False)
    segs = (Segment(Therblig.REST, 0, 100), Segment(Therblig.USE, 100, 200, "dough_board"),
            Segment(Therblig.USE, 200, 300, "dough_board"))
    seg_idx = np.repeat(np.arange(3), 100)
    W = np.zeros((n, 6))
    W[(t >= 12.0) & (t < 18.0), 2] = 30.0  # first Use [10, 20): contact planned over [12, 18)
    W[(t >= 25.0) & (t < 26.0), 2] = 30.0  # second Use [20, 30): a 1-s touch only (< 30 % of it)
    traj = TimedTrajectory(t, np.zeros((n, 7)), np.zeros((n, 7)), np.zeros((n, 7)), seg_idx, segs, wrench_W=W)
    from tbbf_planner.sim.simulate import _seg_times

    (_, _, _, a1, e1), (_, _, _, a2, e2) = _seg_times(traj)[1:]
    b1, b2 = criteria_for_task(task, scene, traj).use_bands
    assert b1.t_start == pytest.approx(12.0 + 0.15 * 5.9) and b1.t_stop == pytest.approx(17.9 - 0.15 * 5.9)
    assert b2.t_start == pytest.approx(a2 + 0.15 * (e2 - a2)) and b2.t_stop == pytest.approx(e2 - 0.15 * (e2 - a2))
    slide = np.hypot(1.0, 0.05)  # the band is on the contact force's magnitude: the pin's friction 0.05
    assert (b1.force_lo, b1.force_hi) == (pytest.approx(15.0 * slide), pytest.approx(45.0 * slide))
    plain = criteria_for_task(task, scene, dataclasses.replace(traj, wrench_W=None)).use_bands[0]
    assert plain.t_start == pytest.approx(a1 + 0.15 * (e1 - a1)) and plain.t_stop == pytest.approx(e1 - 0.15 * (e1 - a1))


def _press_log(force):
    from tbbf_planner.sim.report import SimLog

    k = force.size
    t = np.linspace(0.0, 1.0, k)
    z7 = np.zeros((k, 7))
    return SimLog(t, z7, z7, z7, np.ones(7), np.zeros((k, 2)), force, np.zeros((k, 3)), {},
                  np.full(k, "", dtype=object), {}, {})


def test_press_band_needs_the_peak_in_the_band():
    """A press band checks the peak: a press that never touches fails, one that reaches the force
    passes, one that exceeds it fails; the band round-trips through to_dict/from_dict."""
    from tbbf_planner.sim.criteria import SuccessCriteria, UseBand
    from tbbf_planner.sim.report import evaluate

    band = UseBand(0.0, 2.0, 4.0, 12.0, 0.9, None, 1, peak=True)
    assert UseBand.from_dict(band.to_dict()).peak
    crit = SuccessCriteria(use_bands=(band,))
    seg_times = [(1, "U", None, 0.0, 2.0)]

    def verdict(force):
        rep = evaluate(crit, _press_log(force), seg_times, {})
        return {c.name: c.passed for c in rep.criteria if c.name.startswith("use_force")}

    none = np.zeros(101)
    assert verdict(none) == {"use_force[0]": False, "use_force_max[0]": True}
    press = np.zeros(101)
    press[40:60] = 8.0  # a short press at the nominal force: most samples are 0 N
    assert verdict(press) == {"use_force[0]": True, "use_force_max[0]": True}
    press[50] = 30.0
    assert verdict(press) == {"use_force[0]": True, "use_force_max[0]": False}


def test_a_block_released_over_a_pad_is_put_down_on_the_pad_not_the_table():
    """The planned final pose of a released object drops it onto what is under it: the pad's top where
    the pad's footprint holds it, the table beside the pad."""
    from tbbf_planner.sim.planned import _support_height

    block = ObjectSpec("block", "box", (0.09, 0.07, 0.06), 0.03)
    pad = ObjectSpec("pad", "box", (0.26, 0.16, 0.01), 0.1)
    X_pad = np.eye(4)
    X_pad[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # turned 90 deg: 16 x 26 cm
    X_pad[:3, 3] = [0.5, 0.0, 0.0]
    X = np.eye(4)
    X[:3, 3] = [0.5, 0.11, 0.015]  # inside the turned pad's footprint (|y| <= 0.13), 5 mm above its top
    pts = block.hull_points_O() @ X[:3, :3].T + X[:3, 3]
    assert _support_height(pts, {"pad": (pad, X_pad)}) == pytest.approx(0.01)
    X[:3, 3] = [0.6, 0.0, 0.015]  # beside it (|x - 0.5| > 0.08): the table
    pts = block.hull_points_O() @ X[:3, :3].T + X[:3, 3]
    assert _support_height(pts, {"pad": (pad, X_pad)}) == 0.0
    X[:3, 3] = [0.5, 0.0, 0.004]  # below the pad's top (pushed into it): not a support it rests on
    pts = block.hull_points_O() @ X[:3, :3].T + X[:3, 3]
    assert _support_height(pts, {"pad": (pad, X_pad)}) == 0.0


def test_a_block_set_down_slightly_tilted_settles_on_its_nearest_face():
    from tbbf_planner.geometry import make_pose
    from tbbf_planner.sim.planned import _settle_on_face

    block = ObjectSpec("block", "box", (0.09, 0.07, 0.06), 0.03)
    # standing on its 7 x 6 end (body x axis down), tilted 4 deg about the world y axis and turned in yaw
    c, s = np.cos(np.radians(4.0)), np.sin(np.radians(4.0))
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    stand = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # body x -> world -z
    X = make_pose(Ry @ rot_z3(0.3) @ stand, [0.5, 0.1, 0.06])
    Y = _settle_on_face(block, X, 0.01, 15.0)
    np.testing.assert_allclose(Y[:3, 0], [0.0, 0.0, -1.0], atol=1e-12)  # flat on the end face
    pts = block.hull_points_O() @ Y[:3, :3].T + Y[:3, 3]
    assert pts[:, 2].min() == pytest.approx(0.01, abs=1e-12)  # on the pad's top
    ang = np.degrees(np.arccos((np.trace(X[:3, :3].T @ Y[:3, :3]) - 1) / 2))
    assert ang == pytest.approx(4.0, abs=1e-9)  # the smallest rotation: the tilt, the yaw kept
    # 30 deg over: it may fall either way; left as it is
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    X2 = make_pose(np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ stand, [0.5, 0.1, 0.06])
    np.testing.assert_array_equal(_settle_on_face(block, X2, 0.01, 15.0), X2)


def rot_z3(a):
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
