"""The simulation's physics: objects rest on the table, a pressed object feels the press, grasps can fail."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tbbf_planner.scene import ObjectSpec
from tbbf_planner.sim.grasp_check import check_grasp

R_DOWN = np.diag([1.0, -1.0, -1.0])
PAD = dict(pad_width=0.018, pad_height=0.020, max_opening=0.08, pad_friction=0.5)


def _X_OE(x=0.0, z=0.06, yaw_deg=0.0) -> np.ndarray:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    X = np.eye(4)
    X[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_DOWN
    X[:3, 3] = [x, 0.0, z]
    return X


def test_grasp_check_contact_width_and_friction_cone():
    box = ObjectSpec("b", "box", (0.05, 0.05, 0.08), 0.2)
    cyl = ObjectSpec("c", "cylinder", (0.025, 0.08), 0.15)
    assert check_grasp(box, _X_OE(), **PAD).held
    assert check_grasp(box, _X_OE(x=0.015), **PAD).held  # still on the 5-cm face
    miss = check_grasp(box, _X_OE(x=0.03), **PAD)
    assert not miss.held and miss.reason == "contact" and miss.miss == pytest.approx(0.005)
    assert check_grasp(box, _X_OE(yaw_deg=20.0), **PAD).held  # faces 20 deg off: inside atan(0.5)
    tilt = check_grasp(box, _X_OE(yaw_deg=30.0), **PAD)
    assert not tilt.held and tilt.reason == "tilt" and tilt.tilt_deg == pytest.approx(30.0)
    # a cylinder gripped off its axis: a flat pad 18 mm wide meets it first on its line nearest the axis,
    # whose normal is asin(d / r) off the closing line (d that line's distance from the axis)
    assert check_grasp(cyl, _X_OE(x=0.010), **PAD).held  # the pad spans the axis (1 mm from it): 2.3 deg
    edge = check_grasp(cyl, _X_OE(x=0.015), **PAD)  # the pad's edge 6 mm from the axis
    assert edge.held and edge.tilt_deg == pytest.approx(math.degrees(math.asin(0.006 / 0.025)))
    off = check_grasp(cyl, _X_OE(x=0.022), **PAD)  # the pad's edge 13 mm from the axis: beyond r sin(atan mu)
    assert not off.held and off.reason == "tilt" and off.tilt_deg == pytest.approx(math.degrees(math.asin(0.52)))
    wide = ObjectSpec("w", "box", (0.05, 0.10, 0.05), 0.2)
    assert check_grasp(wide, _X_OE(z=0.03), **PAD).reason == "width"
    assert check_grasp(box, _X_OE(z=0.12), **PAD).reason == "contact"  # closing above the object


pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")


def _hold(duration: float = 1.0):
    from tbbf_planner.robot import load_description
    from tbbf_planner.therbligs import Segment, Therblig
    from tbbf_planner.trajectory import TimedTrajectory

    q0 = np.asarray(load_description().q_nominal)
    n = int(round(duration * 10)) + 1
    t = np.linspace(0.0, duration, n)
    return TimedTrajectory(t, np.tile(q0, (n, 1)), np.zeros((n, 7)), np.zeros((n, 7)), np.zeros(n, int),
                           (Segment(Therblig.REST, 0, n),))


@pytest.mark.slow
@pytest.mark.parametrize("task", ["tool_pick_and_place", "crossbeam_cutting", "bricks_gluing", "tissue_sweeping",
                                  "surface_wiping", "cup_pouring", "board_rolling", "foam_block_flipping",
                                  "plate_scrubbing", "spoon_tilting", "paper_stamping"])
def test_every_object_of_every_task_scene_rests_within_a_millimetre(task):
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.tasks import TASKS, task_objects
    from tbbf_planner.sim import SimConfig, SimStatus, simulate

    scene = sample_layout(task_objects(TASKS[task]), "com", np.random.default_rng(0))
    # sleep_margin None: every object is simulated (none is held asleep), so its contact with the table
    # carries it
    r = simulate(scene, _hold(), config=SimConfig(settle_time=0.5, sleep_margin=None))
    assert r.status is SimStatus.SUCCESS, r.diagnosis
    assert r.metrics["asleep_at_end"] == []
    for name, poses in r.log.object_poses.items():
        dz = np.abs(poses[:, 2, 3] - poses[0, 2, 3]).max()
        assert dz < 1e-3, (name, dz)
        assert np.linalg.norm(poses[-1][:2, 3] - poses[0][:2, 3]) < 1e-3, name


@pytest.mark.slow
@pytest.mark.parametrize(("task", "obj", "force", "sink"), [
    ("paper_stamping", "paper", 35.0, 1e-3),       # the stamp's press on the paper
    ("board_rolling", "dough_board", 30.0, 1e-3),  # the rolling pin's press on the board
    ("paper_stamping", "ink_pad", 8.0, 2e-3),      # a soft pad: 1 mm of designed compliance, plus 1 mm
])
def test_a_weight_on_a_thin_object_is_carried_by_it(task, obj, force, sink):
    """A static case by hand: a cylinder of mass F / g standing on the object. The object stays within
    ``sink`` of its rest height, and the contact force between the weight and the object is the
    weight's, F, within 2 % (none of it reaches the table past the object)."""
    from pydrake.math import RigidTransform

    from tbbf_planner.data.tasks import TASKS, task_objects
    from tbbf_planner.scene import Scene, SceneObject
    from tbbf_planner.sim import SimConfig
    from tbbf_planner.sim.contacts import contact_pairs
    from tbbf_planner.sim.diagram import build_diagram
    from tbbf_planner.sim.simulate import _start

    spec = next(s for s in task_objects(TASKS[task]) if s.name == obj)
    weight = ObjectSpec("weight", "cylinder", (0.025, 0.08), force / 9.81, category="tool")
    scene = Scene(objects=(SceneObject(spec, 0.6, 0.25, 0.1), SceneObject(weight, 0.9, -0.4, 0.0)))
    traj = _hold(1.5)
    cfg = SimConfig()
    # the weight takes part in the plan (a named segment object) so that it is compliant like a tool
    traj = traj.__class__(traj.t, traj.q, traj.dq, traj.ddq, traj.segment,
                          (traj.segments[0].__class__(traj.segments[0].therblig, 0, traj.t.size, "weight"),))
    sim = build_diagram(scene, traj, cfg, [], [])
    simulator, root, pc = _start(sim, scene, traj, cfg)
    top = float(spec.hull_points_O()[:, 2].max())
    sim.plant.SetFreeBodyPose(pc, sim.bodies["weight"], RigidTransform([0.61, 0.255, top]))
    z0 = sim.plant.EvalBodyPoseInWorld(pc, sim.bodies[obj]).translation()[2]
    zs, fs = [], []
    for t in np.arange(0.02, 1.5, 0.02):
        simulator.AdvanceTo(t)
        zs.append(sim.plant.EvalBodyPoseInWorld(pc, sim.bodies[obj]).translation()[2])
        res = sim.plant.get_contact_results_output_port().Eval(pc)
        b_obj, b_w = sim.bodies[obj].index(), sim.bodies["weight"].index()
        fs.append(sum(float(np.linalg.norm(f)) for a, b, f in contact_pairs(res, sim.labels) if {a, b} == {b_obj, b_w}))
    zs, fs = np.array(zs), np.array(fs)
    assert np.abs(zs - z0).max() < sink, np.abs(zs - z0).max()
    late = fs[len(fs) // 2:]
    assert np.abs(late - force).max() < 0.02 * force, (late.min(), late.max())


@pytest.mark.slow
def test_a_grasp_across_a_turned_block_fails_and_leaves_it():
    """The block turned 35 deg about z before the plan's top-down grasp: the fingers close on its
    edges, the contact normals 35 deg off the closing line (outside atan 0.5): not welded, the block stays
    where it is, the grasp reported failed with the reason."""
    from tbbf_planner.sim import SimConfig, default_criteria, pick_place_example, simulate

    ex = pick_place_example(move_time=0.6, hold_time=0.6)
    o = ex.scene.object("block")
    turned = ex.scene.with_object_pose("block", o.x, o.y, math.radians(35.0))
    r = simulate(turned, ex.traj, criteria=default_criteria(ex.scene, ex.traj), config=SimConfig(settle_time=0.2))
    (snap,) = r.metrics["weld_snap"]
    assert not snap["welded"] and snap["reason"] == "tilt" and snap["grasp_tilt_deg"] == pytest.approx(35.0, abs=1.0)
    assert set(r.log.held) == {""}
    assert not r.criterion("final_position[block]").passed
    start = np.asarray(turned.object("block").X_WO)[:3, 3]
    assert np.linalg.norm(r.log.object_poses["block"][-1][:2, 3] - start[:2]) < 0.01


@pytest.mark.slow
def test_every_distractor_stands_by_itself():
    # each clutter object of the library alone on the table, apart from the others, nothing asleep and
    # nothing touching it: it stays where it was put. A leaning photo frame whose centre of mass lay 0.08 mm
    # inside its base's edge had tipped over 0.09 s after the sleep weld let it go, failing `undisturbed`
    # in two end-to-end trials with the arm 48 mm away (e2e seeds 1411)
    import dataclasses

    from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.data.tasks import TASKS, task_objects
    from tbbf_planner.scene import SceneObject
    from tbbf_planner.sim import SimConfig, SimStatus, simulate

    base = sample_layout(task_objects(TASKS["paper_stamping"]), "sim", np.random.default_rng(0))
    spots = [(x, y) for y in (-0.4, -0.2, 0.0, 0.2, 0.4) for x in (0.3, 0.5, 0.7)]
    assert len(DISTRACTOR_LIBRARY) <= len(spots)
    objects = tuple(SceneObject(spec, x, y, 0.0) for spec, (x, y) in zip(DISTRACTOR_LIBRARY, spots))
    scene = dataclasses.replace(base, objects=objects)
    r = simulate(scene, _hold(1.0), config=SimConfig(settle_time=0.5, sleep_margin=None))
    assert r.status is SimStatus.SUCCESS, r.diagnosis
    for name, poses in r.log.object_poses.items():
        moved = float(np.linalg.norm(poses[:, :3, 3] - poses[0, :3, 3], axis=1).max())
        R = np.einsum("ji,kjl->kil", poses[0, :3, :3], poses[:, :3, :3])
        turned = float(np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1))).max())
        assert moved < 1e-3 and turned < 1.0, (name, moved, turned)


