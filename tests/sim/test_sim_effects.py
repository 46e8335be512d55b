"""Task effects: what a demonstration did to its objects (``demo_effects``), and the judge's task-effect
criteria on the demonstration's own motion (a kinematic replay, fast) and in the simulation (slow)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.data.tasks import NOVEL_TASKS, TASKS, get_task
from tbbf_planner.scene import Scene
from tbbf_planner.sim.criteria import SuccessCriteria
from tbbf_planner.sim.effects import CONTACT_GAP, Raster, demo_effects, object_tracks, patch_centre
from tbbf_planner.therbligs import Therblig

#: the script's Use motion -> the effect measured on the demonstration
KIND_OF = {"press": "press", "strokes": "cover", "circles": "cover", "tilt": "tilt", "flip": "turn"}
#: each novel task's Use target moved in the "off" scenes
OFF_TARGET = {"board_rolling": "dough_board", "foam_block_flipping": "flip_pad", "plate_scrubbing": "plate",
              "spoon_tilting": "sugar_bowl", "paper_stamping": "paper"}
EFFECT_NAMES = ("cover", "press", "tilt", "dip", "placed")


@pytest.fixture(scope="module")
def kin():
    from tbbf_planner.robot import PandaKinematics

    return PandaKinematics()


_DEMOS: dict = {}


def _demo(task, kin, duration=60.0):
    key = (task, duration)
    if key not in _DEMOS:
        _DEMOS[key] = generate_demonstration(task, "sim", 0, kin=kin,
                                             config=GeneratorConfig(render_image=False, duration=duration))
    return _DEMOS[key]


def _moved(scene: Scene, name: str, dx: float = 0.02, dyaw_deg: float = 10.0) -> Scene:
    X = np.asarray(scene.object(name).X_WO)
    return scene.with_object_pose(name, X[0, 3] + dx, X[1, 3], float(np.arctan2(X[1, 0], X[0, 0])) +
                                  np.radians(dyaw_deg))


def _demo_traj(demo):
    """The demonstration's frames as a trajectory (segments, gripper events at the ends of Grasp/Release)."""
    from tbbf_planner.trajectory import GripperEvent, TimedTrajectory

    segs = demo.segments
    seg_idx = np.zeros(demo.n_frames, dtype=np.int64)
    events, held = [], None
    for i, s in enumerate(segs):
        seg_idx[s.start:s.stop] = i
        at = float(demo.t[min(s.stop, demo.n_frames - 1)])
        if s.therblig is Therblig.GRASP:
            events.append(GripperEvent(at, "close", s.obj))
            held = s.obj
        elif s.therblig is Therblig.RELEASE and held:
            events.append(GripperEvent(at, "open", held))
            held = None
    z = np.zeros_like(demo.q)
    return TimedTrajectory(demo.t, demo.q, z, z, seg_idx, tuple(segs), tuple(events))


