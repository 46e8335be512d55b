"""A sustained force band judged where the plan presses (``UseBand.pressed``), with the share it may leave
out bounded by the demonstration's (``UseBand.max_skip``; :mod:`tbbf_planner.sim.task_criteria`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.sim.criteria import SuccessCriteria, UseBand


def _log(t, force_on: dict):
    from tbbf_planner.sim.report import SimLog

    k = t.size
    z7 = np.zeros((k, 7))
    return SimLog(t, z7, z7, z7, np.ones(7), np.zeros((k, 2)), np.zeros(k), np.zeros((k, 3)), {},
                  np.full(k, "", dtype=object), dict(force_on),
                  {o: np.full(k, "", dtype=object) for o in force_on})


def _verdicts(bands, log):
    from tbbf_planner.sim.report import evaluate

    rep = evaluate(SuccessCriteria(use_bands=tuple(bands)), log, [(0, "U", None, 0.0, float(log.t[-1]) + 1.0)], {})
    return {c.name: c for c in rep.criteria if c.name.startswith("use_force")}


def test_a_pressed_band_round_trips_and_names_its_bad_fields():
    b = UseBand(0.0, 10.0, 4.0, 6.0, 0.9, "tissue", 2, on_object=True, pressed=((1.0, 3.0), (5.0, 7.0)),
                max_skip=0.6, stroke_edge=0.15)
    back = UseBand.from_dict(b.to_dict())
    assert back.to_dict() == b.to_dict() and back.pressed == ((1.0, 3.0), (5.0, 7.0))
    assert UseBand.from_dict({k: v for k, v in b.to_dict().items() if k not in ("pressed", "max_skip",
                                                                                   "stroke_edge")}).pressed is None
    for kw, fld in (({"pressed": ((3.0, 1.0),)}, "use_bands.pressed"), ({"pressed": (("a", 1.0),)}, "use_bands.pressed"),
                    ({"max_skip": 1.5}, "use_bands.max_skip"), ({"stroke_edge": 0.5}, "use_bands.stroke_edge")):
        with pytest.raises(ValidationError) as e:
            UseBand(0.0, 10.0, 4.0, 6.0, **kw)
        assert e.value.field == fld


def test_the_band_judges_the_pressed_spans_less_their_ends_and_counts_a_shortfall():
    """Force in band on the pressed spans and 0 N between them passes; 0 N at a span's ends (its
    touch-down and lift-off) passes too, 0 N in a span's middle fails; a plan that presses less than
    ``1 - max_skip`` of the interval has the missing samples counted as out of band."""
    t = np.arange(0.0, 10.0, 0.01)
    on = ((t >= 1.0) & (t < 3.0)) | ((t >= 5.0) & (t < 7.0))
    band = UseBand(0.0, 10.0, 4.0, 6.0, 0.9, "tissue", 0, on_object=True, pressed=((1.0, 3.0), (5.0, 7.0)),
                   max_skip=0.65, stroke_edge=0.15)
    f = np.where(on, 5.0, 0.0)
    assert _verdicts([band], _log(t, {"tissue": f}))["use_force[0]"].value == pytest.approx(1.0)
    ends = f.copy()
    ends[(t >= 1.0) & (t < 1.25)] = 0.0  # the first stroke's touch-down, within 15 % of its 2-s span
    assert _verdicts([band], _log(t, {"tissue": ends}))["use_force[0]"].passed
    mid = f.copy()
    mid[(t >= 1.6) & (t < 2.2)] = 0.0  # the middle of a stroke
    assert not _verdicts([band], _log(t, {"tissue": mid}))["use_force[0]"].passed
    assert not _verdicts([band], _log(t, {"tissue": np.zeros(t.size)}))["use_force[0]"].passed
    # the plan presses only over the first span: 20 % of the interval against at least 35 %
    one = dataclasses.replace(band, pressed=((1.0, 3.0),))
    c = _verdicts([one], _log(t, {"tissue": f}))["use_force[0]"]
    assert not c.passed and "150 more count as out of band" in c.detail, c.detail
    # without spans every sample of the interval is judged (the weaker check without a demonstration)
    assert not _verdicts([dataclasses.replace(band, pressed=None)], _log(t, {"tissue": f}))["use_force[0]"].passed


@pytest.fixture(scope="module")
def tissue():
    """Tissue sweeping's seed-0 demonstration (40 s), its effects, and its own plan retimed (stride 2)."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.scene import Scene
    from tbbf_planner.sim.effects import demo_effects
    from tbbf_planner.timing import retime
    from tbbf_planner.trajectory import JointPath

    kin = PandaKinematics()
    demo = generate_demonstration("tissue_sweeping", "sim", 0, kin=kin,
                                  config=GeneratorConfig(render_image=False, duration=40.0))
    traj = retime(JointPath.from_demonstration(demo, stride=2), kin=kin).trajectory
    return Scene.from_dict(demo.scene), demo_effects(demo), traj


