"""Retargeting details: a press's force peak is a knot, so the planned contact force keeps it."""

from __future__ import annotations

import numpy as np

from tbbf_planner.data.generator import generate_demonstration
from tbbf_planner.evaluation.suite import new_layout_poses
from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer import make_problem
from tbbf_planner.transfer.retarget import _contact_peaks, build_plan


def test_press_peaks_become_knots():
    demo = generate_demonstration("paper_stamping", "sim", 0, index=0)
    plan = build_plan(make_problem(demo, new_layout_poses(demo, 1000, check_transfer=False)))
    for s in (s for s in demo.segments if s.therblig is Therblig.USE):
        f = demo.wrench_E[s.start:s.stop, :3]
        contact = np.linalg.norm(f - f[0], axis=1)
        peaks = _contact_peaks(demo, s)
        assert peaks and s.start + int(np.argmax(contact)) in peaks  # each press has its peak found
        assert set(peaks) <= set(plan.frames.tolist())
        # the plan's wrench over the segment's knots reaches the demonstration's peak contact force
        k = np.isin(plan.frames, np.arange(s.start, s.stop))
        w = plan.wrench_W[k, :3]
        assert np.linalg.norm(w - w[0], axis=1).max() >= 0.95 * contact.max()


def test_held_object_spheres_cover_its_box():
    """Every grasped object of every task: each corner of its bounding box lies inside a held-object
    sphere (at any grasp), and the spheres are at most 12 % larger than the box's cross-section."""
    from scipy.spatial.transform import Rotation

    from tbbf_planner.data.tasks import TASKS, task_objects
    from tbbf_planner.transfer.retarget import _held_spheres

    rng = np.random.default_rng(0)
    for task in TASKS.values():
        specs = {o.name: o for o in task_objects(task)}
        for name in task.grasps:
            spec = specs[name]
            X_EO = np.eye(4)
            X_EO[:3, :3] = Rotation.random(random_state=rng).as_matrix()
            X_EO[:3, 3] = rng.normal(0, 0.05, 3)
            S = _held_spheres(spec, X_EO)
            pts = spec.hull_points_O()
            lo, hi = pts.min(0), pts.max(0)
            g = np.stack(np.meshgrid(*[np.linspace(a, b, 9) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
            g_E = g @ X_EO[:3, :3].T + X_EO[:3, 3]
            inside = (np.linalg.norm(g_E[:, None, :] - S[None, :, :3], axis=2) <= S[None, :, 3] + 1e-12).any(axis=1)
            assert inside.all(), (task.name, name, g[~inside][:3])
            ext = np.sort(hi - lo)
            assert S[:, 3].max() <= 1.12 * 0.5 * np.hypot(ext[0], ext[1]), (task.name, name)


def test_a_rolled_grasp_keeps_the_object_motion_and_the_approach_line():
    """A grasp turned about the fingers' axis (:func:`rolled_grasps`): while the block is held, the hand
    turns about its own finger axis through the TCP, so the TCP and the held object's poses - every
    object-relative keyframe of the flip and the place - are the demonstrated ones; before the grasp the
    hand turns rigidly about the grasp pose's finger axis (the approach keeps its line relative to the
    block); the hand returns to the demonstrated poses once the following transports end; roll 0 is the
    plain plan."""
    from scipy.spatial.transform import Rotation

    from tbbf_planner.geometry import pose_inv
    from tbbf_planner.transfer.retarget import FINGER_AXIS_E, _contact_frame, rolled_grasps

    demo = generate_demonstration("foam_block_flipping", "sim", 0, index=0)
    prob = make_problem(demo, new_layout_poses(demo, 1000, check_transfer=False))
    segs = list(demo.segments)
    Xd = np.tile(np.eye(4), (demo.n_frames, 1, 1))
    Xd[:, :3, 3] = demo.p_WE
    Xd[:, :3, :3] = Rotation.from_rotvec(demo.rvec_WE).as_matrix()
    a = 0.3
    Xr = rolled_grasps(Xd, demo, segs, {"foam_block_a": a})
    i_g = next(i for i, s in enumerate(segs) if s.therblig is Therblig.GRASP and s.obj == "foam_block_a")
    i_r = next(i for i in range(i_g, len(segs)) if segs[i].therblig is Therblig.RELEASE)
    c1, c2 = _contact_frame(demo, segs[i_g]), _contact_frame(demo, segs[i_r])
    R_y = Rotation.from_rotvec(a * FINGER_AXIS_E).as_matrix()
    for f in range(c1, c2 + 1):  # held: the same TCP, the hand turned about its own finger axis
        np.testing.assert_allclose(Xr[f, :3, 3], Xd[f, :3, 3], atol=1e-12)
        np.testing.assert_allclose(Xr[f, :3, :3], Xd[f, :3, :3] @ R_y, atol=1e-12)
    # the approach: the hand's pose relative to the grasp pose turned rigidly with it
    G = Xr[c1] @ pose_inv(Xd[c1])
    for f in range(segs[i_g].start, c1):
        np.testing.assert_allclose(Xr[f], G @ Xd[f], atol=1e-12)
    # the turn is a smooth ramp in the transport before the grasp, none before it and after the ramp out
    i_t = i_g - 1
    assert segs[i_t].therblig is Therblig.TRANSPORT_EMPTY
    np.testing.assert_allclose(Xr[:segs[i_t].start + 1], Xd[:segs[i_t].start + 1], atol=1e-12)
    i_after = next(i for i in range(i_r + 1, len(segs)) if segs[i].therblig in (
        Therblig.TRANSPORT_EMPTY, Therblig.TRANSPORT_LOADED))
    np.testing.assert_allclose(Xr[segs[i_after].stop - 1:], Xd[segs[i_after].stop - 1:], atol=1e-12)
    step = np.linalg.norm(np.diff(Xr[:, :3, :3], axis=0), axis=(1, 2)) - np.linalg.norm(
        np.diff(Xd[:, :3, :3], axis=0), axis=(1, 2))
    assert step.max() < 0.1  # no jump anywhere
    # in the plan: the held object's spheres (fixed in the hand) follow the demonstrated object poses
    p0, p1 = build_plan(prob), build_plan(prob, rolls={"foam_block_a": a})
    p00 = build_plan(prob, rolls={"foam_block_a": 0.0})
    np.testing.assert_array_equal(p00.X_ref, p0.X_ref)
    assert p1.grasp_roll == {"foam_block_a": a} and p0.grasp_roll == {}
    # (the retreat knots follow the turned hand's rise: compare at the frames both plans have)
    common, i0, i1 = np.intersect1d(p0.frames, p1.frames, return_indices=True)
    held = (common > c1) & (common < c2)
    assert held.sum() > 5
    for j0, j1 in zip(i0[held], i1[held]):
        S0 = p0.X_ref[j0, :3, :3] @ p0.held[j0][:, :3].T + p0.X_ref[j0, :3, 3:4]
        S1 = p1.X_ref[j1, :3, :3] @ p1.held[j1][:, :3].T + p1.X_ref[j1, :3, 3:4]
        np.testing.assert_allclose(S1, S0, atol=1e-9)
    np.testing.assert_allclose(p1.wrench_W[i1], p0.wrench_W[i0], atol=1e-9)  # the wrench in W is the object's


def test_contact_path_knots_are_pulled_to_the_low_passed_demonstration():
    """The cost's positions (:attr:`Plan.p_track`): the reference's at free knots; at the contact path
    knots the demonstration low-passed within its segment - within a few mm of the reference, and the
    rolling strokes' knot-to-knot tremor (second differences along the press normal) smaller."""
    demo = generate_demonstration("board_rolling", "sim", 0, index=0)
    plan = build_plan(make_problem(demo, new_layout_poses(demo, 1000, check_transfer=False)))
    np.testing.assert_allclose(plan.p_track[plan.free], plan.X_ref[plan.free, :3, 3])
    path = set(plan.path.tolist())
    for use in (s for s in plan.knot_segments if s.therblig is Therblig.USE):
        ks = [k for k in range(use.start, use.stop) if k in path]
        d = plan.p_track[ks] - plan.X_ref[ks, :3, 3]
        assert np.abs(d).max() < 0.01
        mid = ks[len(ks) // 4: 3 * len(ks) // 4]  # the strokes, on the board
        zt, zr = plan.p_track[mid, 2], plan.X_ref[mid, 2, 3]
        assert np.abs(np.diff(zt, 2)).sum() < 0.7 * np.abs(np.diff(zr, 2)).sum()