def _kinematic_log(demo, scene, segs, moved: str | None = None, moved_scene: Scene | None = None):
    """A :class:`SimLog` of the demonstration's own motion: the objects where it moved them, contact of the
    tool with a Use's object (5 N) where its lowest point reaches the object's top with its contact patch
    over the object; with ``moved`` that
    object stands where ``moved_scene`` has it instead (the motion acts where the demonstration's was)."""
    from tbbf_planner.sim.report import SimLog

    tracks, held, _ = object_tracks(demo, segs, scene)
    n = demo.n_frames
    touches = {nm: np.zeros(n) for nm in scene.object_names}
    if moved is not None:
        tracks[moved] = np.repeat(np.asarray(moved_scene.object(moved).X_WO)[None], n, axis=0)
    for s in segs:
        if s.therblig is not Therblig.USE or not held[s.start] or s.obj is None:
            continue
        P_T = scene.object(held[s.start]).spec.hull_points_O()
        P_O = scene.object(s.obj).spec.hull_points_O()
        raster = Raster(P_O)
        for k in range(s.start, s.stop):
            top = float((P_O @ tracks[s.obj][k][:3, :3].T + tracks[s.obj][k][:3, 3])[:, 2].max())
            c, pts = patch_centre(P_T, tracks[held[s.start]][k])
            X_O = tracks[s.obj][k]
            pts_O = (pts - X_O[:3, 3]) @ X_O[:3, :3]  # the tool's contact patch in O
            lo, hi = P_O.min(axis=0), P_O.max(axis=0)
            over = bool(np.any(np.all((pts_O[:, :2] >= lo[:2]) & (pts_O[:, :2] <= hi[:2]), axis=1))) or \
                raster.mark(pts_O).size > 0
            if c[2] <= top + CONTACT_GAP and over:
                touches[s.obj][k] = 5.0
    z = np.zeros((n, 7))
    return SimLog(demo.t, demo.q, demo.q, z, np.ones(7), np.zeros((n, 2)), np.zeros(n), demo.p_WE, tracks,
                  np.array(held, dtype=object), touches, {nm: np.full(n, "", dtype=object) for nm in touches})


def _effect_verdicts(task, demo, scene_sim: Scene, moved: str | None = None):
    from tbbf_planner.sim import criteria_for_task
    from tbbf_planner.sim.report import evaluate
    from tbbf_planner.sim.simulate import _seg_times

    scene = Scene.from_dict(demo.scene)
    segs = demo.segments
    eff = demo_effects(demo, segs)
    traj = _demo_traj(demo)
    crit = criteria_for_task(task, scene_sim, traj, effects=eff)
    log = _kinematic_log(demo, scene, segs, moved, scene_sim)
    rep = evaluate(crit, log, _seg_times(traj), {})
    return {c.name: c for c in rep.criteria if c.name.startswith(EFFECT_NAMES)}


@pytest.mark.parametrize("task", list(TASKS))
def test_demo_effects_follow_the_script(task, kin):
    """One effect per Use segment, of the kind the script's motion means (a scoop is a dip: the spoon
    touches the sugar), one placement per Release; JSON-able."""
    demo = _demo(task, kin)
    eff = json.loads(json.dumps(demo_effects(demo)))
    spec = get_task(task)
    steps = [s for s in spec.steps if s.therblig is Therblig.USE]
    want = ["dip" if "scoop_force" in s.params else KIND_OF[s.motion] for s in steps]
    assert [u["kind"] for u in eff["uses"]] == want
    assert [u["object"] for u in eff["uses"]] == [s.obj for s in steps]
    assert len(eff["placements"]) == sum(s.therblig is Therblig.RELEASE for s in spec.steps)
    for u in eff["uses"]:
        if u["kind"] in ("press", "cover", "dip"):
            assert u["force"]["max"] > 1.0  # the demonstration touches its object
        if u["kind"] == "cover":
            assert len(u["raster"]["cells"]) > 50


@pytest.mark.parametrize("task", list(TASKS))
def test_the_demonstrations_own_motion_meets_its_effects(task, kin):
    demo = _demo(task, kin)
    verdicts = _effect_verdicts(task, demo, Scene.from_dict(demo.scene))
    assert verdicts and all(c.passed for c in verdicts.values()), [c.detail for c in verdicts.values() if not c.passed]


@pytest.mark.parametrize("task", NOVEL_TASKS)
def test_acting_20mm_10deg_off_the_use_target_fails_a_task_effect(task, kin):
    demo = _demo(task, kin)
    target = OFF_TARGET[task]
    verdicts = _effect_verdicts(task, demo, _moved(Scene.from_dict(demo.scene), target), moved=target)
    failed = [n for n, c in verdicts.items() if not c.passed]
    assert any(target in n or n.startswith("placed") for n in failed), verdicts


