"""The distractor library: household clutter that the "com" (complex) scenario adds to a task's layout.

:func:`distractor_pool` is the part of the library that may join a given task: entries sharing a name or a
non-generic texture with a task object are left out, so clutter never looks like a task object.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from tbbf_planner.scene import ObjectSpec, Part

__all__ = ["DISTRACTOR_LIBRARY", "SHAREABLE_TEXTURES", "distractor_pool"]

#: Household clutter for the "com" (complex) scenario: distinct shapes, colours and textures, unrelated to
#: the tasks. Every entry has its own photo texture, so no two look alike or match each other.
DISTRACTOR_LIBRARY: tuple[ObjectSpec, ...] = (
    ObjectSpec("red_mug", "composite", (), 0.30, (0.85, 0.2, 0.15), "coffee", parts=(
        Part("cylinder", (0.040, 0.095), color=(0.9, 0.35, 0.3), texture="coffee"),
        Part("box", (0.030, 0.012, 0.060), xyz=(0.052, 0.0, 0.018), color=(0.85, 0.25, 0.2), texture="plain"),
    ), category="distractor"),
    ObjectSpec("soda_can", "cylinder", (0.033, 0.122), 0.35, (0.9, 0.9, 0.95), "coins_silver",
               category="distractor"),
    ObjectSpec("blue_book", "box", (0.21, 0.15, 0.035), 0.45, (0.6, 0.7, 1.0), "astronaut_suit",
               category="distractor"),
    ObjectSpec("green_book", "box", (0.18, 0.125, 0.028), 0.35, (0.7, 1.0, 0.7), "chelsea", category="distractor"),
    ObjectSpec("cereal_box", "box", (0.16, 0.06, 0.22), 0.40, (1.0, 0.95, 0.8), "rocket", category="distractor"),
    ObjectSpec("orange", "cylinder", (0.038, 0.070), 0.18, (1.0, 0.6, 0.2), "sponge", category="distractor",
               yaw_range=(-math.pi, math.pi)),
    ObjectSpec("green_apple", "cylinder", (0.040, 0.075), 0.20, (0.6, 0.95, 0.4), "grass", category="distractor"),
    ObjectSpec("water_bottle", "composite", (), 0.55, (0.7, 0.85, 1.0), "gravel_blue", parts=(
        Part("cylinder", (0.034, 0.19), color=(0.75, 0.9, 1.0), texture="gravel_blue"),
        Part("cylinder", (0.016, 0.045), xyz=(0.0, 0.0, 0.19), color=(0.95, 0.95, 0.95), texture="plain"),
    ), category="distractor"),
    ObjectSpec("tissue_box", "box", (0.22, 0.115, 0.09), 0.15, (1.0, 1.0, 1.0), "ihc_b", category="distractor"),
    ObjectSpec("notebook", "box", (0.24, 0.17, 0.012), 0.30, (1.0, 1.0, 1.0), "text_note", category="distractor"),
    ObjectSpec("tape_roll", "composite", (), 0.12, (0.95, 0.95, 0.9), "moon", parts=(
        Part("cylinder", (0.050, 0.048), color=(0.95, 0.95, 0.9), texture="moon"),
        Part("cylinder", (0.020, 0.050), color=(0.55, 0.4, 0.25), texture="cardboard"),
    ), category="distractor"),
    ObjectSpec("pen_holder", "composite", (), 0.40, (0.3, 0.3, 0.35), "brick_grey", parts=(
        Part("box", (0.14, 0.08, 0.03), color=(0.5, 0.5, 0.55), texture="brick_grey"),
        Part("cylinder", (0.025, 0.11), xyz=(-0.035, 0.0, 0.03), color=(0.3, 0.3, 0.4), texture="metal"),
        Part("cylinder", (0.018, 0.14), xyz=(0.040, 0.01, 0.03), rpy=(0.0, 0.0, 0.0), color=(0.9, 0.8, 0.2),
             texture="plain"),
    ), category="distractor"),
    ObjectSpec("jam_jar", "composite", (), 0.45, (0.8, 0.3, 0.4), "ihc", parts=(
        Part("cylinder", (0.042, 0.10), color=(0.85, 0.5, 0.55), texture="ihc"),
        Part("cylinder", (0.044, 0.018), xyz=(0.0, 0.0, 0.10), color=(0.9, 0.8, 0.3), texture="metal"),
    ), category="distractor"),
    ObjectSpec("photo_frame", "composite", (), 0.35, (0.4, 0.25, 0.15), "motorcycle_b", parts=(
        Part("box", (0.14, 0.03, 0.012), color=(0.45, 0.3, 0.2), texture="wood_dark"),
        # the picture leans back over the base: its foot set 5 mm to the front so that the frame's centre
        # of mass lies 7 mm inside the base (at +5 mm it lay 0.08 mm inside the edge and the frame fell over
        # by itself in the simulation; tests/sim/test_sim_physics.py)
        Part("box", (0.13, 0.008, 0.10), xyz=(0.0, -0.005, 0.008), rpy=(-0.35, 0.0, 0.0), color=(1.0, 1.0, 1.0),
             texture="motorcycle_b"),
    ), category="distractor"),
    ObjectSpec("toy_blocks", "composite", (), 0.25, (0.9, 0.5, 0.2), "hubble_b", parts=(
        Part("box", (0.07, 0.07, 0.05), color=(1.0, 0.8, 0.5), texture="hubble_b"),
        Part("box", (0.05, 0.05, 0.045), xyz=(0.0, 0.0, 0.05), rpy=(0.0, 0.0, 0.6), color=(0.6, 0.8, 1.0),
             texture="retina"),
    ), category="distractor"),
)


#: Generic part materials that distractors may share with task objects without looking alike.
SHAREABLE_TEXTURES: frozenset[str] = frozenset({"plain", "metal", "wood_dark", "cardboard"})


def distractor_pool(task_objects: Sequence[ObjectSpec]) -> list[ObjectSpec]:
    """The library entries, in library order, that share neither a name nor a texture outside
    :data:`SHAREABLE_TEXTURES` with any of ``task_objects``."""
    names = {s.name for s in task_objects}
    used_tex: set[str] = set().union(*(s.textures for s in task_objects)) if task_objects else set()
    return [s for s in DISTRACTOR_LIBRARY
            if s.name not in names and not ((s.textures - SHAREABLE_TEXTURES) & used_tex)]
