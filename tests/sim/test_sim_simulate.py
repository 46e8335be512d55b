"""The Drake simulation check on a hand-made pick-and-place: success, misses, collisions, determinism."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")

from tbbf_planner.sim import (ArmControlConfig, ContactConfig, ForceConfig, ReplayConfig,  # noqa: E402
                              SimConfig, SimStatus, SuccessCriteria, UseBand, default_criteria,
                              pick_place_example, simulate)
from tbbf_planner.errors import ValidationError  # noqa: E402
from tbbf_planner.sim.report import evaluate  # noqa: E402
from tbbf_planner.sim.simulate import _seg_times  # noqa: E402

POSITION_TOL = 0.01  # m, the default target tolerance
TRACKING_TOL = 0.02  # rad, what a well-tuned ID controller keeps on this smooth path


@pytest.fixture(scope="module")
def example():
    return pick_place_example()


@pytest.fixture(scope="module")
def report(example):
    return simulate(example.scene, example.traj)


@pytest.fixture(scope="module")
def short():
    """A quick pick-and-place (about 6 s simulated)."""
    return pick_place_example(move_time=0.6, hold_time=0.6)


def test_pick_and_place_succeeds(example, report):
    assert report.status is SimStatus.SUCCESS, report.diagnosis
    assert report.criterion("tracking_error").value < TRACKING_TOL
    final = report.log.object_poses["block"][-1]
    assert np.linalg.norm(final[:3, 3] - example.X_WO_place[:3, 3]) < POSITION_TOL
    assert report.criterion("final_position[block]").passed
    assert report.criterion("joint_torque").value < 1.0
    # the weld was switched on at (nearly) the pose it was built for: no snap
    (snap,) = report.metrics["weld_snap"]
    assert snap["welded"] and snap["position"] < 0.005 and snap["angle_deg"] < 1.0
    # the block was held during the carry and released at the end
    held = report.log.held
    assert "block" in set(held) and held[-1] == ""


def test_report_per_segment_and_json(example, report, tmp_path):
    assert len(report.segments) == len(example.traj.segments)
    assert [s.therblig for s in report.segments] == [s.therblig.code for s in example.traj.segments]
    tl = next(s for s in report.segments if s.therblig == "TL")
    assert tl.obj == "block" and tl.max_tracking_error <= report.criterion("tracking_error").value
    path = report.save(tmp_path / "report.json")
    d = json.loads(path.read_text())
    assert d["status"] == "success" and {c["name"] for c in d["criteria"]} >= {"tracking_error", "joint_torque"}
    assert all(c["passed"] for c in d["criteria"])
    assert not list(tmp_path.glob(".report.json.*"))  # atomic write leaves no temporary file


def test_ignoring_the_grasp_leaves_the_object(example):
    miss = pick_place_example(with_grasp=False)
    crit = default_criteria(example.scene, example.traj)  # the task still wants the block moved
    r = simulate(miss.scene, miss.traj, criteria=crit)
    assert r.status is SimStatus.FAILED
    c = r.criterion("final_position[block]")
    assert not c.passed and c.value > 0.2
    start = example.X_WO_pick[:3, 3]
    assert np.linalg.norm(r.log.object_poses["block"][-1][:3, 3] - start) < 0.005
    assert any("final_position[block]" in line for line in r.diagnosis)


def test_sweeping_through_a_distractor_is_reported():
    ex = pick_place_example(move_time=0.8, hold_time=0.6, distractor_xy=(0.5, 0.0), distractor_height=0.3)
    r = simulate(ex.scene, ex.traj)
    assert r.status is SimStatus.FAILED
    c = r.criterion("untouched[bottle]")
    assert not c.passed and c.value > 1.0 and c.segment is not None
    assert r.contacts and r.contacts[0].obj == "bottle"
    assert any("bottle" in line for line in r.diagnosis)
    assert "bottle" in r.segments[c.segment].touched
    # the bottle slept (held at its scene pose) until the arm came near, and was simulated before the touch
    assert set(r.metrics["woken"]) == {"bottle"} and r.metrics["woken"]["bottle"] < r.contacts[0].t


def test_a_sleeping_object_is_held_until_something_comes_near():
    """An object the plan never acts on sleeps while nothing is within the margin: a bottle far from the
    path stays asleep all run; one 4.5 cm beside the block wakes at the start and is simulated from
    then on, resting where it stood, untouched, as in a run without sleeping."""
    far = pick_place_example(move_time=0.6, hold_time=0.6, distractor_xy=(0.3, 0.45))
    r = simulate(far.scene, far.traj, config=SimConfig(settle_time=0.1))
    assert r.status is SimStatus.SUCCESS, r.diagnosis
    assert r.metrics["asleep_at_end"] == ["bottle"] and r.metrics["woken"] == {}
    poses = r.log.object_poses["bottle"]
    # held still, to the weld's compliance: SAP's weld lets it sag under gravity by a fixed amount that
    # grows with the step squared (0.03 mm at the 4-ms step, 0.07 mm at 6 ms, 0.12 mm at 8 ms), settling
    # within a tenth of a second, and there it stays
    sag = np.abs(poses - poses[0]).max(axis=(1, 2))
    late = sag[sag.size // 2:]
    assert sag.max() < 1e-4 and np.ptp(late) < 1e-6, (sag.max(), np.ptp(late))
    near = pick_place_example(move_time=0.6, hold_time=0.6, distractor_xy=(0.40, -0.15))
    cfg = SimConfig(settle_time=0.1)
    r = simulate(near.scene, near.traj, config=cfg)
    assert r.metrics["woken"] == {"bottle": 0.0} and r.metrics["asleep_at_end"] == []
    assert r.criterion("untouched[bottle]").passed
    poses = r.log.object_poses["bottle"]
    assert np.abs(poses[:, 2, 3] - poses[0, 2, 3]).max() < 1e-3
    r_off = simulate(near.scene, near.traj, config=dataclasses.replace(cfg, sleep_margin=None))
    assert r_off.metrics["woken"] == {} and r_off.metrics["asleep_at_end"] == []
    assert r.status is r_off.status


def test_use_band_on_a_press(short):
    ex = pick_place_example(move_time=0.6, hold_time=0.6, press_depth=0.004, press_time=1.0)
    a, b = ex.use_interval
    inner = (a + 0.3, b - 0.3)  # the middle of the press, where the block is pushed onto the table
    ok = dataclasses.replace(default_criteria(ex.scene, ex.traj), use_bands=(UseBand(*inner, 2.0, 200.0),))
    r = simulate(ex.scene, ex.traj, criteria=ok)
    assert r.criterion("use_force[0]").passed, r.diagnosis
    assert r.criterion("use_force[0]").therblig == "U"
    too_hard = dataclasses.replace(ok, use_bands=(UseBand(*inner, 500.0, 600.0),))
    r2 = evaluate(too_hard, r.log, _seg_times(ex.traj), r.metrics)
    assert r2.status is SimStatus.FAILED and not r2.criterion("use_force[0]").passed


def test_deterministic(short):
    cfg = SimConfig(settle_time=0.2)
    r1 = simulate(short.scene, short.traj, config=cfg)
    r2 = simulate(short.scene, short.traj, config=cfg)
    assert r1.status is SimStatus.SUCCESS, r1.diagnosis
    np.testing.assert_array_equal(r1.log.q, r2.log.q)
    np.testing.assert_array_equal(r1.log.object_poses["block"], r2.log.object_poses["block"])
    assert [c.to_dict() for c in r1.criteria] == [c.to_dict() for c in r2.criteria]


def test_html_replay_is_self_contained(short, tmp_path):
    out = tmp_path / "replay.html"
    r = simulate(short.scene, short.traj, config=SimConfig(settle_time=0.1, replay=ReplayConfig(fps=10.0)),
                 html=out)
    assert r.html == str(out) and out.exists()
    text = out.read_text()
    assert "<html" in text.lower() and "three" in text.lower()
    assert not re.search(r"<script[^>]*src\s*=\s*[\"']?https?:", text, flags=re.I)


def test_sim_error_is_a_result_not_a_traceback(short, monkeypatch):
    import importlib

    sim_mod = importlib.import_module("tbbf_planner.sim.simulate")  # the module, not the function

    def boom(*_a, **_k):
        raise RuntimeError("solver diverged")

    monkeypatch.setattr(sim_mod, "_run", boom)
    r = simulate(short.scene, short.traj)
    assert r.status is SimStatus.SIM_ERROR and "solver diverged" in r.diagnosis[0]
    assert json.loads(r.to_json())["status"] == "sim_error"


def test_a_run_over_its_wall_clock_budget_stops_with_a_diagnosis(short):
    from tbbf_planner.sim.simulate import SimConfig

    r = simulate(short.scene, short.traj, config=SimConfig(max_wall_time=0.05))
    assert r.status is SimStatus.SIM_ERROR and "max_wall_time" in r.diagnosis[0]
    with pytest.raises(ValidationError, match="max_wall_time"):
        SimConfig(max_wall_time=0.0)


def test_criteria_naming_unknown_objects_are_rejected(short):
    from tbbf_planner.errors import ValidationError

    with pytest.raises(ValidationError, match="untouchable"):
        simulate(short.scene, short.traj, criteria=SuccessCriteria(untouchable=("teapot",)))


@pytest.mark.parametrize("task", ["paper_stamping", "board_rolling"])
def test_task_scenes_rest_still_on_the_table(task):
    """Every object of a task scene (thin paper, boards, composites, cylinders) stays where it lies while
    the arm holds still: no sinking into the table, no launch."""
    from tbbf_planner.data.tasks import get_task, task_objects
    from tbbf_planner.robot import load_description
    from tbbf_planner.data.layouts import sample_layout
    from tbbf_planner.therbligs import Segment, Therblig
    from tbbf_planner.trajectory import TimedTrajectory

    scene = sample_layout(task_objects(get_task(task)), "com", np.random.default_rng(0))
    q0 = np.asarray(load_description().q_nominal)
    t = np.linspace(0.0, 1.0, 11)
    hold = TimedTrajectory(t, np.tile(q0, (11, 1)), np.zeros((11, 7)), np.zeros((11, 7)), np.zeros(11, int),
                           (Segment(Therblig.REST, 0, 11),))
    r = simulate(scene, hold, config=SimConfig(settle_time=0.5))
    assert r.status is SimStatus.SUCCESS, r.diagnosis
    # a rigid clutter cylinder on the table is a point contact at its rim, which settles by 1.4 mm at a
    # 3-ms step and 2.2 mm at the 4-ms default (red_mug; every other object 0.1 mm): well short of the
    # centimetre a box sank with point contact, which this test exists to catch
    for name, poses in r.log.object_poses.items():
        assert np.linalg.norm(poses[-1][:3, 3] - poses[0][:3, 3]) < 3e-3, name


def test_grasp_missed_when_the_object_is_not_where_planned(short):
    moved = short.scene.with_object_pose("block", 0.62, -0.15, 0.0)  # 12 cm from the planned grasp
    crit = default_criteria(short.scene, short.traj)
    r = simulate(moved, short.traj, criteria=crit, config=SimConfig(settle_time=0.2))
    (snap,) = r.metrics["weld_snap"]
    assert not snap["welded"] and snap["planned_tcp_to_object"] > 0.05
    assert set(r.log.held) == {""}
    assert not r.criterion("final_position[block]").passed


def test_tool_path_criterion_and_log_npz(report, example, tmp_path):
    log = report.log
    seg = next(i for i, s in enumerate(example.traj.segments) if s.therblig.code == "TL")
    a, b = _seg_times(example.traj)[seg][3:5]
    m = (log.t >= a) & (log.t < b)
    X = log.object_poses["block"][m]
    p_OE = np.einsum("kji,kj->ki", X[:, :3, :3], log.p_WE[m] - X[:, :3, 3])
    ref = p_OE + np.array([0.005, 0.0, 0.0])  # a reference 5 mm off the simulated path
    for tol, ok in ((0.01, True), (0.002, False)):
        band = UseBand(a, b, 0.0, 1e3, min_fraction=0.01, obj="block", segment=seg, path_t=log.t[m],
                       path_p_OE=ref, path_tol=tol)
        r = evaluate(SuccessCriteria(use_bands=(band,)), log, _seg_times(example.traj), {})
        c = r.criterion("tool_path[0]")
        assert c.passed is ok and abs(c.value - 0.005) < 1e-6
    with np.load(log.save_npz(tmp_path / "log.npz")) as z:
        assert z["q"].shape == log.q.shape and "pose__block" in z.files


def test_force_loop_tracks_a_planned_constant_press_force():
    """A tool pressed onto a surface with a planned constant contact force: the simulated contact force
    stays in the Use band [F/2, 3F/2] (the force loop corrects what position control adds or misses)."""
    F = 20.0
    ex = pick_place_example(move_time=0.6, hold_time=0.6, press_depth=0.004, press_time=3.0)
    a, b = ex.use_interval
    W = np.zeros((ex.traj.t.size, 6))
    W[(ex.traj.t >= a) & (ex.traj.t < b), 2] = F  # the table pushes the held block up on the hand
    traj = dataclasses.replace(ex.traj, wrench_W=W)
    edge = 0.15 * (b - a)
    band = UseBand(a + edge, b - edge, 0.5 * F, 1.5 * F, 0.9)
    crit = dataclasses.replace(default_criteria(ex.scene, traj), use_bands=(band,))
    r = simulate(ex.scene, traj, criteria=crit)
    c = r.criterion("use_force[0]")
    assert c.passed, c.detail
    m = (r.log.t >= band.t_start) & (r.log.t < band.t_stop)
    assert abs(float(np.median(r.log.env_force[m])) - F) < 0.25 * F
    assert r.criterion("tracking_error").passed


@pytest.mark.parametrize(("part", "kwargs", "field"), [
    ("arm", {"joint_stiffness": (600.0,) * 6}, "arm.joint_stiffness"),
    ("arm", {"joint_damping": (1.0,) * 6 + (-1.0,)}, "arm.joint_damping"),
    ("arm", {"joint_stiffness": None}, "arm.joint_damping"),
    ("force", {"speed": 0.0}, "force.speed"),
    ("force", {"admittance": -1.0}, "force.admittance"),
])
def test_sim_config_validation_names_the_field(part, kwargs, field):
    parts = {"arm": ArmControlConfig, "force": ForceConfig}
    with pytest.raises(ValidationError) as e:
        SimConfig(**{part: parts[part](**kwargs)})
    assert e.value.field == field


def test_the_log_period_in_effect():
    assert SimConfig().sample_dt == SimConfig().log_dt
    assert SimConfig(log_dt=None).sample_dt == SimConfig().time_step
    assert SimConfig(time_step=0.006, log_dt=None).sample_dt == 0.006
    for bad in (0.001, 0.0, -0.01, float("nan")):
        with pytest.raises(ValidationError) as e:
            SimConfig(time_step=0.004, log_dt=bad)
        assert e.value.field == "log_dt"


@pytest.mark.parametrize("xy", [(0.46, -0.01), (0.5, 0.03), (0.47, 0.04)])
def test_a_knock_between_two_samples_is_still_seen(xy):
    """The hand sweeping through a 30-cm bottle at these spots knocks it within one or two plant steps;
    logged every 10 ms that touch can fall between the samples ("success", the bottle thrown up to 0.3 m,
    at a 4- or an 8-ms step); logged every plant step (``log_dt`` None) the judge sees it and names the
    bottle."""
    ex = pick_place_example(move_time=0.8, hold_time=0.6, distractor_xy=xy, distractor_height=0.3)
    r = simulate(ex.scene, ex.traj, config=SimConfig(log_dt=None))
    assert r.metrics["log_dt"] == SimConfig().time_step
    assert r.status is SimStatus.FAILED
    assert not r.criterion("untouched[bottle]").passed


def test_sim_config_parts_must_be_their_configs():
    with pytest.raises(ValidationError) as e:
        SimConfig(force={"guard": None})
    assert e.value.field == "force"
    assert SimConfig(force=None).force is None  # no force loop



def test_force_guard_config():
    assert SimConfig().force.guard == 15.0 and SimConfig(force=ForceConfig(guard=None)).force.guard is None
    with pytest.raises(ValidationError) as e:
        ForceConfig(guard=0.0)
    assert e.value.field == "force.guard"


def test_cylinder_mesh_hint_bounds_the_sagitta():
    from tbbf_planner.sim.bodies import mesh_resolution_hint

    # a flat 27-cm plate: the hint is the chord whose sagitta is mesh_sagitta, not the 2-cm thickness
    h = mesh_resolution_hint(0.02, 0.135, 0.0025)
    assert h == pytest.approx(np.sqrt(8 * 0.135 * 0.0025))
    r = 0.135
    assert r * (1 - np.cos(h / (2 * r))) <= 0.0025  # the exact sagitta of that chord
    # a tall glue stick keeps its smallest dimension; a box ignores the radius rule; a floor of 5 mm
    assert mesh_resolution_hint(0.05, 0.025, 0.0025) == 0.05
    assert mesh_resolution_hint(0.02, None, 0.0025) == 0.02
    assert mesh_resolution_hint(0.001, None, 0.0025) == 0.005
    with pytest.raises(ValidationError, match="mesh_sagitta"):
        SimConfig(contact=ContactConfig(mesh_sagitta=0.0))


def test_torques_are_checked_against_the_given_limits(short):
    """``simulate(limits=...)``: the same run, its torque ratio against the given ``tau_max``."""
    from tbbf_planner.robot import PandaLimits

    datasheet = PandaLimits.load()
    half = dataclasses.replace(datasheet, tau_max=datasheet.tau_max / 2)
    cfg = SimConfig(settle_time=0.2)
    r1 = simulate(short.scene, short.traj, config=cfg)
    r2 = simulate(short.scene, short.traj, config=cfg, limits=half)
    np.testing.assert_array_equal(r1.log.tau_max, datasheet.tau_max)
    np.testing.assert_array_equal(r2.log.tau_max, datasheet.tau_max / 2)
    np.testing.assert_array_equal(r2.log.tau, r1.log.tau)  # the limits change the check, not the run
    np.testing.assert_allclose(r2.log.torque_ratio, 2 * r1.log.torque_ratio, rtol=1e-12, atol=0)
    assert r2.criterion("joint_torque").value == pytest.approx(2 * r1.criterion("joint_torque").value, rel=1e-12)
    with pytest.raises(ValidationError, match="limits"):
        simulate(short.scene, short.traj, limits="limits.yaml")


def test_plot_sim_writes_a_png_with_the_therblig_key(short, tmp_path):
    """``sim.png``: written, and its figure legend names each therblig shaded, in the band colour."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgb

    from tbbf_planner.sim import plot_sim
    from tbbf_planner.sim.plots import _figure
    from tbbf_planner.therbligs import THERBLIG_COLORS, Therblig

    r = simulate(short.scene, short.traj, config=SimConfig(settle_time=0.2))
    criteria = default_criteria(short.scene, short.traj)
    shown = sorted({Therblig.from_code(s.therblig) for s in r.segments})
    fig = _figure(r, criteria=criteria)
    try:
        (key,) = fig.legends
        assert [x.get_text() for x in key.get_texts()] == [f"{th.code}  {th.title}" for th in shown]
        assert [p.get_facecolor()[:3] for p in key.get_patches()] == [to_rgb(THERBLIG_COLORS[th]) for th in shown]
    finally:
        plt.close(fig)
    out = plot_sim(r, tmp_path / "sim.png", criteria=criteria)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_stateless_arm_controller_matches_drakes_inverse_dynamics_controller(short):
    """With ki = 0 the arm's inverse dynamics is a stateless sum of gains (no continuous state for the
    simulator to integrate); with ki > 0 it is Drake's InverseDynamicsController. At a negligible ki the
    two runs are the same to rounding."""
    from tbbf_planner.sim.diagram import build_diagram
    from tbbf_planner.sim.planned import pair_events, planned_object_poses

    grasps = pair_events(short.traj, list(short.scene.object_names))
    _, X_HOs = planned_object_poses(short.scene, short.traj)
    states = {}
    for ki in (0.0, 1e-9):
        sim = build_diagram(short.scene, short.traj, SimConfig(arm=ArmControlConfig(ki=ki)), grasps, X_HOs)
        states[ki] = sim.diagram.CreateDefaultContext().num_continuous_states()
    assert states == {0.0: 0, 1e-9: 7}
    cfg = SimConfig(settle_time=0.2)
    r0 = simulate(short.scene, short.traj, config=cfg)
    r1 = simulate(short.scene, short.traj, config=dataclasses.replace(cfg, arm=ArmControlConfig(ki=1e-9)))
    assert r0.status is SimStatus.SUCCESS and r1.status is SimStatus.SUCCESS, (r0.diagnosis, r1.diagnosis)
    np.testing.assert_allclose(r0.log.q, r1.log.q, atol=1e-8)
    np.testing.assert_allclose(r0.log.tau, r1.log.tau, atol=1e-5)
    np.testing.assert_allclose(r0.log.object_poses["block"], r1.log.object_poses["block"], atol=1e-8)


