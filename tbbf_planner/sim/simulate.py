"""The Drake simulation check of a timed trajectory in a scene.

The diagram: a discrete ``MultibodyPlant`` (SAP, ``SimConfig.time_step``) holding the table (drawn as a
box whose top is z = 0 of W; colliding as the half space z <= 0), every scene object as a free body
(box / cylinder / composite parts, the object's mass spread over its parts by volume, friction
``ObjectSpec.friction`` or ``SimConfig.friction``, a compliant object's modulus ``ObjectSpec.contact_modulus``
or ``SimConfig.hydroelastic_modulus``; the objects the trajectory acts on are compliant hydroelastic — Drake's point
contact of a box with the half space lets it sink 1.4-1.6 cm into the table — the others point contact,
all of them compliant on request), and the Panda with
its hand (:func:`tbbf_planner.robot.drake_plant.add_panda`). The arm is driven by an
``InverseDynamicsController`` on an arm-only, continuous controller plant (fingers welded open, so 7 DoF)
tracking ``q, dq, ddq`` of the trajectory (a cubic-Hermite ``PiecewisePolynomial`` through its samples).
The fingers are PD-controlled actuators that SAP integrates implicitly (``PdControllerGains``): they close
at each ``close`` event (to just inside the object's width: the weld holds the object, and fingers
commanded shut would squeeze it and shoot it out of the grip when the weld is released) and open at each
``open`` event at the Franka Hand's finger speed.

During Use the arm torques also get the planned contact feed-forward ``-J(q_plan)ᵀ w(t)``
(``TimedTrajectory.wrench_W``) and, with ``SimConfig.force_loop``, an admittance force loop (as a real
Panda's force task: an outer force loop on an impedance-controlled arm): while the plan expects
contact, the joint set-point moves along the planned force direction, integrating the error between
the planned and the measured contact force of the environment on the hand and the held object
(:func:`_ForceLoop`). With the loop, the feed-forward of a contact phase starts only when the loop
measures the contact (ramping in over ``SimConfig.force_ff_ramp``), and from then on the plan's motion
down into the surface is left to the loop (``SimConfig.force_hold_normal``: hybrid force/position
control along the surface normal): an arm that pushes on thin air, or follows a demonstrated press path
a millimetre inside a stiff pad, turns the touch into an impact. The arm itself is a joint impedance
(``SimConfig.joint_stiffness``) on top of the inverse-dynamics controller.

Grasps are SAP weld constraints between the hand and the object, one per ``close`` event, built inactive
and switched on at the close time and off at the matching ``open`` event
(``SetConstraintActiveStatus``). A weld's relative pose is fixed when it is built, before the plant is
finalized, so it is built from the *planned* pose at the close time: ``X_HO = X_WH(q(t_close))⁻¹ X_WO``,
with ``X_WH`` the hand's forward kinematics of the planned ``q`` and ``X_WO`` the pose the object is
planned to have then (its scene pose, or where the plan released it after an earlier grasp). The
simulated hand is at the planned pose up to the tracking error, and the object rests where the scene
says, so switching the weld on moves the object by the tracking error only (millimetres) instead of
snapping it across the gap between wherever it happens to be and an arbitrary relative pose; that
residual (``metrics['weld_snap']``, m and deg) is reported. If the object is not where the weld would
hold it at the close time (it was knocked away, or the hand is elsewhere), or the plan closes the
gripper with the TCP away from the object (the plan was made for another layout), the weld is not switched on
(``SimConfig.max_weld_gap``): the object is not grasped and stays where it is, as a real gripper would
leave it.

Logs every ``SimConfig.log_dt``: joint tracking error, applied arm torques, finger openings, the net
contact force on the hand and held objects from the environment, contacts of the robot (or a held
object) with every other object, and all object poses. :func:`simulate` never raises on a simulation
failure: it returns a :class:`SimReport` with status SIM_ERROR and the reason.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tbbf_planner.errors import TbbfError, ValidationError
from tbbf_planner.sim.criteria import SuccessCriteria, TargetPose
from tbbf_planner.sim.report import SimLog, SimReport, SimStatus, evaluate

__all__ = ["SimConfig", "simulate", "default_criteria", "planned_object_poses"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimConfig:
    """Settings of the simulation check.

    Attributes:
        time_step: s, the discrete plant's step (SAP).
        contact_approximation: Drake discrete contact approximation, "sap" or "lagged".
        contact_model: "hydroelastic_with_fallback" (default) or "point". With the default and
            ``compliant_objects`` False, every pair is rigid-rigid and falls back to point contact: the
            table is the half space z <= 0 (exact, cheap point contact with every primitive), the
            robot's primitives and the objects are point contacts. Known limit of point contact: a box
            resting on another box sinks about a centimetre into it (Drake's box-box point pair).
        hydroelastic_modulus: Pa, of the objects' compliant hydroelastic geometry.
        compliant_task_objects: make the objects the trajectory acts on (grasped, or named by a segment)
            compliant hydroelastic even when ``compliant_objects`` is False. Drake's point contact of a
            box with the half space lets a resting box sink 1.4-1.6 cm into the table (Drake 1.51, SAP,
            whatever the stiffness), so a released object ends below the table and tilted, and a tool
            pressed on a surface box touches it at one jumping corner point (force spikes); compliant
            hydroelastic contact rests at the right height and gives a distributed, steady patch.
        finger_squeeze: m, per finger, how far inside the object's width (along the hand's finger axis,
            from the planned grasp pose) a close event commands the fingers. The weld holds the object;
            commanding the fingers fully shut instead squeezes it with ``finger_kp`` times the width,
            and at the open event, while the fingers still squeeze, the unwelded object is shot out
            of the grip (into the table).
        compliant_objects: make objects compliant hydroelastic (against the rigid hydroelastic half
            space and each other): correct stacking and distributed contact patches, but 2-4 times
            slower with a cluttered scene. Primitives with a dimension below ``thin_rigid`` m stay rigid
            (a compliant 2-mm box is unstable).
        mesh_sagitta: m, the largest distance between a cylinder's circle and the polygon of its
            hydroelastic mesh: the mesh's resolution hint is ``sqrt(8 r mesh_sagitta)`` (the chord whose
            sagitta that is) unless the cylinder's smallest dimension is larger, and at least 5 mm. A
            hint tied to the smallest dimension alone tessellates a flat 27-cm plate (2 cm thick) into
            253 polygons against the table, every step: 0.8-1.4 x real time for plate scrubbing on this
            machine; at a 2.5-mm sagitta (hint 5.2 cm, 100 polygons) the same run is twice as fast and
            meets the same criteria to 1e-3 (session 7, see the README).
        kp, kd, ki: inverse-dynamics controller gains (1/s², 1/s, 1/s³), same for each joint.
        joint_stiffness: N·m/rad and joint_damping: N·m·s/rad, per arm joint, a joint impedance on top
            of the inverse-dynamics controller, as implicit actuator PDs (``PdControllerGains``) that SAP
            integrates implicitly (default: the gains of Franka's joint impedance example). The
            inverse-dynamics gains act through the mass matrix, so the light wrist joints get almost no
            stiffness from them (joint 7: a few N·m/rad): the friction of a scrubbing brush then turns
            the wrist by 0.2 rad. None: inverse dynamics only.
        finger_kp: N/m, finger_kd: N·s/m, finger PD gains; finger_speed: m/s of the commanded opening.
        finger_closed: m, the opening commanded at a close event (fingers stop on the object).
        friction: Coulomb friction of objects and table (static = dynamic).
        max_wall_time: s of wall-clock time after which the run stops with status SIM_ERROR and the
            simulated time it reached (None: no limit). A benchmark sets it: one contact-heavy run
            of a 40-s trajectory was still stepping after 24 min.
        table_thickness: m, of the table's visual box (its collision geometry is the half space z <= 0).
        max_weld_gap: m, a close event welds the object only if the object lies within this distance of
            the pose the weld would hold it at (the hand's simulated pose times the planned ``X_HO``)
            and the planned TCP is within this distance of the object's bounding box; otherwise the
            grasp misses and the object is left where it is.
        realtime_rate: 0 = as fast as possible.
        html_fps: frames per second of the Meshcat recording.
        force_loop: add the contact force loop (:func:`_ForceLoop`) during planned contact.
        force_admittance: m/(N·s), the loop's gain (set-point speed per newton of force error);
            force_speed: m/s, the top speed of the set-point offset; force_offset_max: m, its largest
            size; force_threshold: N, planned contact force above which the loop is active;
            force_filter_s: s, low-pass of the measured force; force_period: s, the loop's update
            period; force_contact_min: N, measured force along the planned direction below which there
            is no contact: the set-point then searches towards the surface at ``force_search`` times
            the top speed, at most ``force_search_depth`` m deep (a plan whose contact is not real in
            the simulation - a spoon in sugar - is not dragged off its path). force_guard: N, during
            Grasp, Release and a Use without planned force, the largest upward support force of the
            environment on the hand and the held object before the set-point yields upwards (a placed
            object that meets its surface a few millimetres before the planned place pose is set down,
            not pressed in with hundreds of newtons); None: no guard. force_ff_ramp: s, with the force
            loop, the contact feed-forward ``-Jᵀw`` of a contact phase is applied only once the loop
            measures the contact, and ramps in over this time (the arm approaches the surface under
            position control and does not push on thin air: pushing 5 N before a rigid stamp meets its
            pad sags the arm by millimetres and turns the touch into an impact); it stays on until the
            planned contact ends. None: the feed-forward follows the plan's timing alone.
            force_hold_normal: once the loop measures the contact, the planned path's further motion
            down into the surface is dropped for the rest of that contact: along the surface normal the
            force loop alone moves the set-point (hybrid force/position control; a demonstrated press
            path a millimetre or two inside a stiff pad would otherwise add tens of newtons before the
            loop can back off). The normal is the world's z: every contact surface of a scene is the top
            of an object resting on the table (the planned force's direction is not used: it leans by
            the friction of a scrubbing brush). Motion along the surface, and up, is tracked as planned.
    """

    time_step: float = 0.004
    contact_approximation: str = "sap"
    contact_model: str = "hydroelastic_with_fallback"
    hydroelastic_modulus: float = 5e6
    compliant_objects: bool = False
    compliant_task_objects: bool = True
    finger_squeeze: float = 0.001
    thin_rigid: float = 0.01
    mesh_sagitta: float = 0.0025
    log_dt: float = 0.01
    settle_time: float = 0.5
    kp: float = 400.0
    kd: float = 40.0
    ki: float = 0.0
    finger_kp: float = 1000.0
    finger_kd: float = 20.0
    finger_speed: float = 0.05
    finger_closed: float = 0.0
    friction: float = 0.8
    table_thickness: float = 0.05
    max_weld_gap: float = 0.02
    realtime_rate: float = 0.0
    html_fps: float = 30.0
    force_loop: bool = True
    force_admittance: float = 0.002
    force_speed: float = 0.03
    force_offset_max: float = 0.02
    force_threshold: float = 1.0
    force_filter_s: float = 0.02
    force_period: float = 0.006
    force_contact_min: float = 0.5
    force_search: float = 0.2
    force_search_depth: float = 0.01
    force_guard: float | None = 15.0
    force_ff_ramp: float | None = 0.15
    force_hold_normal: bool = True
    joint_stiffness: tuple | None = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)
    joint_damping: tuple | None = (50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0)
    max_wall_time: float | None = None

    def __post_init__(self) -> None:
        if self.max_wall_time is not None and not (isinstance(self.max_wall_time, (int, float))
                                                   and math.isfinite(self.max_wall_time) and self.max_wall_time > 0):
            raise ValidationError(f"max_wall_time = {self.max_wall_time!r}", field="max_wall_time",
                                  expected="None or a finite number of seconds > 0")
        if (self.joint_stiffness is None) != (self.joint_damping is None):
            raise ValidationError("joint_stiffness and joint_damping go together", field="joint_damping",
                                  expected="both None or both 7 numbers")
        for name in ("joint_stiffness", "joint_damping"):
            v = getattr(self, name)
            if v is not None:
                try:
                    arr = [float(x) for x in v]
                except (TypeError, ValueError):
                    arr = []
                if len(arr) != 7 or not all(math.isfinite(x) and x >= 0 for x in arr):
                    raise ValidationError(f"{name} = {v!r}", field=name, expected="7 finite numbers >= 0")
                object.__setattr__(self, name, tuple(arr))
        for name in ("time_step", "log_dt", "kp", "kd", "finger_kp", "finger_kd", "finger_speed", "friction",
                     "table_thickness", "max_weld_gap", "html_fps", "hydroelastic_modulus",
                     "thin_rigid", "mesh_sagitta", "force_speed", "force_offset_max", "force_threshold",
                     "force_filter_s", "force_period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"{name} = {v!r}", field=name, expected="a finite number > 0")
        if self.log_dt < self.time_step:
            raise ValidationError(f"log_dt {self.log_dt} < time_step {self.time_step}", field="log_dt",
                                  expected=">= time_step")
        if self.force_guard is not None and not (isinstance(self.force_guard, (int, float))
                                                 and math.isfinite(self.force_guard) and self.force_guard > 0):
            raise ValidationError(f"force_guard = {self.force_guard!r}", field="force_guard",
                                  expected="a force > 0 in N, or None")
        if self.force_ff_ramp is not None and not (isinstance(self.force_ff_ramp, (int, float))
                                                   and math.isfinite(self.force_ff_ramp) and self.force_ff_ramp > 0):
            raise ValidationError(f"force_ff_ramp = {self.force_ff_ramp!r}", field="force_ff_ramp",
                                  expected="a time > 0 in s, or None")
        for name in ("force_admittance", "force_contact_min", "force_search"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValidationError(f"{name} = {v!r}", field=name, expected="a finite number >= 0")
        if self.contact_model not in ("hydroelastic_with_fallback", "point"):
            raise ValidationError(f"{self.contact_model!r}", field="contact_model",
                                  expected="'hydroelastic_with_fallback' or 'point'")
        if self.contact_approximation not in ("sap", "lagged", "similar"):
            raise ValidationError(f"{self.contact_approximation!r}", field="contact_approximation",
                                  expected="'sap', 'lagged' or 'similar' (weld constraints need a SAP solver)")


# ----------------------------------------------------------------------------------- geometry helpers
def _central_inertia(shape: str, size, mass: float) -> np.ndarray:
    if shape == "box":
        a, b, c = size
        return mass / 12.0 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    r, h = size
    ixx = mass * (3 * r * r + h * h) / 12.0
    return np.diag([ixx, ixx, 0.5 * mass * r * r])


def _volume(shape: str, size) -> float:
    return float(np.prod(size)) if shape == "box" else math.pi * size[0] ** 2 * size[1]


def _mass_properties(spec) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass in O (m, (3,)) and central inertia in O (kg·m², (3, 3)) of ``spec``,
    its mass spread over its primitives by volume."""
    prims = spec.primitives()
    vols = np.array([_volume(s, size) for s, size, *_ in prims])
    masses = spec.mass * vols / vols.sum()
    coms, inertias = [], []
    for (shape, size, X_OP, *_), m in zip(prims, masses):
        h = size[2] if shape == "box" else size[1]
        coms.append(X_OP[:3, :3] @ np.array([0.0, 0.0, h / 2]) + X_OP[:3, 3])
        R = X_OP[:3, :3]
        inertias.append(R @ _central_inertia(shape, size, m) @ R.T)
    com = np.sum([m * c for m, c in zip(masses, coms)], axis=0) / spec.mass
    I = np.zeros((3, 3))
    for m, c, Ic in zip(masses, coms, inertias):
        d = c - com
        I += Ic + m * (d @ d * np.eye(3) - np.outer(d, d))
    return spec.mass, com, I


class _DropHalfSpaceDeformableWarning(logging.Filter):
    """Drake warns, once per plant, that a rigid half space takes no part in deformable contact; there
    are no deformables here."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "half spaces are not currently supported for deformable" not in record.getMessage()


_DRAKE_FILTER = _DropHalfSpaceDeformableWarning()


# ----------------------------------------------------------------------------------------- planning
def _hand_fk(q_rows: np.ndarray):
    """Forward kinematics of the hand and TCP for planned arm configurations, from a Drake arm plant."""
    from tbbf_planner.robot.drake_plant import build_panda_plant

    p = build_panda_plant(with_scene_graph=False, add_gripper_actuators=False)
    ctx = p.plant.CreateDefaultContext()
    hand = p.plant.GetBodyByName(p.handles.description.tcp_parent, p.model_instance)
    out = []
    for q in q_rows:
        p.set_positions(ctx, q)
        X_WH = p.plant.EvalBodyPoseInWorld(ctx, hand).GetAsMatrix4()
        X_WE = p.plant.CalcRelativeTransform(ctx, p.plant.world_frame(), p.tcp_frame).GetAsMatrix4()
        out.append((X_WH, X_WE))
    return out


def _pair_events(traj, names) -> list[tuple[str, float, float | None]]:
    """(object, t_close, t_open or None) per grasp, in time order; validates the events."""
    pending: dict[str, float] = {}
    grasps = []
    for i, ev in enumerate(sorted(traj.events, key=lambda e: e.at)):
        if ev.obj not in names:
            raise ValidationError(f"gripper event acts on unknown object {ev.obj!r}", field=f"events[{i}].object",
                                  expected=f"one of {', '.join(names) or '(no objects)'}")
        if ev.action == "close":
            if pending:
                raise ValidationError(f"close on {ev.obj!r} at {ev.at:.2f} s while holding {next(iter(pending))!r}",
                                      field=f"events[{i}]", expected="one held object at a time")
            pending[ev.obj] = ev.at
        else:
            if ev.obj not in pending:
                log.warning("open event for %r at %.2f s without a close; ignored", ev.obj, ev.at)
                continue
            grasps.append((ev.obj, pending.pop(ev.obj), float(ev.at)))
    for obj, tc in pending.items():
        grasps.append((obj, tc, None))
    return sorted(grasps, key=lambda g: g[1])


def planned_object_poses(scene, traj, *, drop_tol: float = 0.05,
                         level_tol: float = 15.0) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """Where the plan puts each object at the end, and the hand-to-object pose ``X_HO`` of each grasp.

    Objects start at their scene poses; a grasp at ``t_close`` fixes ``X_HO = X_WH(q(t_close))⁻¹ X_WO``;
    the object follows the hand until ``t_open`` and stays there (an object released with its lowest
    point at most ``drop_tol`` m above what is under it — the table, or the top of another object whose
    footprint holds the object's lowest point, such as a pad — is put down onto it, and a box or
    cylinder set down within ``level_tol`` degrees of resting on one of its faces settles onto that face,
    :func:`_settle_on_face`). Returns (final ``X_WO`` by name, ``X_HO`` per grasp of
    :func:`_pair_events`). ``drop_tol`` was 2 cm: a 30-g foam block let go 2.3 cm above the pad, 4 deg
    from upright, landed upright within 1.3 mm (horizontally) of its release point in the simulator, while its target
    stayed in the air; 5 cm still keeps an object thrown or let go high (which may tip) where it was.
    """
    names = list(scene.object_names)
    poses = {o.name: np.asarray(o.X_WO) for o in scene.objects}
    grasps = _pair_events(traj, names)
    times = [g[1] for g in grasps] + [g[2] if g[2] is not None else traj.t[-1] for g in grasps]
    fks = _hand_fk(np.atleast_2d(traj.at(np.array(times))[0])) if grasps else []
    X_HOs = []
    n = len(grasps)
    specs = {o.name: o.spec for o in scene.objects}
    for k, (obj, _tc, to) in enumerate(grasps):
        X_WH_c = fks[k][0]
        X_HO = np.linalg.inv(X_WH_c) @ poses[obj]
        X_HOs.append(X_HO)
        X = fks[n + k][0] @ X_HO
        if to is not None:  # released just above the table or an object: it comes to rest on it
            others = {m: (specs[m], poses[m]) for m in names if m != obj}
            pts = specs[obj].hull_points_O() @ X[:3, :3].T + X[:3, 3]
            support = _support_height(pts, others)
            lift = float(pts[:, 2].min()) - support
            if 0.0 < lift <= drop_tol:
                X = X.copy()
                X[2, 3] -= lift
            if -drop_tol <= lift <= drop_tol:
                X = _settle_on_face(specs[obj], X, support, level_tol)
        poses[obj] = X
    return poses, X_HOs


def _settle_on_face(spec, X: np.ndarray, support: float, level_tol: float) -> np.ndarray:
    """The pose a box (any face) or a cylinder (an end face) set down at ``X`` comes to rest in: the face
    nearest to facing down, if within ``level_tol`` degrees, turned to face down about the object's hull
    centre (the smallest rotation), its lowest point on the ``support`` height. A released block is never
    exactly level — the plan's orientation tolerances, the grasp's tracking error — and it settles flat
    (the simulator agrees to a tenth of a degree); other shapes, and larger tilts (the object may fall
    either way), are left as they are."""
    axes = {"box": (0, 1, 2), "cylinder": (2,)}.get(spec.shape)
    if axes is None:
        return X
    R = X[:3, :3]
    cands = [(sg * R[:, i]) for i in axes for sg in (1.0, -1.0)]
    a = max(cands, key=lambda v: -v[2])  # the body axis nearest the world's -z
    tilt = math.degrees(math.acos(float(np.clip(-a[2], -1.0, 1.0))))
    if tilt < 1e-9 or tilt > level_tol:
        return X
    axis = np.cross(a, [0.0, 0.0, -1.0])
    axis /= np.linalg.norm(axis)
    th = math.radians(tilt)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    Rc = np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * (K @ K)
    H = spec.hull_points_O()
    c = X[:3, :3] @ (0.5 * (H.min(axis=0) + H.max(axis=0))) + X[:3, 3]
    Y = X.copy()
    Y[:3, :3] = Rc @ R
    Y[:3, 3] = Rc @ (X[:3, 3] - c) + c
    pts = H @ Y[:3, :3].T + Y[:3, 3]
    Y[2, 3] -= float(pts[:, 2].min()) - support
    return Y


def _support_height(pts: np.ndarray, others: dict, tol: float = 0.005) -> float:
    """Height of what a released object with hull points ``pts (N, 3)`` (world) comes to rest on: the
    table (0) or the highest top, at most ``tol`` above the object's lowest point, of another object
    whose footprint (its hull's xy bounding box in its own frame) holds the lowest points' centre."""
    z_low = float(pts[:, 2].min())
    c = pts[pts[:, 2] <= z_low + 1e-3, :2].mean(axis=0)
    best = 0.0
    for spec, X in others.values():
        X = np.asarray(X, float)
        P = spec.hull_points_O() @ X[:3, :3].T + X[:3, 3]
        top = float(P[:, 2].max())
        if top > z_low + tol or top <= best:
            continue
        local = (X[:3, :3].T @ np.r_[c - X[:2, 3], 0.0])[:2]  # the centre in the object's frame (xy)
        H = spec.hull_points_O()
        if np.all(local >= H[:, :2].min(axis=0)) and np.all(local <= H[:, :2].max(axis=0)):
            best = top
    return best


def default_criteria(scene, traj, **kw) -> SuccessCriteria:
    """Criteria from the trajectory alone: every grasped object ends where the plan releases it
    (:func:`planned_object_poses`), and every object never grasped nor named by a segment must not be
    touched. ``kw`` go to :class:`SuccessCriteria`."""
    final, _ = planned_object_poses(scene, traj)
    grasped = {e.obj for e in traj.events}
    involved = grasped | {s.obj for s in traj.segments if s.obj}
    targets = tuple(TargetPose(o, final[o]) for o in sorted(grasped))
    untouchable = tuple(n for n in scene.object_names if n not in involved)
    return SuccessCriteria(targets=targets, untouchable=untouchable, **kw)


# ------------------------------------------------------------------------------------------ building
def mesh_resolution_hint(min_size: float, radius: float | None, sagitta: float) -> float:
    """m, the hydroelastic resolution hint of a primitive (see ``SimConfig.mesh_sagitta``).

    ``min_size``: its smallest dimension; ``radius``: a cylinder's (None: a box, whose mesh ignores the
    hint). A circle of radius r cut into chords of length h is off by the sagitta h² / (8 r) at most.
    """
    hint = max(float(min_size), 0.005)
    if radius is not None and sagitta > 0:
        hint = max(hint, math.sqrt(8.0 * float(radius) * float(sagitta)))
    return hint


class _Sim:
    """The built diagram and the handles the run loop needs."""

    def __init__(self, scene, traj, cfg: SimConfig, X_HOs, grasps, meshcat=None):
        from pydrake.geometry import (AddCompliantHydroelasticProperties, AddContactMaterial,
                                      AddRigidHydroelasticProperties, Box, Cylinder, HalfSpace, MeshcatVisualizer,
                                      MeshcatVisualizerParams, ProximityProperties, Role)
        from pydrake.math import RigidTransform
        from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction, MultibodyPlant,
                                             MultibodyPlantConfig)
        from pydrake.multibody.tree import PdControllerGains, RotationalInertia, SpatialInertia
        from pydrake.systems.controllers import InverseDynamicsController
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import MatrixGain, TrajectorySource
        from pydrake.trajectories import PiecewisePolynomial

        from tbbf_planner.robot.drake_plant import add_panda, finalize_panda

        logging.getLogger("drake").addFilter(_DRAKE_FILTER)
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(
            time_step=cfg.time_step, discrete_contact_approximation=cfg.contact_approximation,
            contact_model=cfg.contact_model), builder)
        hydro = cfg.contact_model != "point"

        def props(min_size: float, compliant: bool, modulus=None, friction=None, radius=None):
            pr = ProximityProperties()
            mu = cfg.friction if friction is None else friction
            AddContactMaterial(friction=CoulombFriction(mu, mu), properties=pr)
            hint = mesh_resolution_hint(min_size, radius, cfg.mesh_sagitta)  # boxes ignore it
            if hydro and compliant and min_size >= cfg.thin_rigid:
                AddCompliantHydroelasticProperties(hint, modulus or cfg.hydroelastic_modulus, pr)
            elif hydro:
                AddRigidHydroelasticProperties(hint, pr)
            return pr

        handles = add_panda(plant)
        for a in handles.finger_actuators:
            a.set_controller_gains(PdControllerGains(p=cfg.finger_kp, d=cfg.finger_kd))
        if cfg.joint_stiffness is not None:
            # joint impedance (as a Panda's joint impedance controller): a PD per arm joint in N·m/rad,
            # which SAP integrates implicitly - stable at any stiffness with the plant's step, where an
            # explicit PD on the light wrist joints would not be
            # SAP clamps a PD actuator's total effort at its limit, and with the clamp active it can
            # stall for minutes on one step (Drake 1.51); the limit is not applied in the simulation,
            # the logged net actuation (inverse dynamics + feed-forward + PD) is checked against it
            for a, k, d in zip(handles.arm_actuators, cfg.joint_stiffness, cfg.joint_damping):
                a.set_controller_gains(PdControllerGains(p=float(k), d=float(d)))
                a.set_effort_limit(float("inf"))

        # table: top at z = 0
        tab = scene.table
        lx, wy = tab.size
        X_WT = RigidTransform([tab.center_xy[0], tab.center_xy[1], -cfg.table_thickness / 2])
        table_box = Box(lx, wy, cfg.table_thickness)
        # collision: the half space z <= 0 (point contact with a half space is exact and cheap; a box
        # table gives box-box point pairs, in which flat boxes sink ~1 cm, and a compliant table makes
        # every resting object a hydroelastic contact each step). Objects pushed past the table's edge
        # therefore do not fall.
        table_props = ProximityProperties()
        AddContactMaterial(friction=CoulombFriction(cfg.friction, cfg.friction), properties=table_props)
        if hydro:
            AddRigidHydroelasticProperties(1.0, table_props)
        plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "table", table_props)
        plant.RegisterVisualGeometry(plant.world_body(), X_WT, table_box, "table_visual",
                                     np.r_[np.asarray(tab.color) * 0.8, 1.0])

        # objects: free bodies with the body frame at O (bottom-face centre)
        self.bodies: dict[str, object] = {}
        involved = {e.obj for e in traj.events} | {sg.obj for sg in traj.segments if sg.obj}
        for o in scene.objects:
            spec = o.spec
            mi = plant.AddModelInstance(f"object_{spec.name}")
            m, com, I = _mass_properties(spec)
            M = SpatialInertia.MakeFromCentralInertia(m, com, RotationalInertia(I[0, 0], I[1, 1], I[2, 2],
                                                                                I[0, 1], I[0, 2], I[1, 2]))
            body = plant.AddRigidBody(spec.name, mi, M)
            for k, (shape, size, X_OP, color, _tex) in enumerate(spec.primitives()):
                h = size[2] if shape == "box" else size[1]
                X_OG = RigidTransform(np.asarray(X_OP)) @ RigidTransform([0.0, 0.0, h / 2])
                geom = Box(*size) if shape == "box" else Cylinder(size[0], size[1])
                dims = size if shape == "box" else (2 * size[0], size[1])
                plant.RegisterCollisionGeometry(body, X_OG, geom, f"{spec.name}_{k}",
                                                props(min(dims), cfg.compliant_objects
                                                      or (cfg.compliant_task_objects and spec.name in involved),
                                                      spec.contact_modulus, spec.friction,
                                                      size[0] if shape == "cylinder" else None))
                plant.RegisterVisualGeometry(body, X_OG, geom, f"{spec.name}_{k}_visual", np.r_[color, 1.0])
            self.bodies[spec.name] = body

        # grasp welds, built inactive at the planned relative pose
        hand = plant.GetBodyByName(handles.description.tcp_parent, handles.model_instance)
        self.welds = []
        self.grasp_gaps = []
        X_HE = np.asarray(handles.description.X_HE)
        specs = {o.name: o.spec for o in scene.objects}
        for (obj, tc, to), X_HO in zip(grasps, X_HOs):
            cid = plant.AddWeldConstraint(hand, RigidTransform(X_HO), self.bodies[obj], RigidTransform())
            self.welds.append((obj, tc, to, cid, X_HO))
            # how far the planned TCP is from the object's bounding box (0 inside): a plan that closes
            # the gripper away from the object grasps nothing
            p_OE = (np.linalg.inv(X_HO) @ X_HE)[:3, 3]
            pts = specs[obj].hull_points_O()
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            self.grasp_gaps.append(float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - p_OE, p_OE - hi)))))
        panda = finalize_panda(plant, scene_graph, handles)

        # controller plant: the arm with the fingers welded open (7 DoF)
        ctrl = MultibodyPlant(0.0)
        hc = add_panda(ctrl, add_gripper_actuators=False)
        for j in hc.finger_joints:
            pf, cf, axis = j.frame_on_parent(), j.frame_on_child(), np.asarray(j.translation_axis())
            ctrl.RemoveJoint(j)
            ctrl.WeldFrames(pf, cf, RigidTransform(axis * hc.description.finger_opening))
        ctrl.Finalize()
        n7 = 7
        idc = builder.AddSystem(InverseDynamicsController(ctrl, [cfg.kp] * n7, [cfg.ki] * n7, [cfg.kd] * n7, True))
        idc.set_name("arm_controller")

        nq, nv = plant.num_positions(), plant.num_velocities()
        S = np.zeros((14, nq + nv))
        S[np.arange(7), panda.arm_q_indices] = 1.0
        S[7 + np.arange(7), nq + panda.arm_v_indices] = 1.0
        sel = builder.AddSystem(MatrixGain(S))
        builder.Connect(plant.get_state_output_port(), sel.get_input_port())
        builder.Connect(sel.get_output_port(), idc.get_input_port_estimated_state())

        # desired arm motion: hold the first/last sample beyond the ends
        # (a PiecewisePolynomial extrapolates its end pieces, so the last sample is held explicitly)
        t_hold = float(traj.t[-1]) + cfg.settle_time + 1.0
        t_k = np.r_[traj.t, t_hold]
        pp = PiecewisePolynomial.CubicHermite(t_k, np.c_[traj.q.T, traj.q[-1]], np.c_[traj.dq.T, np.zeros(7)])
        self.q_traj = pp
        src = builder.AddSystem(TrajectorySource(pp, output_derivative_order=1))
        # the feed-forward acceleration is the spline's own (consistent with q_des; a separately
        # interpolated ddq that does not integrate to q_des makes the arm drift in low-inertia directions)
        acc = builder.AddSystem(TrajectorySource(pp.derivative(2)))
        builder.Connect(acc.get_output_port(), idc.get_input_port_desired_acceleration())
        from pydrake.systems.primitives import Adder

        nu = plant.num_actuators()
        B = np.zeros((nu, 7))
        B[panda.arm_actuator_indices, np.arange(7)] = 1.0
        act = builder.AddSystem(MatrixGain(B))
        tau_ff = self._contact_feedforward(traj, t_hold)
        self.force_loop = None
        arm_desired = src.get_output_port()  # [q; dq] the joint controllers track
        if tau_ff is not None:
            # force-controlled Use: add -J(q_plan)^T w to the arm torques, so that the tool presses on the
            # surface with the planned contact wrench w (position control alone, with the planned path on
            # the surface, would barely touch it)
            add = builder.AddSystem(Adder(2, 7))
            builder.Connect(idc.get_output_port_control(), add.get_input_port(0))
            builder.Connect(add.get_output_port(), act.get_input_port())
            fl = None
            if cfg.force_loop:
                # admittance loop during contact: the set-point moves along the planned force direction
                # until the measured contact force is the planned one
                fl = builder.AddSystem(_ForceLoop(traj, cfg, plant.num_positions() + plant.num_velocities(),
                                                  tau_ff if cfg.force_ff_ramp is not None else None))
                fl.set_name("contact_force_loop")
                builder.Connect(plant.get_state_output_port(), fl.get_input_port(0))
                builder.Connect(plant.get_contact_results_output_port(), fl.get_input_port(1))
            if fl is not None and cfg.force_ff_ramp is not None:
                builder.Connect(fl.get_output_port(1), add.get_input_port(1))  # contact-gated feed-forward
            else:
                ff = builder.AddSystem(TrajectorySource(tau_ff))
                builder.Connect(ff.get_output_port(), add.get_input_port(1))
            if fl is not None:
                shifted = builder.AddSystem(Adder(2, 14))
                builder.Connect(src.get_output_port(), shifted.get_input_port(0))
                builder.Connect(fl.get_output_port(0), shifted.get_input_port(1))
                arm_desired = shifted.get_output_port()
                self.force_loop = fl
        else:
            builder.Connect(idc.get_output_port_control(), act.get_input_port())
        builder.Connect(arm_desired, idc.get_input_port_desired_state())
        builder.Connect(act.get_output_port(), plant.get_actuation_input_port())

        # finger desired state [qd(actuators); vd(actuators)] of the Panda's model instance
        # per grasp, the finger opening that just touches the object: half its extent along the hand's
        # finger axis (y of the hand frame) at the planned grasp pose
        widths = []
        for (obj, _tc, _to), X_HO in zip(grasps, X_HOs):
            pts_H = specs[obj].hull_points_O() @ np.asarray(X_HO)[:3, :3].T + np.asarray(X_HO)[:3, 3]
            widths.append(0.5 * float(pts_H[:, 1].max() - pts_H[:, 1].min()))
        t_f, open_f = self._finger_schedule(traj, grasps, cfg, handles.description.finger_opening, widths)
        na = plant.num_actuators(handles.model_instance)
        acts = list(plant.GetJointActuatorIndices(handles.model_instance))
        fk = [acts.index(a.index()) for a in handles.finger_actuators]
        rows = np.zeros((2 * na, t_f.size))
        for k in fk:
            rows[k] = open_f
        fsrc = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t_f, rows)))
        desired = plant.get_desired_state_input_port(handles.model_instance)
        if cfg.joint_stiffness is None:
            builder.Connect(fsrc.get_output_port(), desired)
        else:
            # the arm joints' PD set-points are the trajectory's [q; dq], next to the fingers' openings
            ak = [acts.index(a.index()) for a in handles.arm_actuators]
            P = np.zeros((2 * na, 14))
            P[ak, np.arange(7)] = 1.0
            P[[na + k for k in ak], 7 + np.arange(7)] = 1.0
            arm_set = builder.AddSystem(MatrixGain(P))
            builder.Connect(arm_desired, arm_set.get_input_port())
            both = builder.AddSystem(Adder(2, 2 * na))
            builder.Connect(arm_set.get_output_port(), both.get_input_port(0))
            builder.Connect(fsrc.get_output_port(), both.get_input_port(1))
            builder.Connect(both.get_output_port(), desired)

        self.visualizer = None
        if meshcat is not None:
            params = MeshcatVisualizerParams()
            params.role = Role.kIllustration
            params.publish_period = 1.0 / cfg.html_fps
            self.visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)

        self.diagram = builder.Build()
        self.plant, self.panda, self.idc, self.hand = plant, panda, idc, hand
        self.scene = scene
        # label every body: robot bodies by name, objects by object name, the world/table as "table"
        self.robot_bodies = {b.index(): b.name() for b in handles.bodies}
        self.object_of = {b.index(): name for name, b in self.bodies.items()}
        self.body_of_geometry = {g: b.index() for b in [plant.world_body(), *handles.bodies, *self.bodies.values()]
                                 for g in plant.GetCollisionGeometriesForBody(b)}
        if self.force_loop is not None:
            self.force_loop.labels = (self.robot_bodies, self.object_of, self.body_of_geometry)

    @staticmethod
    def _contact_feedforward(traj, t_hold: float):
        """``-J(q_plan)^T w_W`` over time as a first-order-hold trajectory, or None without contact."""
        W = getattr(traj, "wrench_W", None)
        if W is None or not np.any(W):
            return None
        from pydrake.trajectories import PiecewisePolynomial

        from tbbf_planner.robot import PandaKinematics

        kin = PandaKinematics()
        tau = np.zeros((traj.t.size, 7))
        for i in np.flatnonzero(np.any(W != 0.0, axis=1)):
            tau[i] = -kin.jacobian(traj.q[i]).T @ W[i]
        return PiecewisePolynomial.FirstOrderHold(np.r_[traj.t, t_hold], np.c_[tau.T, np.zeros(7)])

    @staticmethod
    def _finger_schedule(traj, grasps, cfg: SimConfig, opening: float, widths=None):
        """Piecewise-linear finger opening (m): open, closing from each t_close (to ``finger_squeeze``
        inside the object's half width ``widths[k]``, default ``finger_closed``), opening from each t_open."""
        t_end = traj.t[-1] + cfg.settle_time + 1.0
        pts = [(0.0, opening)]
        for k, (_obj, tc, to) in enumerate(grasps):
            closed = cfg.finger_closed
            if widths is not None:
                closed = float(np.clip(widths[k] - cfg.finger_squeeze, cfg.finger_closed, opening))
            ramp = max((opening - closed) / cfg.finger_speed, 1e-3)
            pts += [(tc, opening), (tc + ramp, closed)]
            if to is not None:
                pts += [(to, closed), (to + ramp, opening)]
        pts.append((max(t_end, pts[-1][0] + 1e-3), pts[-1][1]))
        t = np.array([p[0] for p in pts])
        v = np.array([p[1] for p in pts])
        keep = np.r_[True, np.diff(t) > 1e-9]  # drop coincident knots (event at t = 0)
        return t[keep], v[keep]


def _seg_times(traj) -> list[tuple[int, str, str | None, float, float]]:
    out = []
    tt = traj.t
    for i, s in enumerate(traj.segments):
        a = float(tt[min(s.start, tt.size - 1)])
        b = float(tt[min(s.stop, tt.size - 1)]) if s.stop < tt.size else float(tt[-1]) + 1e-9
        out.append((i, s.therblig.code, s.obj, a, b))
    return out


def _check_inputs(scene, traj) -> None:
    from tbbf_planner.scene import Scene
    from tbbf_planner.trajectory import TimedTrajectory

    if not isinstance(scene, Scene):
        raise ValidationError(f"scene is {type(scene).__name__}", field="scene", expected="a Scene")
    if not isinstance(traj, TimedTrajectory):
        raise ValidationError(f"traj is {type(traj).__name__}", field="traj", expected="a TimedTrajectory")
    traj.validate()


def simulate(scene, traj, *, criteria: SuccessCriteria | None = None, config: SimConfig | None = None,
             html: str | Path | None = None) -> SimReport:
    """Simulate ``traj`` in ``scene`` and check ``criteria``.

    Args:
        scene: :class:`tbbf_planner.scene.Scene`, the new scene (objects at their start poses).
        traj: :class:`tbbf_planner.trajectory.TimedTrajectory` with gripper events (``at`` in s).
        criteria: what must hold (default :func:`default_criteria`: grasped objects end where the plan
            puts them, uninvolved objects untouched, tracking and torque limits).
        config: :class:`SimConfig` (default ``SimConfig()``).
        html: if given, write a self-contained Meshcat replay (one offline HTML file) there.

    Returns:
        :class:`SimReport`; SIM_ERROR (with ``diagnosis``) if the simulation could not be built or run.

    Raises:
        ValidationError: ``scene``/``traj``/``criteria`` are malformed (wrong types, events or criteria
            naming objects not in the scene).
    """
    cfg = config if config is not None else SimConfig()
    _check_inputs(scene, traj)
    names = list(scene.object_names)
    grasps = _pair_events(traj, names)
    if criteria is None:
        criteria = default_criteria(scene, traj)
    criteria.check_objects(names)
    seg_times = _seg_times(traj)
    t_wall0 = time.perf_counter()
    meshcat = None
    try:
        _, X_HOs = planned_object_poses(scene, traj)
        if html is not None:
            from pydrake.geometry import Meshcat

            meshcat = Meshcat()
        sim = _Sim(scene, traj, cfg, X_HOs, grasps, meshcat)
        t_build = time.perf_counter() - t_wall0
        log_, metrics = _run(sim, scene, traj, cfg)
    except TbbfError:
        raise
    except Exception as exc:  # noqa: BLE001 - Drake raises RuntimeError subclasses; report, never crash
        log.warning("simulation failed: %s", exc)
        return SimReport(SimStatus.SIM_ERROR, diagnosis=(f"{type(exc).__name__}: {exc}",),
                         metrics={"wall_time": time.perf_counter() - t_wall0})
    metrics["build_time"] = t_build
    report = evaluate(criteria, log_, seg_times, metrics)
    if html is not None:
        from tbbf_planner.demo import atomic_write_bytes

        sim.visualizer.PublishRecording()
        out = atomic_write_bytes(html, meshcat.StaticHtml().encode("utf-8"))
        report = SimReport(report.status, report.criteria, report.segments, report.contacts, report.diagnosis,
                           report.metrics, report.log, str(out))
    log.info("simulate: %s in %.1f s wall for %.1f s sim (x%.1f real time)", report.status.value,
             metrics["wall_time"], metrics["sim_time"], metrics["real_time_factor"])
    return report


# ------------------------------------------------------------------------------------------ running
def _run(sim: _Sim, scene, traj, cfg: SimConfig) -> tuple[SimLog, dict]:
    from pydrake.systems.analysis import Simulator

    plant, panda = sim.plant, sim.panda
    simulator = Simulator(sim.diagram)
    simulator.set_target_realtime_rate(cfg.realtime_rate)
    root = simulator.get_mutable_context()
    pc = plant.GetMyMutableContextFromRoot(root)
    q0, dq0, _ = traj.at(float(traj.t[0]))
    panda.set_positions(pc, q0)
    plant.SetVelocities(pc, panda.model_instance, np.r_[dq0, 0.0, 0.0])
    from pydrake.math import RigidTransform

    for o in scene.objects:
        plant.SetFreeBodyPose(pc, sim.bodies[o.name], RigidTransform(np.asarray(o.X_WO)))
    for *_, cid, _X in sim.welds:
        plant.SetConstraintActiveStatus(pc, cid, False)
    if sim.visualizer is not None:
        sim.visualizer.StartRecording(False)
    simulator.Initialize()

    t_end = float(traj.t[-1]) + cfg.settle_time
    n = int(math.floor((t_end - traj.t[0]) / cfg.log_dt + 1e-9)) + 1
    times = traj.t[0] + cfg.log_dt * np.arange(n)
    # switching times: each weld on at t_close, off at t_open
    switches = sorted([(tc, k, True) for k, (_o, tc, _to, _c, _X) in enumerate(sim.welds)]
                      + [(to, k, False) for k, (_o, _tc, to, _c, _X) in enumerate(sim.welds) if to is not None])
    si = 0
    held: str = ""
    weld_snap: list[dict] = []
    obj_names = list(sim.bodies)
    K = n
    L = dict(q=np.zeros((K, 7)), q_des=np.zeros((K, 7)), tau=np.zeros((K, 7)), finger=np.zeros((K, 2)),
             env=np.zeros(K), p_WE=np.zeros((K, 3)))
    poses = {nm: np.zeros((K, 4, 4)) for nm in obj_names}
    touches = {nm: np.zeros(K) for nm in obj_names}
    touch_body = {nm: np.full(K, "", dtype=object) for nm in obj_names}
    held_log = np.full(K, "", dtype=object)
    active_weld: int | None = None
    q_des_all = traj.at(np.clip(times, traj.t[0], traj.t[-1]))[0]
    net_u = plant.get_net_actuation_output_port()  # what the actuators apply (controller + PD)
    cr_port = plant.get_contact_results_output_port()
    t0 = time.perf_counter()
    c0 = time.process_time()

    def do_switch(k: int, on: bool) -> None:
        nonlocal held, active_weld
        obj, tc, _to, cid, X_HO = sim.welds[k]
        if on:
            X_WH = plant.EvalBodyPoseInWorld(pc, sim.hand).GetAsMatrix4()
            X_WO = plant.EvalBodyPoseInWorld(pc, sim.bodies[obj]).GetAsMatrix4()
            X_want = X_WH @ X_HO
            gap = float(np.linalg.norm(X_want[:3, 3] - X_WO[:3, 3]))
            ang = math.degrees(math.acos(np.clip((np.trace(X_want[:3, :3].T @ X_WO[:3, :3]) - 1) / 2, -1, 1)))
            plan_gap = sim.grasp_gaps[k]
            ok = gap <= cfg.max_weld_gap and plan_gap <= cfg.max_weld_gap
            weld_snap.append({"object": obj, "t": float(tc), "position": gap, "angle_deg": ang,
                              "planned_tcp_to_object": plan_gap, "welded": ok})
            if not ok:
                log.info("grasp of %r at %.2f s missed: object %.3f m from the weld pose, planned TCP %.3f m "
                         "from the object", obj, tc, gap, plan_gap)
                return
            plant.SetConstraintActiveStatus(pc, cid, True)
            held, active_weld = obj, k
        elif active_weld == k:
            plant.SetConstraintActiveStatus(pc, cid, False)
            held, active_weld = "", None
        if sim.force_loop is not None:
            sim.force_loop.held = held

    for i, tl in enumerate(times):
        while si < len(switches) and switches[si][0] <= tl + 1e-12:
            ts, k, on = switches[si]
            if ts > root.get_time():
                simulator.AdvanceTo(float(ts))
            do_switch(k, on)
            si += 1
        if tl > root.get_time():
            simulator.AdvanceTo(float(tl))
        q = plant.GetPositions(pc)
        L["q"][i] = q[panda.arm_q_indices]
        L["finger"][i] = q[panda.finger_q_indices]
        L["tau"][i] = net_u.Eval(pc)[panda.arm_actuator_indices]
        L["p_WE"][i] = plant.CalcRelativeTransform(pc, plant.world_frame(), panda.tcp_frame).translation()
        for nm in obj_names:
            poses[nm][i] = plant.EvalBodyPoseInWorld(pc, sim.bodies[nm]).GetAsMatrix4()
        held_log[i] = held
        _contacts(sim, cr_port.Eval(pc), held, i, L["env"], touches, touch_body)
        if not np.all(np.isfinite(q)):
            raise RuntimeError(f"the state became non-finite at t = {tl:.3f} s")
        if cfg.max_wall_time is not None and time.perf_counter() - t0 > cfg.max_wall_time:
            raise RuntimeError(f"stopped after {cfg.max_wall_time:.0f} s of wall-clock time at simulated "
                               f"t = {tl:.2f} of {times[-1]:.2f} s (SimConfig.max_wall_time)")
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    L["q_des"][:] = q_des_all
    slog = SimLog(times, L["q"], L["q_des"], L["tau"], np.asarray(panda.handles.limits.tau_max, dtype=float),
                  L["finger"], L["env"], L["p_WE"], poses, held_log, touches, touch_body)
    sim_time = float(times[-1] - times[0])
    # cpu_time: this process's CPU seconds; on a shared machine wall time also counts other jobs' turns
    metrics = {"sim_time": sim_time, "wall_time": wall, "real_time_factor": sim_time / max(wall, 1e-9),
               "cpu_time": cpu, "real_time_factor_cpu": sim_time / max(cpu, 1e-9),
               "time_step": cfg.time_step, "contact_approximation": cfg.contact_approximation,
               "log_dt": cfg.log_dt, "weld_snap": weld_snap}
    return slog, metrics


def _env_force_on_robot(results, labels, held: str) -> np.ndarray:
    """Net contact force (N, in W) of the environment on the robot and the held object ``held``."""
    robot, obj_of, body_of_geometry = labels
    f_env = np.zeros(3)
    pairs = []
    for c in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(c)
        pairs.append((info.bodyA_index(), info.bodyB_index(), np.asarray(info.contact_force())))
    for c in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(c)
        surf = info.contact_surface()
        pairs.append((body_of_geometry.get(surf.id_M()), body_of_geometry.get(surf.id_N()),
                      -np.asarray(info.F_Ac_W().translational())))
    for a, b, f_B in pairs:
        a_side = a in robot or bool(held and obj_of.get(a) == held)
        b_side = b in robot or bool(held and obj_of.get(b) == held)
        if a_side != b_side:
            f_env += -f_B if a_side else f_B
    return f_env


def _make_force_loop_class():
    from pydrake.common.value import AbstractValue
    from pydrake.multibody.plant import ContactResults
    from pydrake.systems.framework import LeafSystem

    class ForceLoop(LeafSystem):
        """Admittance force loop of a contact phase: it moves the arm's set-point along the planned force
        direction until the measured contact force is the planned one.

        While the plan expects contact (``|f_plan(t)| > force_threshold``, ``f_plan`` the force part of
        ``TimedTrajectory.wrench_W``: the force of the environment on the hand), it measures the
        (low-passed) contact force ``f`` of the environment on the hand and the held object, and integrates
        the error of its component along ``n = f_plan / |f_plan|``: ``ż = force_admittance (|f_plan| - n·f)``
        (m/s, clamped to ``±force_speed``), ``z`` in ``[-force_offset_max, force_offset_max]``. The set-point
        of the joint controllers moves by ``Δq = J(q_plan)⁺ [-z n; 0]`` (damped least squares): pushing
        into the surface while the force is short of the plan, backing off while it is over. Without
        measured contact (``n·f < force_contact_min``) it searches at ``force_search`` times the top speed.
        Outside contact ``z`` returns to 0 at ``force_speed``. A position offset instead of an extra torque
        keeps the loop independent of the joint stiffness (with a stiff arm, a torque loop has to fight a
        path a few millimetres inside the surface with tens of newtons) and is how a Panda's force task
        is commonly run: an admittance outer loop on an impedance-controlled arm. Discrete, at
        ``force_period``: deterministic. Output: ``[Δq; 0]`` (14), added to the desired state ``[q; dq]``.
        """

        def __init__(self, traj, cfg, nx, tau_ff=None):
            super().__init__()
            from tbbf_planner.robot import PandaKinematics

            self.kin = PandaKinematics()
            self.traj = traj
            self.t_k = np.asarray(traj.t, dtype=float)
            self.F_k = np.asarray(traj.wrench_W, dtype=float)[:, :3]
            self.on_k = np.linalg.norm(self.F_k, axis=1) > cfg.force_threshold
            # guarded phases: Grasp, Release and contact-free Use (the hand or a held object meets a
            # surface by plan, without a planned force)
            from tbbf_planner.therbligs import Therblig

            codes = np.array([traj.segments[int(i)].therblig for i in np.asarray(traj.segment)], dtype=object)
            self.guard_k = np.isin(codes, [Therblig.GRASP, Therblig.RELEASE, Therblig.USE]) & ~self.on_k
            if cfg.force_guard is None:
                self.guard_k[:] = False
            self.cfg = cfg
            self.held = ""
            self.labels = ({}, {}, {})
            self.dt = max(cfg.force_period, cfg.time_step)
            self.DeclareVectorInputPort("state", nx)
            self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
            # [z (m), filtered measured force along n (N), n (3), feed-forward share s (0..1),
            #  contact latched (0/1), planned TCP position at the contact p0 (3, m)]
            self.xd = self.DeclareDiscreteState(10)
            self.DeclarePeriodicDiscreteUpdateEvent(self.dt, 0.0, self._update)
            self.DeclareVectorOutputPort("dx_desired", 14, self._out, {self.discrete_state_ticket(self.xd)})
            self.tau_ff = tau_ff
            self.DeclareVectorOutputPort("tau_feedforward", 7, self._out_ff,
                                         {self.discrete_state_ticket(self.xd), self.time_ticket()})

        def _plan(self, t):
            f = np.array([np.interp(t, self.t_k, self.F_k[:, c]) for c in range(3)])
            return f, float(np.linalg.norm(f))

        def _update(self, context, xd):
            cfg, dt = self.cfg, self.dt
            x = np.array(context.get_discrete_state(self.xd).get_value())
            z, f_f, n, share, latched, p0 = x[0], x[1], x[2:5], x[5], x[6], x[7:10]
            t = context.get_time()
            k = int(np.searchsorted(self.t_k, t))
            if z == 0.0 and share == 0.0 and latched == 0.0 and not np.any(n) and not self.on_k[max(k - 1, 0):k + 1].any() \
                    and not self.guard_k[max(k - 1, 0):k + 1].any():
                return  # idle, and no planned contact or guarded phase around t: the state stays (fast path)
            f_plan, mag = self._plan(t)
            if mag <= cfg.force_threshold:
                # the planned contact is over: the next one starts without feed-forward, unlatched; the
                # dropped normal motion becomes part of the offset, which then returns to 0 smoothly
                if latched:
                    z -= self._dropped(t, p0) / max(float(n[2]), 0.5)
                share, latched, p0 = 0.0, 0.0, np.zeros(3)
            dz = cfg.force_speed * dt
            up = np.array([0.0, 0.0, 1.0])
            guard = mag <= cfg.force_threshold and bool(self.guard_k[min(max(k - 1, 0), self.guard_k.size - 1)])
            if guard and (z == 0.0 or np.allclose(n, up)):
                # force guard: the support force of the environment on the hand and the held object
                # (upwards) is kept below force_guard by lifting the set-point, as a Panda's impedance
                # controller yields when a placed object meets its surface a few millimetres early
                f_meas = _env_force_on_robot(self.get_input_port(1).Eval(context), self.labels, self.held)
                a = dt / (cfg.force_filter_s + dt)
                f_f = f_f + a * (float(up @ f_meas) - f_f)
                n = up
                if f_f > cfg.force_guard:
                    z = float(max(z + max(cfg.force_admittance * (cfg.force_guard - f_f) * dt, -dz),
                                  -cfg.force_offset_max))
                elif f_f < 0.5 * cfg.force_guard:
                    z = float(min(z + dz, 0.0))
                if z == 0.0 and f_f < 0.5 * cfg.force_guard:
                    n, f_f = np.zeros(3), 0.0
            elif mag > cfg.force_threshold:
                n_new = f_plan / mag
                f_meas = _env_force_on_robot(self.get_input_port(1).Eval(context), self.labels, self.held)
                a = dt / (cfg.force_filter_s + dt)
                fn = float(n_new @ f_meas)
                f_f = fn if not np.any(n) else f_f + a * (fn - f_f)
                n = n_new
                if f_f < cfg.force_contact_min and share == 0.0:  # no contact yet: search towards it
                    z = max(z, min(z + cfg.force_search * dz, cfg.force_search_depth))
                else:
                    if cfg.force_ff_ramp is not None:  # contact made: the feed-forward ramps in and stays
                        share = min(1.0, share + dt / cfg.force_ff_ramp)
                    if latched == 0.0 and cfg.force_hold_normal:
                        latched, p0 = 1.0, self._p_plan(t)
                    if f_f < cfg.force_contact_min:  # contact lost: search again
                        z = max(z, min(z + cfg.force_search * dz, cfg.force_search_depth))
                    else:
                        step = float(np.clip(cfg.force_admittance * (mag - f_f) * dt, -dz, dz))
                        z = float(np.clip(z + step, -cfg.force_offset_max, cfg.force_offset_max))
            else:
                z = float(np.clip(0.0, z - dz, z + dz))
                f_f = 0.0
                if z == 0.0:
                    n = np.zeros(3)
            xd.get_mutable_vector(self.xd).SetFromVector(np.r_[z, f_f, n, share, latched, p0])

        def _p_plan(self, t) -> np.ndarray:
            q = self.traj.at(float(np.clip(t, self.t_k[0], self.t_k[-1])))[0]
            return self.kin.fk(q)[:3, 3].copy()

        def _dropped(self, t, p0) -> float:
            """m, how far the plan has moved down into the surface since the contact at ``p0``."""
            return max(float(p0[2] - self._p_plan(t)[2]), 0.0)

        def _out_ff(self, context, output):
            share = float(context.get_discrete_state(self.xd).get_value()[5])
            if self.tau_ff is None or share == 0.0:
                output.SetFromVector(np.zeros(7))
                return
            output.SetFromVector(share * np.asarray(self.tau_ff.value(context.get_time())).ravel())

        def _out(self, context, output):
            x = context.get_discrete_state(self.xd).get_value()
            if (x[0] == 0.0 and x[6] == 0.0) or not np.any(x[2:5]):
                output.SetFromVector(np.zeros(14))
                return
            t = float(np.clip(context.get_time(), self.t_k[0], self.t_k[-1]))
            q = self.traj.at(t)[0]
            J = self.kin.jacobian(q)
            n = np.asarray(x[2:5])
            dx = np.r_[-float(x[0]) * n, 0.0, 0.0, 0.0]
            if x[6] > 0.0:  # contact latched: drop the plan's motion down into the surface since the contact
                dx[2] += max(float(x[9]) - float(self.kin.fk(q)[2, 3]), 0.0)
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), dx)
            output.SetFromVector(np.r_[dq, np.zeros(7)])

    return ForceLoop


_FORCE_LOOP_CLASS = None


def _ForceLoop(traj, cfg, nx, tau_ff=None):
    global _FORCE_LOOP_CLASS
    if _FORCE_LOOP_CLASS is None:
        _FORCE_LOOP_CLASS = _make_force_loop_class()
    return _FORCE_LOOP_CLASS(traj, cfg, nx, tau_ff)


def _contacts(sim: _Sim, results, held: str, i: int, env: np.ndarray, touches: dict, touch_body: dict) -> None:
    """Classify the contacts (point pairs and hydroelastic surfaces) of one logged step (see SimLog)."""
    robot, obj_of = sim.robot_bodies, sim.object_of
    f_env = np.zeros(3)
    pairs = []
    for c in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(c)
        pairs.append((info.bodyA_index(), info.bodyB_index(), np.asarray(info.contact_force())))  # on B
    for c in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(c)
        surf = info.contact_surface()
        a = sim.body_of_geometry.get(surf.id_M())
        b = sim.body_of_geometry.get(surf.id_N())
        pairs.append((a, b, -np.asarray(info.F_Ac_W().translational())))  # F_Ac_W acts on A (of M)
    for a, b, f_B in pairs:
        a_side = a in robot or bool(held and obj_of.get(a) == held)
        b_side = b in robot or bool(held and obj_of.get(b) == held)
        if a_side == b_side:  # both robot/held (grasp contact) or both environment
            continue
        if a_side:
            f_on_robot, other, mine = -f_B, b, a
        else:
            f_on_robot, other, mine = f_B, a, b
        f_env += f_on_robot
        name = obj_of.get(other)
        if name is not None:
            mag = float(np.linalg.norm(f_B))
            if mag >= touches[name][i]:
                touches[name][i] = mag
                touch_body[name][i] = robot.get(mine, obj_of.get(mine, "?"))
    env[i] = float(np.linalg.norm(f_env))