def test_a_grasp_near_a_blocks_end_holds_on_its_side_faces():
    # foam sim 1412's second block, as demonstrated: the closing line 0.6 mm inside the end face of a 90-mm
    # block, turned 4.7 deg from its width axis: the pads press the side faces (4.7 deg off the closing
    # line), though the centre line leaves through the end face (85 deg), which alone had refused the weld
    spec = ObjectSpec("block", "box", (0.09, 0.07, 0.06), 0.1)
    X = _X_OE(z=0.03, yaw_deg=4.7)  # closing along O's y (the 70-mm width), turned 4.7 deg
    X[:3, 3] = [0.0444, 0.0, 0.03]
    assert _centre_tilt(spec, X) > 80.0  # the case: the centre line's exit is the end face
    g = check_grasp(spec, X, **PAD)
    assert g.held and g.tilt_deg == pytest.approx(4.7, abs=0.01), g
    # side faces turned beyond the friction cone still slip
    X30 = _X_OE(z=0.03, yaw_deg=28.0)  # 79 mm across, inside the stroke
    g30 = check_grasp(spec, X30, **PAD)
    assert not g30.held and g30.reason == "tilt", g30


def _centre_tilt(spec, X_OE):
    """deg, the tilt where the closing line through the TCP leaves the object (the old check's)."""
    from tbbf_planner.sim.grasp_check import _cast

    d = X_OE[:3, 1]
    h = _cast(spec, X_OE[:3, 3], d)
    return math.degrees(math.acos(float(np.clip(h[3] @ d, -1.0, 1.0))))
