"""Tests of the distractor library and layout sampling (tbbf_planner.data.distractors, .layouts)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tbbf_planner.data.distractors import DISTRACTOR_LIBRARY
from tbbf_planner.data.layouts import sample_layout
from tbbf_planner.errors import ValidationError
from tbbf_planner.scene import ObjectSpec, Scene, Workspace

STAMP = ObjectSpec("stamp", "box", (0.06, 0.04, 0.07), 0.1, (0.9, 0.9, 0.9), "astronaut", category="tool")
SPONGE = ObjectSpec("sponge", "box", (0.10, 0.07, 0.035), 0.05, (1.0, 1.0, 1.0), "sponge", category="tool",
                    yaw_range=(-math.pi / 2, math.pi / 2))
TRAY = ObjectSpec("tray", "box", (0.30, 0.20, 0.02), 0.5, texture="paper", category="surface")
CUP = ObjectSpec("cup", "cylinder", (0.045, 0.10), 0.2, texture="motorcycle", category="container")
TASK = [STAMP, SPONGE, TRAY, CUP]


def _scene(seed: int = 0, scenario: str = "com") -> Scene:
    return sample_layout(TASK, scenario, np.random.default_rng(seed))



def test_distractor_library() -> None:
    names = [s.name for s in DISTRACTOR_LIBRARY]
    assert len(DISTRACTOR_LIBRARY) >= 12
    assert len(set(names)) == len(names)
    mains = [s.texture for s in DISTRACTOR_LIBRARY]
    assert len(set(mains)) == len(mains), "each distractor has its own main texture"
    assert {s.shape for s in DISTRACTOR_LIBRARY} == {"box", "cylinder", "composite"}
    assert all(s.category == "distractor" for s in DISTRACTOR_LIBRARY)
    ws = Workspace()
    assert all(s.footprint_radius < (ws.r_max - ws.r_min) / 2 for s in DISTRACTOR_LIBRARY)


@pytest.mark.parametrize("seed", range(12))
def test_sample_layout_valid(seed: int) -> None:
    scene = _scene(seed, "com")
    ws = Workspace()
    assert scene.overlapping_pairs(clearance=0.03 - 1e-12) == []
    for o in scene.objects:
        assert ws.contains(o.x, o.y), o.name
        assert scene.table.contains_disc(o.x, o.y, o.spec.footprint_radius)
    task_names = [s.name for s in TASK]
    assert list(scene.object_names[: len(TASK)]) == task_names
    extra = scene.objects[len(TASK):]
    assert 3 <= len(extra) <= 6
    lib = {s.name: s for s in DISTRACTOR_LIBRARY}
    used = set().union(*(s.textures for s in TASK))
    for o in extra:
        assert o.spec == lib[o.name]
        assert not (o.spec.textures - {"plain", "metal", "wood_dark", "cardboard"}) & used
    lo, hi = SPONGE.yaw_range
    assert lo <= scene.object("sponge").yaw <= hi
    assert np.array_equal(scene.X_WB, np.eye(4))


def test_sample_layout_sim_has_only_task_objects() -> None:
    for seed in range(5):
        scene = _scene(seed, "sim")
        assert scene.object_names == tuple(s.name for s in TASK)
    with pytest.raises(ValidationError) as e:
        sample_layout(TASK, "sim", np.random.default_rng(0), distractors=3)
    assert e.value.field == "distractors"


def test_sample_layout_distractor_counts_cover_3_to_6() -> None:
    counts = {len(_scene(seed, "com").objects) - len(TASK) for seed in range(40)}
    assert counts == {3, 4, 5, 6}
    scene = sample_layout([STAMP], "com", np.random.default_rng(0), distractors=5)
    assert len(scene.objects) == 6
    explicit = sample_layout([STAMP], "com", np.random.default_rng(0), distractors=list(DISTRACTOR_LIBRARY[:2]))
    assert explicit.object_names == ("stamp", DISTRACTOR_LIBRARY[0].name, DISTRACTOR_LIBRARY[1].name)


def test_sample_layout_is_deterministic() -> None:
    a = _scene(7)
    b = _scene(7)
    assert a == b and a.to_json() == b.to_json()
    c = _scene(8)
    assert a != c
    # the generator state, not just the seed, decides
    rng = np.random.default_rng(7)
    first = sample_layout(TASK, "com", rng)
    second = sample_layout(TASK, "com", rng)
    assert first == a and second != a


def test_sample_layout_respects_reachable_and_fixed() -> None:
    calls = []

    def left_only(spec: ObjectSpec, x: float, y: float, yaw: float) -> bool:
        calls.append(spec.name)
        return y > 0.0

    scene = sample_layout(TASK, "com", np.random.default_rng(2), reachable=left_only,
                          fixed={"tray": (0.5, -0.2, 0.3)})
    assert scene.object("tray").x == 0.5 and scene.object("tray").y == -0.2 and scene.object("tray").yaw == 0.3
    for name in ("stamp", "sponge", "cup"):
        assert scene.object(name).y > 0.0
    assert set(calls) == {"stamp", "sponge", "cup"}  # only free task objects are checked
    assert scene.overlapping_pairs(0.03 - 1e-12) == []


def test_sample_layout_impossible_requests_raise_clearly() -> None:
    big = ObjectSpec("big_board", "box", (0.5, 0.5, 0.02), 2.0)
    crowd = [big, ObjectSpec("big_board_2", "box", (0.5, 0.5, 0.02), 2.0)]
    with pytest.raises(ValidationError) as e:
        sample_layout(crowd, "sim", np.random.default_rng(0), max_tries=200, restarts=2)
    msg = str(e.value)
    assert "big_board" in msg and "200 tries" in msg and "3 attempts" in msg
    with pytest.raises(ValidationError) as e:
        sample_layout([STAMP], "sim", np.random.default_rng(0), reachable=lambda *a: False, max_tries=100,
                      restarts=0)
    assert "stamp" in str(e.value) and "reachability" in str(e.value)
    with pytest.raises(ValidationError) as e:
        sample_layout([ObjectSpec("huge", "box", (2.0, 2.0, 0.1), 5.0)], "sim", np.random.default_rng(0))
    assert "huge" in str(e.value)
    with pytest.raises(ValidationError) as e:
        sample_layout(TASK, "busy", np.random.default_rng(0))
    assert e.value.field == "scenario"
    with pytest.raises(ValidationError) as e:
        sample_layout(TASK, "com", 42)  # type: ignore[arg-type]
    assert e.value.field == "rng"
    with pytest.raises(ValidationError) as e:
        sample_layout(TASK, "sim", np.random.default_rng(0), fixed={"ghost": (0.5, 0.0, 0.0)})
    assert e.value.field == "fixed"
    with pytest.raises(ValidationError):
        sample_layout([STAMP, STAMP], "sim", np.random.default_rng(0))