def _planned_force_log(traj, bands, scale=1.0):
    """A run that exerts ``scale`` times the plan's own contact force on each band's object."""
    t = np.arange(0.0, float(traj.t[-1]), 0.01)
    f = scale * np.interp(t, traj.t, np.linalg.norm(traj.wrench_W[:, :3], axis=1))
    return _log(t, {b.obj: f for b in bands})


def test_a_lifted_brush_is_judged_on_its_strokes_and_a_plan_pressing_nowhere_fails(tissue):
    """Tissue sweeping lifts the brush on its return strokes (0 N planned and demonstrated): its bands are
    judged where the plan presses, so a run that exerts the plan's own force passes, where the whole
    interval (the returns too) would not; a run that plans the contact and gets 0 N fails, and so does a
    plan that plans no contact at all (it cannot exempt itself from its band)."""
    from tbbf_planner.sim import criteria_for_task

    scene, eff, traj = tissue
    bands = criteria_for_task("tissue_sweeping", scene, traj, effects=eff).use_bands
    assert len(bands) == 2 and all(b.pressed and 0.3 < b.max_skip < 1.0 for b in bands)
    followed = _verdicts(bands, _planned_force_log(traj, bands))
    assert all(c.passed for c in followed.values()), [c.detail for c in followed.values()]
    whole = _verdicts([dataclasses.replace(b, pressed=None) for b in bands], _planned_force_log(traj, bands))
    assert not any(c.passed for c in whole.values()), [c.value for c in whole.values()]
    zero = _verdicts(bands, _planned_force_log(traj, bands, scale=0.0))
    assert not any(c.passed for c in zero.values())
    none = dataclasses.replace(traj, wrench_W=np.zeros_like(traj.wrench_W))
    idle = criteria_for_task("tissue_sweeping", scene, none, effects=eff).use_bands
    assert all(b.pressed == () for b in idle)
    verdicts = _verdicts(idle, _planned_force_log(traj, idle))  # even with the force exerted anyway
    assert not any(c.passed for c in verdicts.values()) and all(c.value == 0.0 for c in verdicts.values())


def _demo_traj(demo):
    """The demonstration's frames as a trajectory with its segments (no planned wrench)."""
    from tbbf_planner.trajectory import TimedTrajectory

    seg_idx = np.zeros(demo.n_frames, dtype=np.int64)
    for i, s in enumerate(demo.segments):
        seg_idx[s.start:s.stop] = i
    z = np.zeros_like(demo.q)
    return TimedTrajectory(demo.t, demo.q, z, z, seg_idx, tuple(demo.segments), ())


STROKE_TASKS = ("crossbeam_cutting", "bricks_gluing", "tissue_sweeping", "surface_wiping", "board_rolling",
                "plate_scrubbing")


@pytest.mark.parametrize("seed", [3, 8])
def test_every_sustained_band_holds_its_own_demonstrations_force(seed):
    """The band of every stroke and circle holds the demonstrated force (in the window and on the frames
    it presses, ``_demo_pressed``) for at least ``min_fraction`` of those frames: a band its own
    demonstration fails is no band (bricks gluing's seed 3: its glue stroke's force spread 1.7-3.4 N about
    a 2.3-N median, 80 % inside the median's +-35 %)."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.data.tasks import get_task
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.scene import Scene
    from tbbf_planner.sim import criteria_for_task
    from tbbf_planner.sim.effects import demo_effects
    from tbbf_planner.sim.task_criteria import PRESS_LEVEL, _demo_pressed
    from tbbf_planner.therbligs import Therblig

    kin = PandaKinematics()
    for task in STROKE_TASKS:
        demo = generate_demonstration(task, "sim", seed, kin=kin, config=GeneratorConfig(render_image=False))
        eff = demo_effects(demo)
        crit = criteria_for_task(task, Scene.from_dict(demo.scene), _demo_traj(demo), effects=eff)
        steps = [s for s in get_task(task).steps if s.therblig is Therblig.USE]
        for step, u, b in zip(steps, eff["uses"], crit.use_bands):
            if step.motion not in ("strokes", "circles"):
                continue
            _, _, _, window = _demo_pressed(u["force"], 0.5 * step.params["force"], 0.15, b.min_fraction)
            on = window[window >= PRESS_LEVEL * np.percentile(window, 90)]
            share = float(np.mean((on >= b.force_lo) & (on <= b.force_hi)))
            assert share >= b.min_fraction, (task, seed, share, b.force_lo, b.force_hi)