def test_effect_criteria_round_trip_through_json(kin, tmp_path):
    from tbbf_planner.sim import criteria_for_task

    demo = _demo("paper_stamping", kin)
    crit = criteria_for_task("paper_stamping", Scene.from_dict(demo.scene), _demo_traj(demo),
                             effects=demo_effects(demo))
    assert {e.kind for e in crit.effects} == {"press"} and crit.placements and all(b.on_object for b in crit.use_bands)
    back = SuccessCriteria.load(crit.save(tmp_path / "c.json"))
    assert back.to_dict() == crit.to_dict()


# ------------------------------------------------------------------------------------ in the simulation
def _replay(task, kin, scene=None, duration=40.0):
    pytest.importorskip("pydrake")
    from tbbf_planner.sim import criteria_for_task, simulate
    from tbbf_planner.timing import retime
    from tbbf_planner.trajectory import JointPath

    demo = _demo(task, kin, duration)
    traj = retime(JointPath.from_demonstration(demo, stride=2), kin=kin).trajectory
    scene = Scene.from_dict(demo.scene) if scene is None else scene
    crit = criteria_for_task(task, scene, traj, effects=demo_effects(demo))
    return simulate(scene, traj, criteria=crit), demo


#: one task per kind of Use, whose seed-0 replay runs by default (CI; about half a minute of CPU each on an
#: idle core): a pick-and-place without Use, a pour (tilt), a circular scrub, a rolled stroke and a flip
DEFAULT_REPLAYS = ("tool_pick_and_place", "cup_pouring", "plate_scrubbing", "board_rolling", "foam_block_flipping")
#: the other tasks' replays (minutes in all) run on request
ALL_REPLAYS = bool(os.environ.get("TBBF_REPLAY_TESTS"))
#: the tasks whose own seed-0 replay fails a criterion today, as measured, with why: a strict expected
#: failure, so the day one passes the test says so.
#:
#: Tissue sweeping passes since its bands are judged where the plan presses (``UseBand.pressed``; the
#: brush is lifted on its return strokes, 0 N planned and demonstrated, which took half the band's
#: samples) and its demonstration lifts the brush in an arch level at its ends and builds the force over a
#: quarter of each, slower, forward stroke with the hand lowering by the bristles' give (generator v10; a
#: plan sampled every 0.2 s had the brush 0.5-3 mm above the tissue while its planned force rose): seeds 0,
#: 11, 12 and 13 succeed (seed 0: 100 % / 96 % of the judged samples in band).
#:
#: The saw (crossbeam cutting), the glue stick and brick A (bricks gluing) have their own compliant
#: ``contact_modulus`` and their strokes take no vertical tremor where pressed (``rests``,
#: :mod:`tbbf_planner.data.tasks`): at the default 5 MPa the saw's stroke force was 0-130 N (37 % / 25 %
#: in band), the glue stroke's 60 % in band and the brick's press peaked at 34 N (band 10-20 N). Bricks
#: gluing's seed 3 failed its glue stroke (78-89 % in band) while its band (+-35 % of the demonstrated
#: median, top 3.08 N) held only 80 % of its own demonstration's force (1.7-3.4 N about 2.3 N): a band
#: now holds the central ``min_fraction`` of the demonstrated force, and it passes (92.9 %).
#: The sponge (surface wiping) holds its
#: bands (95 % / 93 %) since the loop regulates the
#: normal force, its feed-forward's friction is the measured one, and the bands are on the contact
#: force's magnitude, friction included, as the judge measures it.
#:
#: Paper stamping passes since the table has a hydroelastic margin (``ContactConfig.hydroelastic_margin``,
#: 1 mm): without it the lifting stamp leaves the 5-g paper tilted, its edge lands 1 mm inside the table
#: within one 4-ms step and it is thrown off at 4 m/s, spinning up until the state diverges (at 14.15 s: 1.5e3 rad/s, a simulation error naming
#: the paper); with it the paper stays within 0.02 mm of the table (seeds 0, 1 and 2 succeed; seed 2's
#: second inking peaked at 13.0 N against a 12-N band until the press loop's lead term, ``ForceConfig.lead_s``,
#: and now at 11.8 N).
KNOWN_REPLAY_FAILURES: dict[str, str] = {
    "surface_wiping": "the sliding sponge's force spreads too widely (20-50 Hz chatter, std 2.7 N about a 12.6-N "
                      "mean that matches the plan): its bands hold 89.7 / 89.9 % of the judged samples, 90 % "
                      "needed; seed 1 fails too (92.8 / 86.7 %), seed 2 passes; a 1.8-mm change of where the "
                      "sponge is welded moved seed 0 from 94 % (before commit 65c97ec) to 89 %",
}