def test_robot_side_pairs_are_the_pairs_across_the_sides(short):
    """The logged contacts read only the pairs that join the robot's side and the environment: they are
    those of all pairs (contact_pairs) whose bodies lie on different sides, with the same forces, with
    and without a held object; the robot's base and first link never meet the table."""
    from tbbf_planner.sim.contacts import contact_pairs, robot_side_pairs
    from tbbf_planner.sim.diagram import build_diagram
    from tbbf_planner.sim.planned import pair_events, planned_object_poses
    from tbbf_planner.sim.simulate import _start

    cfg = SimConfig()
    grasps = pair_events(short.traj, list(short.scene.object_names))
    _, X_HOs = planned_object_poses(short.scene, short.traj)
    sim = build_diagram(short.scene, short.traj, cfg, grasps, X_HOs)
    assert not sim.labels.robot_hydroelastic  # the robot meets objects as point contact
    simulator, _root, pc = _start(sim, short.scene, short.traj, cfg)
    first_links = {sim.plant.GetBodyByName("panda_link0").index(), sim.plant.GetBodyByName("panda_link1").index()}
    world = sim.plant.world_body().index()
    seen = {"robot-block": 0, "held-table": 0}
    for t in np.linspace(0.1, float(grasps[0].t_close) + 0.45, 12):
        simulator.AdvanceTo(float(t))
        res = sim.plant.get_contact_results_output_port().Eval(pc)
        everything = contact_pairs(res, sim.labels)
        assert not any({a, b} & first_links and world in (a, b) for a, b, _ in everything)
        for held in ("", "block"):
            want = []
            for a, b, f_B in everything:
                sa, sb = sim.labels.on_robot_side(a, held), sim.labels.on_robot_side(b, held)
                if sa != sb:
                    want.append((a, b, -f_B) if sa else (b, a, f_B))
            got = robot_side_pairs(res, sim.labels, held)
            assert [(a, b) for a, b, _ in got] == [(a, b) for a, b, _ in want]
            for (_, _, f1), (_, _, f2) in zip(got, want):
                np.testing.assert_allclose(f1, f2)
            seen["robot-block"] += sum(held == "" and sim.labels.object_of.get(b) == "block" for _, b, _ in got)
            seen["held-table"] += sum(held == "block" and b == world for _, b, _ in got)
    assert seen["robot-block"] > 0 and seen["held-table"] > 0, seen  # both kinds of pair were compared


@pytest.mark.parametrize("xy", [(0.46, -0.01), (0.5, 0.03)])
def test_a_knock_between_two_samples_moves_the_object(xy):
    """The same knocks logged every 10 ms (the default): the touch may fall between two samples, but the
    bottle's pose does not lie: ``undisturbed[bottle]`` fails, naming when it was knocked."""
    ex = pick_place_example(move_time=0.8, hold_time=0.6, distractor_xy=xy, distractor_height=0.3)
    r = simulate(ex.scene, ex.traj)
    assert r.metrics["log_dt"] == SimConfig().log_dt
    c = r.criterion("undisturbed[bottle]")
    assert not c.passed and c.value > 0.005 and "knocked at" in c.detail
    assert r.status is SimStatus.FAILED


def test_an_object_nothing_touches_is_undisturbed():
    ex = pick_place_example(move_time=0.8, hold_time=0.6, distractor_xy=(0.3, 0.3), distractor_height=0.3)
    r = simulate(ex.scene, ex.traj)
    c = r.criterion("undisturbed[bottle]")
    assert c.passed and c.value < 1e-3, c
