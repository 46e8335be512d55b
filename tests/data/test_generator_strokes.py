"""The demonstration's strokes: a stroke's contact force is recorded only while its tool is down on the target."""

from __future__ import annotations

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.scene import Scene
from tbbf_planner.sim.effects import object_tracks, tcp_poses
from tbbf_planner.therbligs import Therblig


@pytest.fixture(scope="module")
def kin():
    from tbbf_planner.robot import PandaKinematics

    return PandaKinematics()


@pytest.mark.parametrize("seed", [0, 5])
def test_a_lifted_return_strokes_force_is_on_only_while_the_brush_is_down(kin, seed):
    """Tissue sweeping lifts the brush 15 mm on each return stroke. Wherever a Use frame records a contact
    force (the wrist force in W less its median over the frames with the brush 5 mm or more above the
    target, i.e. less the brush's weight), the brush's lowest point is on the target's top (within
    1.5 mm: the hand's tremor moves it by about 1 mm): the force builds after the touch-down and is let
    off before the lift. (A force switched on 3 mm above the target put a recorded 5 N 1.7-2.0 mm above
    it at 10 Hz in these seeds.)"""
    demo = generate_demonstration("tissue_sweeping", "sim", seed, kin=kin,
                                  config=GeneratorConfig(render_image=False))
    scene = Scene.from_dict(demo.scene)
    tracks, held, _ = object_tracks(demo, demo.segments, scene)
    X_WE = tcp_poses(demo)
    f_W = np.einsum("kij,kj->ki", X_WE[:, :3, :3], np.asarray(demo.wrench_E)[:, :3])
    uses = [s for s in demo.segments if s.therblig is Therblig.USE]
    assert len(uses) == 2
    for s in uses:
        k = np.arange(s.start, s.stop)
        tool, target = held[s.start], s.obj
        P_T, P_O = scene.object(tool).spec.hull_points_O(), scene.object(target).spec.hull_points_O()
        low = np.array([(P_T @ tracks[tool][i][:3, :3].T + tracks[tool][i][:3, 3])[:, 2].min() for i in k])
        top = np.array([(P_O @ tracks[target][i][:3, :3].T + tracks[target][i][:3, 3])[:, 2].max() for i in k])
        gap = low - top
        up = gap > 0.005
        assert up.sum() > 10 and (gap < 0.0005).sum() > 10  # lifted returns and strokes on the target
        force = np.linalg.norm(f_W[k] - np.median(f_W[k][up], axis=0), axis=1)
        pressed = force > 1.5
        assert pressed.sum() > 10
        assert gap[pressed].max() < 0.0015, (target, float(gap[pressed].max()))


@pytest.mark.parametrize(("task", "seed"), [("bricks_gluing", 2), ("crossbeam_cutting", 0)])
def test_a_pressed_stroke_with_rests_has_no_vertical_tremor(kin, task, seed):
    """A stroke with ``rests`` (the glue stick on brick B, the saw on the beam) presses its tool on the
    surface, which takes the hand's vertical tremor: where the tool presses, the TCP's height is the one
    of the same demonstration drawn without positional tremor (the same random draws, scaled by 0), to
    0.05 mm in the median; away from the surface the 0.8-mm tremor shows (it lifted the glue stick,
    pressed 0.8 mm into its soft glue, off the brick in the simulated replay)."""
    from tbbf_planner.data.tasks import get_task

    demo = generate_demonstration(task, "sim", seed, kin=kin, config=GeneratorConfig(render_image=False))
    still = generate_demonstration(task, "sim", seed, kin=kin,
                                   config=GeneratorConfig(render_image=False, tremor_pos_std=0.0))
    steps = [s for s in get_task(task).steps if s.therblig is Therblig.USE]
    uses = [s for s in demo.segments if s.therblig is Therblig.USE]
    assert len(uses) == len(steps) and any(st.motion == "strokes" and st.params.get("rests") for st in steps)
    dz = np.abs(demo.p_WE[:, 2] - still.p_WE[:, 2])
    for s, st in zip(uses, steps):
        if st.motion != "strokes":
            continue  # the brick's press
        k = np.arange(s.start, s.stop)
        X_WE = tcp_poses(demo)[k]
        f_W = np.einsum("kij,kj->ki", X_WE[:, :3, :3], np.asarray(demo.wrench_E)[k, :3])
        force = np.linalg.norm(f_W - np.median(f_W[:5], axis=0), axis=1)  # the Use starts above the surface
        pressed = force > 0.7 * force.max()
        assert pressed.sum() >= 10 and force.max() > 2.0
        d = dz[k][pressed]  # the force's ramps let part of the tremor through
        assert np.median(d) < 5e-5 and np.percentile(d, 75) < 2e-4, (s, np.percentile(d, [50, 75, 100]))
    assert np.percentile(dz, 90) > 5e-4  # elsewhere the hand trembles (without ``rests``, pressed too: 0.5 mm)