def _replay_param(task):
    marks = [pytest.mark.slow]
    if task not in DEFAULT_REPLAYS:
        marks.append(pytest.mark.skipif(not ALL_REPLAYS, reason="physics replay: set TBBF_REPLAY_TESTS=1 (minutes)"))
    if task in KNOWN_REPLAY_FAILURES:
        marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_REPLAY_FAILURES[task]))
    return pytest.param(task, marks=marks)


@pytest.mark.parametrize("task", [_replay_param(t) for t in TASKS])
def test_the_demonstrations_replay_meets_every_criterion(task, kin):
    rep, _ = _replay(task, kin)
    assert rep.ok, rep.diagnosis


REPLAYS = pytest.mark.skipif(not ALL_REPLAYS, reason="physics replays: set TBBF_REPLAY_TESTS=1 (minutes each)")


@REPLAYS
@pytest.mark.slow
@pytest.mark.parametrize("task", NOVEL_TASKS)
def test_a_replay_20mm_10deg_off_the_use_target_fails_with_the_effect_named(task, kin):
    demo = _demo(task, kin, 40.0)
    target = OFF_TARGET[task]
    rep, _ = _replay(task, kin, _moved(Scene.from_dict(demo.scene), target))
    failed = [c.name for c in rep.failed()]
    assert any(n.startswith(EFFECT_NAMES) and (target in n or n.startswith("placed")) for n in failed), failed


@REPLAYS
@pytest.mark.slow
@pytest.mark.parametrize("seed", [4])
def test_the_spoons_replay_of_another_seed_meets_every_criterion(seed, kin):
    """Spoon tilting's seed-4 demonstration (40 s) replayed: its scoop's force stays in its band (generator
    v7: 7.0-7.15 N against a 4.5-N ceiling, the retimed path swinging back into the sugar before its quick
    lift)."""
    pytest.importorskip("pydrake")
    from tbbf_planner.sim import criteria_for_task, simulate
    from tbbf_planner.timing import retime
    from tbbf_planner.trajectory import JointPath

    demo = generate_demonstration("spoon_tilting", "sim", seed, kin=kin,
                                  config=GeneratorConfig(render_image=False, duration=40.0))
    traj = retime(JointPath.from_demonstration(demo, stride=2), kin=kin).trajectory
    scene = Scene.from_dict(demo.scene)
    rep = simulate(scene, traj, criteria=criteria_for_task("spoon_tilting", scene, traj, effects=demo_effects(demo)))
    assert rep.ok, rep.diagnosis


# ------------------------------------------------------------------------------------ the stroke force
def test_a_strokes_demonstrated_force_is_its_contact_forces_magnitude(kin):
    """A sponge sliding at a friction of 0.6 presses 10 N: the demonstrated force, like the judge's force
    on the panel, is the contact force's magnitude (about 1.17 times the normal force), and the band
    derived from it holds the magnitude of the script's nominal sliding force."""
    from tbbf_planner.sim import criteria_for_task

    demo = _demo("surface_wiping", kin)
    eff = demo_effects(demo)
    step = [s for s in get_task("surface_wiping").steps if s.therblig is Therblig.USE][0]
    F, mu = step.params["force"], step.params["mu"]
    assert all(u["force"]["core_p50"] > 1.08 * F for u in eff["uses"])  # the vertical part alone is ~F
    crit = criteria_for_task("surface_wiping", Scene.from_dict(demo.scene), _demo_traj(demo), effects=eff)
    assert all(b.force_lo < F * np.hypot(1.0, mu) < b.force_hi for b in crit.use_bands)


