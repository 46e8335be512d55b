"""Spoon tilting's demonstration: a guarded approach onto the sugar (the 10-Hz recording shows the spoon
slowing down before it touches, then the force building) and a pour with the spoon's pour point over the
mug's opening. Measured the way the judge measures a demonstration (:func:`~tbbf_planner.sim.effects.
object_tracks`: the spoon where the demonstrated hand carries it)."""

from __future__ import annotations

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.scene import Scene
from tbbf_planner.sim.effects import _in_frame, demo_effects, object_tracks, pour_point, tilt_of
from tbbf_planner.therbligs import Therblig

#: m/s, the largest descent speed of the spoon's lowest point over its last 5 mm above the deepest dip
GUARDED_SPEED = 0.03


@pytest.fixture(scope="module")
def kin():
    from tbbf_planner.robot import PandaKinematics

    return PandaKinematics()


def _spoon(seed, kin):
    demo = generate_demonstration("spoon_tilting", "sim", seed, kin=kin,
                                  config=GeneratorConfig(render_image=False, duration=40.0))
    scene = Scene.from_dict(demo.scene)
    tracks, _, _ = object_tracks(demo, demo.segments, scene)
    uses = [s for s in demo.segments if s.therblig is Therblig.USE]
    return demo, scene, tracks, uses


def _lowest(scene, tracks, frames):
    P = scene.object("spoon").spec.hull_points_O()
    return np.array([float((P @ tracks["spoon"][k][:3, :3].T + tracks["spoon"][k][:3, 3])[:, 2].min()) for k in frames])


@pytest.mark.parametrize("seed", [0, 1])
def test_the_scoop_slows_down_before_it_touches_the_sugar(seed, kin):
    demo, scene, tracks, uses = _spoon(seed, kin)
    dip = uses[0]
    frames = np.arange(dip.start, dip.stop)
    z = _lowest(scene, tracks, frames)
    deep = int(np.argmin(z))
    near = np.flatnonzero(z[:deep + 1] <= z[deep] + 0.005)
    first = int(near[0])
    assert np.all(np.diff(near) == 1), "the spoon comes down once onto the sugar"
    speed = -np.diff(z[first - 1:deep + 1]) * demo.rate_hz  # m/s, into each frame of the last 5 mm
    # a guarded approach: over its last 5 mm the spoon moves slowly, over several 10-Hz frames
    # (generator v6: 7 cm within 3 frames, 0.1-0.3 m/s at the touch)
    assert deep - first >= 4, (first, deep, z[first - 2:deep + 1])
    assert speed.max() <= GUARDED_SPEED, speed
    # the scoop's force builds once the spoon rests on the sugar: at most a third of the demonstrated
    # peak before the spoon's lowest point first comes within 1 mm of the sugar's surface (the bowl's top)
    eff = demo_effects(demo)["uses"][0]
    assert eff["kind"] == "dip" and z[deep] < eff["top_z"]
    touch = int(np.flatnonzero(z <= eff["top_z"] + 0.001)[0])
    f_E = np.asarray(demo.wrench_E)[frames, :3]
    f = np.linalg.norm(f_E - np.median(f_E[z > eff["top_z"] + 0.01], axis=0), axis=1)
    assert touch > 0 and f[:touch].max() <= eff["force"]["max"] / 3, (touch, f[:touch + 3], eff["force"])


@pytest.mark.parametrize("seed", [0, 1])
def test_the_pour_point_is_over_the_mugs_opening(seed, kin):
    demo, scene, tracks, uses = _spoon(seed, kin)
    pour = uses[1]
    assert pour.obj == "mug"
    frames = np.arange(pour.start, pour.stop)
    tilts = np.array([tilt_of(tracks["spoon"][k]) for k in frames])
    k = int(frames[np.argmax(tilts)])
    P = scene.object("spoon").spec.hull_points_O()
    p = _in_frame(tracks["mug"][k], pour_point(P, tracks["spoon"][k]))
    radius = scene.object("mug").spec.size[0]
    # within a centimetre of the mug's axis, a 4.5-cm rim (generator v6: 26-41 mm from it)
    assert float(np.hypot(p[0], p[1])) <= 0.01 < radius, p


#: m, how far beside the sugar bowl's rim the hand (the TCP, between the fingers) stays at the deepest dip
HAND_BESIDE_RIM = 0.015


@pytest.mark.parametrize("scenario,seed", [("sim", 0), ("com", 1), ("sim", 2718281)])
def test_the_hand_stays_beside_the_sugar_bowl_while_the_spoon_dips(scenario, seed, kin):
    """The spoon is held at its middle and dips with an end: the hand stays beside the bowl. (Generator v7
    put the middle of a level lowest edge over the bowl's centre - com seed 1 and sim seed 2718281 here -
    with the hand 2-3 cm above the bowl's top: in simulation the fingers pressed into the bowl at 34 N.)"""
    demo = generate_demonstration("spoon_tilting", scenario, seed, kin=kin, config=GeneratorConfig(render_image=False))
    scene = Scene.from_dict(demo.scene)
    tracks, _, _ = object_tracks(demo, demo.segments, scene)
    dip = [s for s in demo.segments if s.therblig is Therblig.USE][0]
    frames = np.arange(dip.start, dip.stop)
    k = int(frames[np.argmin(_lowest(scene, tracks, frames))])
    p_E = _in_frame(tracks["sugar_bowl"][k], np.asarray(demo.p_WE)[k])
    radius = scene.object("sugar_bowl").spec.size[0]
    assert float(np.hypot(p_E[0], p_E[1])) >= radius + HAND_BESIDE_RIM, p_E
    eff = demo_effects(demo)["uses"][0]  # and the spoon still dips into the bowl, near its middle
    assert eff["kind"] == "dip" and float(np.hypot(*eff["spot_O"])) <= 0.01, eff


@pytest.mark.parametrize("seed", [0, 1])
def test_the_spoon_leaves_the_sugar_slowly(seed, kin):
    """After the press the spoon first rises slowly, over several frames, through the first centimetre
    above the sugar (generator v7: one frame there, then 4-7 cm a frame; a path interpolated through such
    knots swings 2-3 mm back into the sugar just as the press ends)."""
    demo, scene, tracks, uses = _spoon(seed, kin)
    frames = np.arange(uses[0].start, uses[0].stop)
    z = _lowest(scene, tracks, frames) - demo_effects(demo)["uses"][0]["top_z"]
    after = z[int(np.argmin(z)):]
    rise = after[int(np.flatnonzero(after <= 0.001)[-1]) + 1:]  # from the last frame on the sugar
    near = int(np.count_nonzero(rise[:np.flatnonzero(rise > 0.011)[0]] > 0.001))
    assert near >= 2, np.round(rise[:6] * 1e3, 1)
