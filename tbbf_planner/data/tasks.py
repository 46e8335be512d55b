"""The eleven tasks: six training tasks and five novel tasks, each a long-horizon therblig script.

A :class:`TaskSpec` names its objects, the therblig steps in order, the object each step acts on,
the end-effector motion relative to that object, the contact-force profile during Use and the
payload carried during Transport Loaded. The demonstration generator (:mod:`tbbf_planner.data.generator`)
turns a script into a 60-s, 10-Hz kinesthetic-looking recording; later stages use the same
definitions for success criteria.

Motion vocabulary of a step (``Step.motion``):

``hold``       stay still (Rest).
``hover``      hesitate where the hand is, drifting a few mm (Delay).
``transport``  move to the start pose of the next step through a lifted, curved path
               (Transport Empty / Loaded); with ``obj=None`` it goes to the home pose.
``grasp``      descend from the pre-grasp pose onto the object and close the gripper (Grasp).
``release``    lower the held object onto the target (or back to where it was picked, ``at_origin``),
               let the surface take its weight and open the gripper (Release).
``strokes``    back-and-forth tool strokes on the target's top surface under a normal force
               (wiping, sweeping, sawing, rolling) along ``angle`` in the target's frame; the tool is
               turned by ``tool_yaw`` (rad, default 0) from the stroke direction (a rolling pin lies
               across its strokes); with ``rests`` the surface takes the hand's vertical tremor where
               the tool presses on it (a pressed tool cannot tremble into and out of its surface);
               with ``lift_return`` the tool is lifted on each return stroke, in an arch 15 mm high that
               is level where it leaves and meets the surface, and the force builds after the
               touch-down and is let off before the lift, each over a quarter of the forward stroke
               (sweeping); with ``sink`` (m) the hand lowers by that much at the nominal force (the
               tool's own give: a brush's bristles bend).
``circles``    small circles with a normal force while advancing (scrubbing).
``press``      vertical presses of the held object onto the target (stamping, gluing): by default
               a compliant press whose force builds over the last 2 cm (a brick into mortar); with
               ``stiff`` the hand first comes to rest on the surface and the force then builds while
               the tool compresses by ``compression`` m (default 0.002; a rubber stamp).
``tilt``       rotate the held object about the hand's x axis above the target and back
               (pouring, spoon tilting); may hand over payload (``mass_out``) or pick some up; with
               ``scoop_force`` it dips the held object into the target's content (its top) until the
               object's lowest point is ``scoop_depth`` m (default 0) below it, over the place
               ``(dx, dy)``, after the tilt: quickly to 12 mm above the content, then a guarded
               approach onto it, and the force builds once it rests there, the object sinking
               ``scoop_sink`` m (default 0) into the content at the nominal force; with ``pour_over`` the hand
               follows the turn so that the held object's pour point (the lowest edge of its top face)
               ends over the place ``(dx, dy)`` of the target's top (a spoon poured into a mug's
               opening) instead of the object's frame being held at ``(dx, dy)``.
``flip``       rotate the held object about the hand's y axis (the finger axis) by a large angle and keep
               it (flipping); the following Release places it in its new orientation. The Franka hand's
               body runs along its y axis, so a large turn about x would put the hand's side into the table
               at the Release; a turn about the finger axis keeps the hand and wrist above the object.

The novel tasks (rolling, flipping, scrubbing, tilting, stamping) contain patterns the training tasks
do not: sustained high normal force on long strokes, a kept large wrist rotation, circular contact
motion, scooping contact, and short high-force impulses.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import Therblig

__all__ = ["Step", "Grasp", "TaskSpec", "TASKS", "TRAINING_TASKS", "NOVEL_TASKS", "get_task", "task_objects"]

R, TE, D, G, U, TL, RL = (Therblig.REST, Therblig.TRANSPORT_EMPTY, Therblig.DELAY, Therblig.GRASP,
                          Therblig.USE, Therblig.TRANSPORT_LOADED, Therblig.RELEASE)

_MOTIONS = {"hold", "hover", "transport", "grasp", "release", "strokes", "circles", "press", "tilt", "flip"}
_ALLOWED = {
    R: {"hold"}, D: {"hover"}, TE: {"transport"}, TL: {"transport"}, G: {"grasp"}, RL: {"release"},
    U: {"strokes", "circles", "press", "tilt", "flip"},
}


@dataclass(frozen=True)
class Step:
    """One therblig step of a task script.

    Attributes:
        therblig: the therblig this step is labelled with.
        obj: the object it acts on (Grasp: the grasped object; Use/Release: the target; Transport:
            the destination's object, None for home; Rest/Delay: None).
        duration: (min, max) s of a human's duration for this step.
        motion: the motion primitive (module docstring).
        params: primitive parameters (SI units; angles in rad).
        optional: probability in [0, 1) that a human skips this step (0 = always present).
    """

    therblig: Therblig
    obj: str | None
    duration: tuple[float, float]
    motion: str
    params: Mapping[str, float | str | bool] = field(default_factory=dict)
    optional: float = 0.0

    def __post_init__(self) -> None:
        if self.motion not in _MOTIONS:
            raise ValidationError(f"unknown motion {self.motion!r}", field="motion", expected=", ".join(sorted(_MOTIONS)))
        if self.motion not in _ALLOWED[self.therblig]:
            raise ValidationError(f"motion {self.motion!r} does not fit", therblig=self.therblig.code,
                                  field="motion", expected=", ".join(sorted(_ALLOWED[self.therblig])))
        lo, hi = self.duration
        if not 0 < lo <= hi:
            raise ValidationError(f"duration {self.duration}", therblig=self.therblig.code, field="duration",
                                  expected="0 < min <= max seconds")
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))


@dataclass(frozen=True)
class Grasp:
    """How the hand holds an object: TCP height above the object's base (m), grasp yaw in the
    object frame (rad), and the object's rotational symmetry about z used to pick the grasp yaw
    nearest the hand's (pi for boxes, 0 for none, a small value for cylinders = any yaw).

    A top-down grasp of a tall object holds it at most 1.5 cm below its top: the Franka hand's
    collision model (a 5-cm-radius cylinder across the palm) reaches 2.3 cm above the TCP.

    ``x`` (m) moves the TCP along the hand's x axis (before ``tilt``, i.e. horizontally in the object's
    xy plane, turning with the grasp yaw) and ``tilt`` (rad) turns the hand about its own y axis (the
    finger axis) from pointing straight down: a grasp of a box's top edge with the hand leaning over it
    (``tilt`` < 0 leans the hand's back towards +x, so pair it with ``x`` > 0). Both 0 by default: a
    centred, top-down grasp."""

    z: float
    yaw: float = 0.0
    symmetry: float = 3.141592653589793
    x: float = 0.0
    tilt: float = 0.0


@dataclass(frozen=True)
class TaskSpec:
    """A task: objects (as :class:`tbbf_planner.scene.ObjectSpec` keyword dicts), grasps and the script."""

    name: str
    title: str
    novel: bool
    objects: tuple[Mapping, ...]
    grasps: Mapping[str, Grasp]
    steps: tuple[Step, ...]
    yaw_range: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        names = [o["name"] for o in self.objects]
        if len(set(names)) != len(names):
            raise ValidationError("duplicate object names", field=f"tasks.{self.name}.objects")
        for i, st in enumerate(self.steps):
            if st.obj is not None and st.obj not in names:
                raise ValidationError(f"step {i} acts on unknown object {st.obj!r}",
                                      field=f"tasks.{self.name}.steps[{i}]", therblig=st.therblig.code,
                                      expected="one of " + ", ".join(names))
            if st.therblig is G and st.obj not in self.grasps:
                raise ValidationError(f"no grasp defined for {st.obj!r}", field=f"tasks.{self.name}.grasps")

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(o["name"] for o in self.objects)


def _box(name, size, mass, color, texture, category="tool", **material):
    return MappingProxyType({"name": name, "shape": "box", "size": tuple(size), "mass": mass,
                             "color": tuple(color), "texture": texture, "category": category, **material})


def _cyl(name, radius, height, mass, color, texture, category="tool", **material):
    return MappingProxyType({"name": name, "shape": "cylinder", "size": (radius, height), "mass": mass,
                             "color": tuple(color), "texture": texture, "category": category, **material})


def _s(th, obj, dur, motion, optional=0.0, **params) -> Step:
    return Step(th, obj, dur, motion, params, optional)


PI = 3.141592653589793
_START = (_s(R, None, (1.0, 3.5), "hold"),)
_END = (_s(TE, None, (2.5, 4.0), "transport"), _s(R, None, (1.0, 2.0), "hold"))


def _pick(obj, *, delay=0.5, te=(2.5, 4.0), g=(1.5, 2.5)):
    return (_s(TE, obj, te, "transport"), _s(D, None, (0.6, 1.6), "hover", optional=1 - delay),
            _s(G, obj, g, "grasp"))


# A tool that slides on its target under force has its own ``friction``: Drake combines it with the
# target's (the simulator's default 0.8) as 2 mu1 mu2 / (mu1 + mu2), which then equals the ``mu`` of its
# strokes in the demonstration's wrench (saw 0.31 -> 0.45, glue 0.19 -> 0.3, brush 0.36 -> 0.5, sponge
# 0.48 -> 0.6, scrub brush 0.3 -> 0.44); at the default 0.8 a pressed stroke stick-slips in the simulator.
#
# A tool that presses or slides on its target has its own ``contact_modulus`` where the real tool gives way
# under its working force. A compliant box or cylinder of modulus E meets a flat surface over an area A
# with a stiffness of about E A / (d / 2), d its smallest dimension (Drake's hydroelastic pressure grows
# from 0 at the surface to E at the depth d / 2). At the simulator's default 5 MPa every one of these
# contacts is 1e5-1e6 N/m, stiffer than the arm holding the tool (a few kN/m at the TCP): the saw, the
# glue stick and the brush chattered on and off their targets and the brick's press overshot.
# - the brush (1e4 Pa, about 3-5 kN/m): bristles bend 1-2 mm under the sweep's 5 N (its strokes'
#   ``sink``: 1.5 mm at 5 N, 1.2 mm at 4 N, about 3.3 kN/m; without it the hand of a 10-Hz demonstration
#   sampled every 0.2 s stayed up to 0.6 mm above the dustpan while its planned force rose);
# - the glue stick (5e4 Pa, about 4 kN/m over its 5-cm face): the stick's soft glue squashes about 0.8 mm
#   under the stroke's 3 N;
# - brick A (1e5 Pa, about 28 kN/m over its 12 x 6 cm face): the glue film spread on brick B, squeezed
#   between the bricks by the press (0.6 mm at 16 N); it is given to brick A, whose only other contact is
#   the table it is picked from (0.12 mm under its own 3.4 N), so that brick B stays stiff on the table;
# - the saw (3e4 Pa, about 6 kN/m over the 5 x 6 cm of blade on the beam): 2 mm at the stroke's 12 N, the
#   saw's blade flexing and its handle yielding in a two-finger grip; 1e5 Pa (20 kN/m) left the beam
#   rocking on the table at the strokes' top speed (87 % / 86 % of the band's samples in band).
TASKS_LIST: tuple[TaskSpec, ...] = (
    # ------------------------------------------------------------------ training tasks
    TaskSpec(
        "tool_pick_and_place", "Tool pick-and-place", False,
        objects=(_box("screwdriver", (0.17, 0.03, 0.03), 0.12, (0.8, 0.2, 0.2), "rocket"),
                 _box("pliers", (0.15, 0.05, 0.025), 0.22, (0.2, 0.3, 0.8), "coins"),
                 _box("tool_tray", (0.30, 0.20, 0.03), 0.6, (0.6, 0.6, 0.6), "motorcycle_b", "container")),
        grasps={"screwdriver": Grasp(0.02), "pliers": Grasp(0.015)},
        steps=(*_START, *_pick("screwdriver"), _s(TL, "tool_tray", (3.0, 5.0), "transport"),
               _s(RL, "tool_tray", (1.5, 2.5), "release", dx=-0.06, dy=-0.04, dyaw=0.0),
               *_pick("pliers", delay=0.3), _s(TL, "tool_tray", (3.0, 5.0), "transport"),
               _s(RL, "tool_tray", (1.5, 2.5), "release", dx=0.06, dy=0.04, dyaw=0.0), *_END),
        yaw_range={"tool_tray": (-0.4, 0.4)},
        # side by side in the tray (4 cm either side of its long axis): the 17-cm screwdriver and the
        # 15-cm pliers, 12 cm apart along it, would overlap by 4 cm on the same line
        description="Pick a screwdriver and pliers from the table and put both into the tool tray."),
    TaskSpec(
        "crossbeam_cutting", "Crossbeam cutting", False,
        objects=(_box("saw", (0.22, 0.05, 0.03), 0.35, (0.7, 0.7, 0.75), "camera", friction=0.31,
                      contact_modulus=3e4),
                 _box("crossbeam", (0.34, 0.06, 0.05), 0.5, (0.8, 0.6, 0.4), "wood_dark", "workpiece"),
                 _box("tool_mat", (0.24, 0.14, 0.01), 0.1, (0.2, 0.5, 0.2), "grass", "surface")),
        grasps={"saw": Grasp(0.02)},
        steps=(*_START, *_pick("saw"), _s(TL, "crossbeam", (2.5, 4.0), "transport"),
               _s(U, "crossbeam", (8.0, 12.0), "strokes", amp=0.10, cycles=6, angle=PI / 2, cx=-0.06,
                  force=12.0, mu=0.45, depth=0.01, rests=True),
               _s(TL, "crossbeam", (1.5, 2.5), "transport"),
               _s(U, "crossbeam", (8.0, 12.0), "strokes", amp=0.10, cycles=6, angle=PI / 2, cx=0.06,
                  force=12.0, mu=0.45, depth=0.01, rests=True),
               _s(TL, "tool_mat", (2.5, 4.0), "transport"),
               _s(RL, "tool_mat", (1.5, 2.5), "release", dx=0.0, dy=0.0, dyaw=0.0), *_END),
        yaw_range={"crossbeam": (-0.5, 0.5)},
        description="Saw two cuts across a crossbeam, then lay the saw on its mat."),
    TaskSpec(
        "bricks_gluing", "Bricks gluing", False,
        objects=(_cyl("glue", 0.025, 0.12, 0.15, (0.9, 0.8, 0.2), "text", friction=0.19, contact_modulus=5e4),
                 _box("brick_a", (0.12, 0.06, 0.05), 0.35, (0.7, 0.3, 0.2), "retina", "workpiece",
                      contact_modulus=1e5),
                 _box("brick_b", (0.12, 0.06, 0.05), 0.35, (0.7, 0.35, 0.25), "gravel", "workpiece")),
        grasps={"glue": Grasp(0.105, symmetry=0.01), "brick_a": Grasp(0.035)},
        steps=(*_START, *_pick("glue"), _s(TL, "brick_b", (2.5, 4.0), "transport"),
               _s(U, "brick_b", (4.0, 6.0), "strokes", amp=0.08, cycles=2, angle=0.0, force=3.0, mu=0.3,
                  tool_len=0.12, rests=True),
               _s(TL, "glue", (2.5, 4.0), "transport"),
               _s(RL, "glue", (1.5, 2.5), "release", at_origin=True),
               *_pick("brick_a", delay=0.4), _s(TL, "brick_b", (3.0, 4.5), "transport"),
               _s(U, "brick_b", (3.0, 5.0), "press", presses=1, force=20.0, hold=0.6),
               _s(RL, "brick_b", (1.5, 2.5), "release", dx=0.0, dy=0.0, dyaw=0.0, on_top=True), *_END),
        yaw_range={"brick_a": (-0.6, 0.6), "brick_b": (-0.6, 0.6)},
        description="Spread glue on brick B with the glue stick, put the stick back, press brick A onto brick B."),
    TaskSpec(
        "tissue_sweeping", "Tissue sweeping", False,
        objects=(_box("brush", (0.18, 0.05, 0.04), 0.15, (0.3, 0.2, 0.1), "chelsea", friction=0.36,
                      contact_modulus=1e4),
                 _box("tissue", (0.12, 0.12, 0.004), 0.01, (0.95, 0.95, 0.95), "paper", "surface"),
                 _box("dustpan", (0.20, 0.18, 0.015), 0.2, (0.1, 0.4, 0.7), "coffee", "container")),
        grasps={"brush": Grasp(0.025)},
        steps=(*_START, *_pick("brush"), _s(TL, "tissue", (2.5, 4.0), "transport"),
               _s(U, "tissue", (6.0, 9.0), "strokes", amp=0.12, cycles=3, angle=0.0, force=5.0, mu=0.5,
                  lift_return=True, rests=True, sink=0.0015),
               _s(TL, "dustpan", (1.5, 3.0), "transport"),
               _s(U, "dustpan", (4.0, 6.0), "strokes", amp=0.10, cycles=2, angle=0.0, force=4.0, mu=0.5,
                  lift_return=True, rests=True, sink=0.0012),
               _s(TL, "brush", (2.5, 4.0), "transport"),
               _s(RL, "brush", (1.5, 2.5), "release", at_origin=True), *_END),
        description="Sweep a tissue with a brush, then sweep into the dustpan, and put the brush back."),
    TaskSpec(
        "surface_wiping", "Surface wiping", False,
        objects=(_box("sponge", (0.10, 0.07, 0.04), 0.05, (0.95, 0.85, 0.2), "astronaut",
                      contact_modulus=3e4, friction=0.48),
                 _box("panel", (0.32, 0.22, 0.01), 0.8, (0.5, 0.5, 0.55), "moon", "surface")),
        grasps={"sponge": Grasp(0.025)},
        steps=(*_START, *_pick("sponge"), _s(TL, "panel", (2.5, 4.0), "transport"),
               _s(U, "panel", (8.0, 12.0), "strokes", amp=0.16, cycles=5, angle=0.0, cy=-0.05, advance=0.04,
                  force=10.0, mu=0.6),
               _s(TL, "panel", (1.5, 2.5), "transport"),
               _s(U, "panel", (8.0, 12.0), "strokes", amp=0.16, cycles=5, angle=0.0, cy=0.05, advance=0.04,
                  force=10.0, mu=0.6),
               _s(TL, "sponge", (2.5, 4.0), "transport"),
               _s(RL, "sponge", (1.5, 2.5), "release", at_origin=True), *_END),
        yaw_range={"panel": (-0.3, 0.3)},
        description="Wipe a panel in two zig-zag passes with a sponge and put the sponge back."),
    TaskSpec(
        "cup_pouring", "Cup pouring", False,
        objects=(_cyl("cup", 0.035, 0.10, 0.20, (0.9, 0.9, 0.95), "astronaut"),
                 _cyl("bowl", 0.075, 0.06, 0.3, (0.6, 0.2, 0.2), "coffee", "container"),
                 _box("coaster", (0.11, 0.11, 0.008), 0.05, (0.4, 0.3, 0.2), "gravel", "surface")),
        grasps={"cup": Grasp(0.085, symmetry=0.01)},
        steps=(*_START, *_pick("cup"), _s(TL, "bowl", (3.0, 4.5), "transport"),
               _s(U, "bowl", (4.0, 6.0), "tilt", angle=1.1, height=0.16, dx=-0.06, mass_out=0.1),
               _s(TL, "bowl", (1.5, 2.5), "transport"),
               _s(U, "bowl", (4.0, 6.0), "tilt", angle=1.4, height=0.14, dx=0.04, mass_out=0.1),
               _s(TL, "coaster", (2.5, 4.0), "transport"),
               _s(RL, "coaster", (1.5, 2.5), "release", dx=0.0, dy=0.0, dyaw=0.0), *_END),
        description="Pour a cup of grains into a bowl and set the cup on a coaster."),
    # ------------------------------------------------------------------ novel tasks
    TaskSpec(
        "board_rolling", "Board rolling", True,
        objects=(_box("rolling_pin", (0.32, 0.05, 0.05), 0.45, (0.85, 0.7, 0.5), "coffee_saucer",
                      friction=0.05),
                 _box("dough_board", (0.34, 0.26, 0.02), 1.0, (0.9, 0.85, 0.7), "paper", "surface",
                      contact_modulus=3e4)),
        # the pin lies across its strokes (``tool_yaw``: it rolls, it does not slide along its own axis),
        # the two passes side by side (cy = -/+5 cm), each over the board's whole length
        grasps={"rolling_pin": Grasp(0.035)},
        steps=(*_START, *_pick("rolling_pin"), _s(TL, "dough_board", (2.5, 4.0), "transport"),
               _s(U, "dough_board", (8.0, 12.0), "strokes", amp=0.14, cycles=3, angle=PI / 2, tool_yaw=PI / 2,
                  cy=-0.05, force=30.0, mu=0.05),
               _s(TL, "dough_board", (1.5, 2.5), "transport"),
               _s(U, "dough_board", (8.0, 12.0), "strokes", amp=0.14, cycles=3, angle=PI / 2, tool_yaw=PI / 2,
                  cy=0.05, force=30.0, mu=0.05),
               _s(TL, "rolling_pin", (2.5, 4.0), "transport"),
               _s(RL, "rolling_pin", (1.5, 2.5), "release", at_origin=True), *_END),
        yaw_range={"dough_board": (-0.3, 0.3)},
        description="Roll dough on a board in two long, heavily pressed passes; put the pin back."),
    TaskSpec(
        "foam_block_flipping", "Foam-block flipping", True,
        objects=(_box("foam_block_a", (0.09, 0.07, 0.06), 0.03, (0.2, 0.7, 0.9), "hubble"),
                 _box("foam_block_b", (0.09, 0.07, 0.06), 0.03, (0.9, 0.4, 0.7), "motorcycle"),
                 # a 1-cm rubber mat (1 MPa): softer than the simulator's default 5 MPa, at which a thin
                 # compliant pad under a block standing on its end is numerically unstable at a 3-ms step
                 _box("flip_pad", (0.26, 0.16, 0.01), 0.1, (0.3, 0.3, 0.3), "camera", "surface",
                      contact_modulus=1e6)),
        # the hand leans 45 deg over the block's top edge (palm clear of it) and turns 90 deg about the
        # finger axis, from leaning one way to leaning the other: never horizontal, so the wrist stays
        # above the pad when the block is set down on its end
        grasps={"foam_block_a": Grasp(0.053, symmetry=PI, x=0.038, tilt=-PI / 4),
                "foam_block_b": Grasp(0.053, symmetry=PI, x=-0.038, tilt=PI / 4)},
        steps=(*_START, *_pick("foam_block_a"), _s(TL, "flip_pad", (3.0, 4.5), "transport"),
               _s(U, "flip_pad", (3.0, 4.5), "flip", angle=1.57, height=0.14, dx=-0.06),
               _s(RL, "flip_pad", (1.5, 2.5), "release", dx=-0.06, dy=0.0, keep_orientation=True),
               *_pick("foam_block_b", delay=0.4), _s(TL, "flip_pad", (3.0, 4.5), "transport"),
               _s(U, "flip_pad", (3.0, 4.5), "flip", angle=-1.57, height=0.14, dx=0.06),
               _s(RL, "flip_pad", (1.5, 2.5), "release", dx=0.06, dy=0.0, keep_orientation=True), *_END),
        yaw_range={"flip_pad": (-0.3, 0.3)},
        description="Grip each foam block by its top edge with the hand leaning 45 deg, turn it 90 deg about the "
                    "finger axis (the hand leaning the other way) and stand it on its end on a pad."),
    TaskSpec(
        "plate_scrubbing", "Plate scrubbing", True,
        # a 9 x 5 cm dish brush on a 27-cm dinner plate: each scrubbing area (circles of 2 cm about
        # x = -/+4 cm, advancing 2 cm) keeps the brush's whole face on the plate
        # wet bristles on glazed ceramic: the brush's friction 0.3 meets the plate's 0.8 as Drake's
        # 2 mu1 mu2 / (mu1 + mu2) = 0.44, and the demonstration's wrench has the same mu 0.45 (a pressed
        # brush at mu >= 0.7 stick-slips once per circle in the simulator)
        objects=(_box("scrub_brush", (0.09, 0.05, 0.05), 0.12, (0.2, 0.6, 0.3), "rocket",
                      contact_modulus=3e4, friction=0.3),
                 _cyl("plate", 0.135, 0.02, 0.5, (0.95, 0.95, 0.9), "ihc", "surface")),
        grasps={"scrub_brush": Grasp(0.035)},
        steps=(*_START, *_pick("scrub_brush"), _s(TL, "plate", (2.5, 4.0), "transport"),
               _s(U, "plate", (7.0, 10.0), "circles", radius=0.02, cycles=7, cx=-0.02, advance=0.02,
                  force=18.0, mu=0.45),
               _s(TL, "plate", (1.5, 2.5), "transport"),
               _s(U, "plate", (7.0, 10.0), "circles", radius=0.02, cycles=7, cx=0.06, advance=0.02,
                  force=18.0, mu=0.45),
               _s(TL, "scrub_brush", (2.5, 4.0), "transport"),
               _s(RL, "scrub_brush", (1.5, 2.5), "release", at_origin=True), *_END),
        description="Scrub a plate with small pressed circles in two areas; put the brush back."),
    TaskSpec(
        "spoon_tilting", "Spoon tilting", True,
        objects=(_box("spoon", (0.16, 0.035, 0.02), 0.05, (0.75, 0.75, 0.8), "text"),
                 _cyl("sugar_bowl", 0.055, 0.07, 0.3, (0.3, 0.5, 0.8), "chelsea", "container", contact_modulus=2e5),
                 _cyl("mug", 0.045, 0.09, 0.3, (0.8, 0.5, 0.2), "coins", "container")),
        grasps={"spoon": Grasp(0.017)},
        steps=(*_START, *_pick("spoon"), _s(TL, "sugar_bowl", (2.5, 4.0), "transport"),
               _s(U, "sugar_bowl", (4.0, 6.0), "tilt", angle=0.5, height=0.08, dx=0.0, mass_out=-0.03,
                  scoop_force=3.0, scoop_sink=0.004),
               _s(TL, "mug", (2.5, 4.0), "transport"),
               _s(U, "mug", (4.0, 6.0), "tilt", angle=-1.2, height=0.12, dx=0.0, mass_out=0.03, pour_over=True),
               _s(TL, "spoon", (2.5, 4.0), "transport"),
               _s(RL, "spoon", (1.5, 2.5), "release", at_origin=True), *_END),
        description="Scoop sugar with a spoon, tilt it over the mug to pour, put the spoon back."),
    TaskSpec(
        "paper_stamping", "Paper stamping", True,
        objects=(_cyl("stamp", 0.025, 0.08, 0.15, (0.5, 0.2, 0.1), "rocket"),
                 _box("ink_pad", (0.10, 0.07, 0.015), 0.1, (0.1, 0.1, 0.4), "gravel", "surface",
                      contact_modulus=3e4),
                 _box("paper", (0.21, 0.15, 0.002), 0.005, (0.97, 0.97, 0.97), "paper", "surface")),
        grasps={"stamp": Grasp(0.06, symmetry=0.01)},
        steps=(*_START, *_pick("stamp"), _s(TL, "ink_pad", (2.0, 3.5), "transport"),
               _s(U, "ink_pad", (2.0, 3.0), "press", presses=1, force=8.0, hold=0.3, stiff=True,
                  compression=0.001),
               _s(TL, "paper", (2.0, 3.5), "transport"),
               _s(U, "paper", (2.0, 3.0), "press", presses=1, force=35.0, hold=0.15, dx=-0.04, stiff=True,
                  compression=0.0003),
               _s(TL, "ink_pad", (2.0, 3.5), "transport"),
               _s(U, "ink_pad", (2.0, 3.0), "press", presses=1, force=8.0, hold=0.3, stiff=True,
                  compression=0.001),
               _s(TL, "paper", (2.0, 3.5), "transport"),
               _s(U, "paper", (2.0, 3.0), "press", presses=1, force=35.0, hold=0.15, dx=0.04, stiff=True,
                  compression=0.0003),
               _s(TL, "stamp", (2.0, 3.5), "transport"),
               _s(RL, "stamp", (1.5, 2.5), "release", at_origin=True), *_END),
        yaw_range={"paper": (-0.3, 0.3)},
        description="Ink a stamp and stamp the paper twice with short hard presses; put the stamp back."),
)

TASKS: Mapping[str, TaskSpec] = MappingProxyType({t.name: t for t in TASKS_LIST})
TRAINING_TASKS: tuple[str, ...] = tuple(t.name for t in TASKS_LIST if not t.novel)
NOVEL_TASKS: tuple[str, ...] = tuple(t.name for t in TASKS_LIST if t.novel)


def get_task(name: str) -> TaskSpec:
    """The task called ``name`` (a clear error lists the known ones)."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValidationError(f"unknown task {name!r}", field="task", expected="one of " + ", ".join(TASKS)) from None


def task_objects(task: TaskSpec):
    """The task's objects as :class:`tbbf_planner.scene.ObjectSpec` instances."""
    from tbbf_planner.scene import ObjectSpec

    out = []
    for o in task.objects:
        kw = dict(o)
        if o["name"] in task.yaw_range:
            kw["yaw_range"] = tuple(task.yaw_range[o["name"]])
        out.append(ObjectSpec(**kw))
    return tuple(out)