@pytest.mark.parametrize(("kwargs", "field"), [({"along": "up"}, "force.along"),
                                              ({"friction_ff": "none"}, "force.friction_ff"),
                                              ({"force_gain": -1.0}, "force.force_gain")])
def test_force_config_names_a_bad_contact_control_field(kwargs, field):
    from tbbf_planner.errors import ValidationError
    from tbbf_planner.sim import ForceConfig

    with pytest.raises(ValidationError) as e:
        ForceConfig(**kwargs)
    assert e.value.field == field


def test_the_measured_friction_replaces_the_planned_one_on_its_line_of_action():
    pytest.importorskip("pydrake")
    from tbbf_planner.sim.force_loop import _with_friction

    r = np.array([0.0, 0.0, -0.03])  # the contact 3 cm below the TCP
    f = np.array([-6.0, 0.0, 10.0])  # 10 N up, 6 N of friction against a stroke towards +x
    w = np.r_[f, np.cross(r, f)]
    f_t = np.array([4.0, 1.0, 0.0])  # the friction measured as the stroke turns
    got = _with_friction(w, f_t)
    want_f = np.array([4.0, 1.0, 10.0])
    np.testing.assert_allclose(got[:3], want_f)
    # the moment of the new force about the TCP, from a point on the planned line of action
    np.testing.assert_allclose(got[3:], np.cross(r, want_f), atol=1e-12)
    np.testing.assert_allclose(_with_friction(w, f[:3] * [1, 1, 0]), w, atol=1e-12)  # unchanged friction


def test_only_a_planned_contact_that_slides_gets_the_stroke_control():
    """A press (no planned friction) and a rolling pin (friction 0.05) keep the planned wrench; a stroke
    whose planned friction reaches a tenth of its normal force gets the measured friction and the
    proportional force, over its whole contact (its reversals, where the planned friction is 0, too)."""
    pytest.importorskip("pydrake")
    from tbbf_planner.sim.force_loop import _sliding

    F = np.zeros((12, 3))
    F[1:4, 2] = 30.0  # a press
    F[5:8, 2], F[5:8, 0] = 30.0, 1.5  # a rolling pin
    F[9:12, 2], F[9:12, 0] = 10.0, [6.0, 0.0, -6.0]  # a stroke through its reversal
    on = np.linalg.norm(F, axis=1) > 1.0
    assert _sliding(F, on, 0.1).tolist() == [False] * 9 + [True] * 3


def test_a_dip_20mm_10deg_off_moves_the_scoop_point_by_its_tolerance(kin):
    """The dip is judged by the demonstration's scoop point, fixed to the spoon: acting where the
    demonstration did with the sugar bowl 20 mm and 10 deg off moves that point, in the bowl's frame, by
    more than ``spot_tol`` (the dip's spot fails by distance, not by a lost contact)."""
    demo = _demo("spoon_tilting", kin)
    target = OFF_TARGET["spoon_tilting"]
    own = _effect_verdicts("spoon_tilting", demo, Scene.from_dict(demo.scene))
    off = _effect_verdicts("spoon_tilting", demo, _moved(Scene.from_dict(demo.scene), target), moved=target)
    name = f"dip_spot[0:{target}]"
    assert own[name].passed and own[f"dip_over_opening[0:{target}]"].passed, own[name].detail
    assert off[f"dip_contact[0:{target}]"].passed and not off[name].passed, off[name].detail
    assert off[name].value >= off[name].threshold
