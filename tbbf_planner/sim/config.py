"""Settings of the simulation check: :class:`SimConfig` and its parts.

:class:`SimConfig` holds the run (plant step, logging, settling, wall-clock budget) and one part per
concern: :class:`ContactConfig` (Drake's contact model and the objects' proximity properties),
:class:`ArmControlConfig` (inverse dynamics and joint impedance), :class:`GraspConfig` (the Franka Hand's
finger PDs and the weld grasps), :class:`ForceConfig` (the admittance force loop of planned contact) and
:class:`ReplayConfig` (the Meshcat recording). Every part validates its fields when built; an invalid
value raises :class:`~tbbf_planner.errors.ValidationError` naming the field as ``part.field`` (for example
``force.guard``). Only ``math`` is imported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from tbbf_planner.errors import ValidationError

__all__ = ["SimConfig", "ContactConfig", "ArmControlConfig", "GraspConfig", "ForceConfig", "ReplayConfig"]

CONTACT_MODELS = ("hydroelastic_with_fallback", "point")
CONTACT_APPROXIMATIONS = ("sap", "lagged", "similar")


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _require_positive(obj, prefix: str, names: tuple[str, ...]) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (_is_number(v) and v > 0):
            raise ValidationError(f"{prefix}{name} = {v!r}", field=f"{prefix}{name}", expected="a finite number > 0")


def _require_non_negative(obj, prefix: str, names: tuple[str, ...]) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (_is_number(v) and v >= 0):
            raise ValidationError(f"{prefix}{name} = {v!r}", field=f"{prefix}{name}", expected="a finite number >= 0")


def _require_positive_or_none(obj, prefix: str, name: str, expected: str) -> None:
    v = getattr(obj, name)
    if v is not None and not (_is_number(v) and v > 0):
        raise ValidationError(f"{prefix}{name} = {v!r}", field=f"{prefix}{name}", expected=expected)


@dataclass(frozen=True)
class ContactConfig:
    """Contact of the plant (``MultibodyPlantConfig``) and the proximity properties of the table and objects.

    The table collides as a compliant hydroelastic box (its top at z = 0), so that every object resting on
    it, rigid or compliant, meets it over its whole bottom face: Drake's point contact of a box with the
    table is one point at the deepest corner, which cannot carry a press in the middle of a thin paper
    (it tipped through the table under the stamp). Every object is rigid hydroelastic unless it is
    compliant hydroelastic: all of them with ``compliant_objects``, the objects the trajectory acts on
    with ``compliant_task_objects``. The robot's geometry, without hydroelastic properties, meets them
    as point contact.

    Attributes:
        model: Drake's ``contact_model``, "hydroelastic_with_fallback" or "point".
        approximation: Drake's ``discrete_contact_approximation``, "sap", "lagged" or "similar" (the
            grasp welds are SAP constraints).
        friction: Coulomb friction of the table and of an object without its own
            ``ObjectSpec.friction`` (static = dynamic).
        hydroelastic_modulus: Pa, of a compliant object without its own ``ObjectSpec.contact_modulus``.
        compliant_objects: make every object compliant hydroelastic: distributed patches between objects
            too, slower in a cluttered scene.
        compliant_task_objects: make the objects the trajectory acts on (grasped, or named by a segment)
            compliant hydroelastic even without ``compliant_objects``: a tool pressed onto an object meets
            it over a steady patch.
        thin_rigid: m, a primitive with a dimension below this stays rigid (a compliant 2-mm box on the
            table is unstable at a 4-ms step: it is launched off the table).
        mesh_sagitta: m, the largest distance between a cylinder's circle and the polygon of its
            hydroelastic mesh (:func:`~tbbf_planner.sim.bodies.mesh_resolution_hint`): a flat plate
            gets a mesh as coarse as its roundness allows, instead of one tied to its thickness.
        table_modulus: Pa, the table's hydroelastic modulus; table_thickness: m, of its box.
        near_rigid_threshold: SAP's near-rigid threshold beta (Drake's ``sap_near_rigid_threshold``, default
            1). SAP softens a contact stiffer than the step resolves to a stiffness of about
            ``m (2 pi / (beta dt))^2`` of the lighter body m: with beta = 1 a 5-g paper at a 4-ms step is a
            12 kN/m spring, which a 35-N press pushes 1-2 mm into the table (and a compliant stamp through
            the paper onto it); 0.1 makes it 100 times stiffer.
        relaxation_time: s, the linear Kelvin-Voigt dissipation time of the SAP contact of the table and
            every object (Drake's default 0.1 s lets a pressed 5-g paper stick to the stamp lifting off it
            and throws it off the table; about the plant's step keeps it lying).
        hydroelastic_margin: m, Drake's hydroelastic ``margin`` of the table: an object closer to the
            table than the margin enters SAP's problem as a contact constraint at zero pressure, so that
            the solver sees a contact the step will close before it closes (0: a contact enters the
            problem only once the geometries overlap). Without it a 5-g paper that a lifting stamp
            leaves tilted by 0.01 rad lands on one edge already 1 mm inside the table at the next 4-ms
            step, is thrown off it at 4 m/s and spins up until the state becomes non-finite; with 1 mm
            it stays within 0.02 mm of the table. The objects' own geometry has none: on every object
            it also changed the sponge-on-panel stroke of surface wiping (65 / 78 % of its force
            samples in band without, 48 / 58 % with).
    """

    model: str = "hydroelastic_with_fallback"
    approximation: str = "sap"
    friction: float = 0.8
    hydroelastic_modulus: float = 5e6
    compliant_objects: bool = False
    compliant_task_objects: bool = True
    thin_rigid: float = 0.01
    mesh_sagitta: float = 0.0025
    table_modulus: float = 5e6
    table_thickness: float = 0.05
    near_rigid_threshold: float = 0.1
    relaxation_time: float = 0.004
    hydroelastic_margin: float = 0.001

    def __post_init__(self) -> None:
        _require_positive(self, "contact.", ("friction", "hydroelastic_modulus", "thin_rigid", "mesh_sagitta",
                                             "table_modulus", "table_thickness"))
        _require_non_negative(self, "contact.", ("near_rigid_threshold", "relaxation_time", "hydroelastic_margin"))
        if self.model not in CONTACT_MODELS:
            raise ValidationError(f"{self.model!r}", field="contact.model",
                                  expected="'hydroelastic_with_fallback' or 'point'")
        if self.approximation not in CONTACT_APPROXIMATIONS:
            raise ValidationError(f"{self.approximation!r}", field="contact.approximation",
                                  expected="'sap', 'lagged' or 'similar' (weld constraints need a SAP solver)")


@dataclass(frozen=True)
class ArmControlConfig:
    """The arm's control: an ``InverseDynamicsController`` tracking the trajectory, and a joint impedance.

    Attributes:
        kp, kd, ki: inverse-dynamics gains (1/s², 1/s, 1/s³), the same for each joint.
        joint_stiffness: N·m/rad and joint_damping: N·m·s/rad, per arm joint, a joint impedance on top
            of the inverse dynamics, as actuator PDs (``PdControllerGains``) that SAP integrates
            implicitly (default: the gains of Franka's joint impedance example). The inverse-dynamics
            gains act through the mass matrix, so the light wrist joints get almost no stiffness from
            them. Both None: inverse dynamics only.
    """

    kp: float = 400.0
    kd: float = 40.0
    ki: float = 0.0
    joint_stiffness: tuple[float, ...] | None = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
    joint_damping: tuple[float, ...] | None = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)

    def __post_init__(self) -> None:
        if (self.joint_stiffness is None) != (self.joint_damping is None):
            raise ValidationError("joint_stiffness and joint_damping go together", field="arm.joint_damping",
                                  expected="both None or both 7 numbers")
        for name in ("joint_stiffness", "joint_damping"):
            v = getattr(self, name)
            if v is None:
                continue
            try:
                arr = [float(x) for x in v]
            except (TypeError, ValueError):
                arr = []
            if len(arr) != 7 or not all(math.isfinite(x) and x >= 0 for x in arr):
                raise ValidationError(f"arm.{name} = {v!r}", field=f"arm.{name}", expected="7 finite numbers >= 0")
            object.__setattr__(self, name, tuple(arr))
        _require_positive(self, "arm.", ("kp", "kd"))


@dataclass(frozen=True)
class GraspConfig:
    """The Franka Hand's fingers (PD-controlled actuators) and the weld constraints that hold a grasp.

    Attributes:
        finger_kp: N/m, finger_kd: N·s/m, the finger PD gains.
        finger_speed: m/s, of the commanded opening and closing.
        finger_closed: m, the smallest opening a close event commands.
        finger_squeeze: m, per finger, how far inside the object's width (along the hand's finger axis,
            at the planned grasp pose) a close event commands the fingers. The weld holds the object;
            fingers commanded shut would squeeze it with ``finger_kp`` times the width and shoot it out
            of the grip when the weld is released.
        max_weld_gap: m, and max_weld_angle: deg, a close event welds the object only if it lies within
            these of the pose the weld holds it at (the hand's simulated pose times the planned ``X_HO``):
            the weld never moves an object further (one knocked or slid away is not snapped back). 10 mm:
            half a fingertip pad, so the object still lies between the pads; 10 deg: closing parallel
            jaws turn an object's faces flat against the pads well inside the pads' friction cone
            (``pad_friction``: 26.6 deg), as a real grip would.
        pad_width: m (along the hand's x) and pad_height: m (along its z), the fingertip pad's contact
            rectangle, 18 x 20 mm for the Franka Hand's standard fingertips (the issue's figure; the
            pad's measured size is not in Franka's datasheet).
        max_opening: m, the hand's stroke (0.08 m, Franka Hand datasheet).
        pad_friction: Coulomb friction between a fingertip pad and the object. A parallel-jaw grip holds
            only where both contact normals lie within the friction cone of the closing line (atan 0.5 =
            26.6 deg: hard plastic fingertips on wood, plastic or ceramic are quoted at 0.3-0.6).
            :func:`~tbbf_planner.sim.grasp_check.check_grasp` judges each close event with these.
    """

    finger_kp: float = 1000.0
    finger_kd: float = 20.0
    finger_speed: float = 0.05
    finger_closed: float = 0.0
    finger_squeeze: float = 0.001
    max_weld_gap: float = 0.010
    max_weld_angle: float = 10.0
    pad_width: float = 0.018
    pad_height: float = 0.020
    max_opening: float = 0.08
    pad_friction: float = 0.5

    def __post_init__(self) -> None:
        _require_positive(self, "grasp.", ("finger_kp", "finger_kd", "finger_speed", "max_weld_gap",
                                           "max_weld_angle", "pad_width", "pad_height", "max_opening",
                                           "pad_friction"))


@dataclass(frozen=True)
class ForceConfig:
    """The admittance force loop of planned contact (:class:`~tbbf_planner.sim.force_loop.ForceLoop`).

    While the plan expects contact, the joint set-point moves along the planned force direction,
    integrating the error between the planned and the measured contact force; in guarded phases it
    yields upwards when the support force grows.

    Attributes:
        admittance: m/(N·s), the loop's gain (set-point speed per newton of force error).
        speed: m/s, the top speed of the set-point offset; offset_max: m, its largest size.
        threshold: N, planned contact force above which the loop is active.
        filter_s: s, time constant of the low-pass of the measured force.
        period: s, the loop's update period (at least the plant's step: a plant stepped at 6 ms or more
            updates the loop every step).
        contact_min: N, measured force along the planned direction below which there is no contact: the
            set-point then searches towards the surface at ``search`` times the top speed, at most
            ``search_depth`` m deep (a plan whose contact is not real in the simulation is not dragged
            off its path).
        guard: N, during Grasp, Release and a Use without planned force, the largest upward support
            force of the environment on the hand and the held object before the set-point yields
            upwards (an object placed onto a surface it meets a few millimetres early is set down, not
            pressed in). None: no guard.
        ff_ramp: s, the contact feed-forward ``-Jᵀw`` of a contact phase starts only once the loop
            measures the contact, ramps in over this time, and stays on until the planned contact ends
            (the arm approaches the surface under position control and does not push on thin air).
            None: the feed-forward follows the plan's timing alone.
        hold_normal: once the loop measures the contact, the planned path's further motion down into
            the surface is dropped for the rest of that contact: along the surface normal (the world's
            z, as every contact surface of a scene is the top of an object on the table) the force loop
            alone moves the set-point (hybrid force/position control). Motion along the surface is
            tracked as planned, and in a press so is motion up.
        hold_stroke: with ``hold_normal``, in a stroke (a planned contact that slides, ``slide_min``) the
            planned path's motion up is dropped too: along the normal the set-point stays at the height
            where the contact was measured, moved by the force loop alone. A demonstrated stroke's path
            wanders up and down by the hand's tremor; tracked up from the contact's height, it lifted the
            tool by the part of the wander above that height, which depends on where in the approach the
            tool first touched (so on how deep the tool sits in the hand). Measured on surface wiping's
            replays (seeds 0-2, two strokes each): 88.8 / 91.5 / 93.4 % and 89.9 / 86.5 / 94.8 % of the
            judged force samples in band without it, 89.7 / 92.8 / 93.8 % and 89.9 / 86.7 / 94.8 % with
            it; the rest of the spread is the sliding contact's own (20-50 Hz chatter, the reversals).
        along: "normal": the loop regulates the planned force's component along the surface normal (the
            world's z), measured along it, and moves the set-point along it; "plan": the planned force's
            magnitude along its own direction, friction included (the direction then turns with the
            planned friction at each reversal of a stroke, and the set-point with it).
        friction_ff: "measured": the contact feed-forward's tangential force is the measured one (low-
            passed, across ``along``'s direction), applied on the planned force's line of action, so that
            it turns when the tool's friction turns instead of when the plan's does; "plan": the planned
            wrench alone. Through the arm's compliance a tangential force mismatch at a reversal becomes a
            swing of the normal force as large as the stroke force.
        force_gain: the proportional force feedback on the torques, ``-Jᵀ n k (F - n·f)`` with the
            unfiltered measured force ``f`` (clamped to ``±F``), beside the admittance's integral action on the set-point
            (0: none). The default 1.5 holds a wiping sponge's force through its strokes' reversals; the
            gain does not move the share in band one way on every demonstration (surface wiping's replays,
            seed 0 / seed 1, both strokes: 1: 88.8-90.3 / 84.8-89.6 %, 1.5: 89.7-89.9 / 86.7-92.8 %, 2:
            87.0-88.5 / 89.3-93.7 %); 3 destabilised the saw-on-beam contact of crossbeam cutting while the
            saw had the default 5-MPa modulus (0-150 N).
        slide_min: ``friction_ff`` "measured", ``force_gain`` and ``hold_stroke`` act only in a planned
            contact whose largest tangential force reaches this share of its largest normal force (a
            stroke that slides under friction: a sponge's 0.45, a glued brick's 0.3); a press (no planned
            friction, a rolling pin's 0.05, measured up to 0.18 with the hand's noise, or a spoon's drag
            through sugar, 0.11-0.13 of its scoop force) keeps the planned wrench, without the
            proportional force, which raised the stamp's press peaks by up to 5 N. At 0.1 a scoop was
            regulated as a stroke: its set-point held at the height of the touch, at the fixed
            admittance, it peaked at 2.0 N on a 3.15-N plan (spoon com 1407).
        lead_s: s, in a press (a planned contact that does not slide, ``slide_min``; a stroke keeps the
            plain integral beside its proportional force) the admittance integrates the force error
            predicted this far ahead, ``e + lead_s·ė`` with ``ė`` the planned force's rate less the
            (low-passed) measured force's rate: a feed-forward of the plan's rate and a damping of the
            measured force's. Without it
            (0) the offset winds up while the force lags on a short press's ramp (the feed-forward
            ramping in, the arm following its set-point) and the force overshoots the plan's peak where
            the ramp flattens.
        press_bandwidth: 1/s, in a press while the set-point is between ``soft_depth[0]`` and
            ``soft_depth[1]`` m into the surface from where the contact was measured, the admittance is
            raised to ``press_bandwidth / k`` where that exceeds ``admittance``, at most
            ``press_gain_max`` times it, ``k`` the contact's stiffness as the loop sees it (the filtered
            force per metre of set-point depth): the loop's bandwidth ``admittance·k`` rises towards
            ``press_bandwidth`` on a soft content (a spoon in 0.2-MPa sugar, about 1 kN/m: 1.6-2/s at
            the fixed admittance, too slow for a 0.85-s scoop, which peaked at 0.63-0.79 of its plan) and
            is unchanged on a stiff surface (``k >= press_bandwidth / admittance``, 5 kN/m: the stamp on
            paper; its ink pad, about 4 kN/m, is raised a little). 10/s is ``1 / lead_s``: the lead term then feeds the plan's force rate forward in
            full. The depth's top and the cap bound the raise where the set-point sinks without the
            force following (a held brick pressed on another: an uncapped raise failed its tracking).
            None: the fixed admittance.
        soft_from_plan: before the set-point is ``soft_depth[0]`` into the surface (the loop has not yet
            measured the contact's stiffness), the stiffness is the plan's own: its planned peak normal
            force over how far the planned TCP descends to it from the start of its contact. Without it
            the fast gain switched on only 1 mm past the touch, about the whole rise of a 0.7-s scoop, so
            the force loop alone sank the spoon (the plan's descent is dropped once contact is measured)
            and scoops peaked at 62-85 % of their plan (spoon sim 1430: 1.88 -> 2.62 N on a 1.73-N floor).
    """

    admittance: float = 0.002
    speed: float = 0.03
    offset_max: float = 0.02
    threshold: float = 1.0
    filter_s: float = 0.02
    period: float = 0.006
    contact_min: float = 0.5
    search: float = 0.2
    search_depth: float = 0.01
    guard: float | None = 15.0
    ff_ramp: float | None = 0.15
    hold_normal: bool = True
    hold_stroke: bool = True
    along: str = "normal"
    friction_ff: str = "measured"
    force_gain: float = 1.5
    slide_min: float = 0.2
    lead_s: float = 0.1
    press_bandwidth: float | None = 10.0
    soft_depth: tuple[float, float] = (0.001, 0.005)
    press_gain_max: float = 3.0
    soft_from_plan: bool = True

    def __post_init__(self) -> None:
        _require_positive(self, "force.", ("speed", "offset_max", "threshold", "filter_s", "period", "press_gain_max"))
        try:
            lo_hi = tuple(float(x) for x in self.soft_depth)
        except (TypeError, ValueError):
            lo_hi = ()
        if not (len(lo_hi) == 2 and 0.0 < lo_hi[0] < lo_hi[1] < math.inf):
            raise ValidationError(f"{self.soft_depth!r}", field="force.soft_depth", expected="(lo, hi) m, 0 < lo < hi")
        object.__setattr__(self, "soft_depth", lo_hi)
        _require_positive_or_none(self, "force.", "press_bandwidth", "a bandwidth > 0 in 1/s, or None")
        _require_positive_or_none(self, "force.", "guard", "a force > 0 in N, or None")
        _require_positive_or_none(self, "force.", "ff_ramp", "a time > 0 in s, or None")
        _require_non_negative(self, "force.", ("admittance", "contact_min", "search", "force_gain", "slide_min",
                                              "lead_s"))
        if self.along not in ("plan", "normal"):
            raise ValidationError(f"{self.along!r}", field="force.along", expected="'plan' or 'normal'")
        if self.friction_ff not in ("plan", "measured"):
            raise ValidationError(f"{self.friction_ff!r}", field="force.friction_ff", expected="'plan' or 'measured'")


@dataclass(frozen=True)
class ReplayConfig:
    """The Meshcat recording (``simulate(html=...)``) and what only it shows.

    Attributes:
        fps: frames per second of the recording.
    """

    fps: float = 30.0

    def __post_init__(self) -> None:
        _require_positive(self, "replay.", ("fps",))


_PARTS = {"contact": ContactConfig, "arm": ArmControlConfig, "grasp": GraspConfig, "force": ForceConfig,
          "replay": ReplayConfig}


@dataclass(frozen=True)
class SimConfig:
    """Settings of the simulation check.

    Attributes:
        time_step: s, the discrete plant's step. 4 ms: a longer step is cheaper (the SAP step is most of a
            run: at 8 ms a novel suite problem takes 1.5-2.2x fewer CPU seconds, at 6 ms a replay 1.1-1.5x
            fewer) and at 8 ms kept the verdict of each of 14 runs compared (the five novel suite
            problems, four fresh trials' plans, three replays, two plans 20 mm / 10 deg off their target),
            the logged tracking error doubling (about 8 -> 17 mrad of 50: the arm's state is a step's
            motion away from the set-point sampled with it), but it loosens the force loop's hold on a
            sliding stroke, which cannot update faster than the plant: the sponge's share of force samples
            in band in surface wiping's replay falls from 92 / 89 % (4 ms) to 83 / 70 % (6 ms) and
            65 / 56 % (8 ms; 54-65 % with ``force_gain`` 0 or 1), against the judge's 90 %. A knocked
            object is thrown harder too: a hand sweeping through a 30-cm bottle threw it off the table in
            5 of 8 placements at 8 ms (1 of 8 at 4 ms), and at 6 ms flung it at 107 m/s in one (a
            simulation error, not a failed criterion).
        log_dt: s, the logging period (at least ``time_step``); None: every plant step. The judge reads
            contacts only in the logged samples: logged every 10 ms, the touch of a knock lasting a step
            or two can fall between two samples (2 of the 8 bottle placements above were judged a success,
            the bottle thrown up to 0.3 m); logged every step, all 8 fail with the bottle named, and the
            samples fall on the plant's steps, where nothing is recomputed between them (7 % more CPU time
            than 10 ms over 10 runs, each with the same verdict: replays, trials and off-target plans). It
            is not the default: it moves the share-in-band figures the force bands were drawn on by a few
            points (surface wiping 92 / 89 % -> 89 / 90 %).
        settle_time: s simulated after the trajectory's end, the arm holding its last sample.
        realtime_rate: target real-time rate of the simulator; 0 = as fast as possible.
        max_wall_time: s of wall-clock time after which the run stops with status SIM_ERROR and the
            simulated time it reached (None: no limit).
        sleep_margin: m, an object the plan never acts on is held still at its scene pose until some other
            geometry comes within this distance of it, then simulated (:mod:`tbbf_planner.sim.sleep`);
            None: every object is simulated from the start.
        max_object_speed: m/s, max_object_spin: rad/s, an object moving or turning faster has run away
            (:mod:`tbbf_planner.sim.divergence`): the run stops as a simulation error naming it.
        contact: :class:`ContactConfig`. arm: :class:`ArmControlConfig`. grasp: :class:`GraspConfig`.
        force: :class:`ForceConfig`, or None for no force loop (the contact feed-forward then follows
            the plan's timing alone). replay: :class:`ReplayConfig`.
    """

    time_step: float = 0.004
    log_dt: float | None = 0.01
    settle_time: float = 0.5
    realtime_rate: float = 0.0
    max_wall_time: float | None = None
    sleep_margin: float | None = 0.05
    max_object_speed: float = 100.0
    max_object_spin: float = 1000.0
    contact: ContactConfig = field(default_factory=ContactConfig)
    arm: ArmControlConfig = field(default_factory=ArmControlConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)
    force: ForceConfig | None = field(default_factory=ForceConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)

    @property
    def sample_dt(self) -> float:
        """s, the logging period in effect: ``log_dt``, or the plant's step where it is None."""
        return self.time_step if self.log_dt is None else float(self.log_dt)

    def __post_init__(self) -> None:
        _require_positive_or_none(self, "", "max_wall_time", "None or a finite number of seconds > 0")
        _require_positive_or_none(self, "", "sleep_margin", "None or a distance > 0 in m")
        _require_positive_or_none(self, "", "log_dt", "None or a period > 0 in s")
        _require_positive(self, "", ("time_step", "max_object_speed", "max_object_spin"))
        if self.log_dt is not None and self.log_dt < self.time_step:
            raise ValidationError(f"log_dt {self.log_dt} < time_step {self.time_step}", field="log_dt",
                                  expected=">= time_step")
        for name, cls in _PARTS.items():
            v = getattr(self, name)
            if not (isinstance(v, cls) or (name == "force" and v is None)):
                raise ValidationError(f"{name} is {type(v).__name__}", field=name,
                                      expected=f"a {cls.__name__}" + (" or None" if name == "force" else ""))
