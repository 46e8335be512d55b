"""The Drake diagram of the simulation check (:func:`build_diagram`).

A discrete ``MultibodyPlant`` (``SimConfig.time_step``, contact per :class:`~tbbf_planner.sim.config.
ContactConfig`) holds:

* the table, a compliant hydroelastic box whose top is z = 0 (:class:`~tbbf_planner.sim.config.
  ContactConfig`: every object meets it over its whole bottom face);
* every scene object as a free body with its frame at O (:mod:`tbbf_planner.sim.bodies`), compliant
  hydroelastic or rigid per ``ContactConfig``;
* the Panda with its hand (:func:`tbbf_planner.robot.drake_plant.add_panda`), built with the given
  limits;
* one SAP weld constraint per grasp between the hand and the object, built inactive at the planned
  ``X_HO`` (a weld's relative pose is fixed before the plant is finalized); the run loop switches it on
  at the close if the fingers hold the object (:mod:`tbbf_planner.sim.grasp_check`) and off at the open;
* one weld per object the plan never acts on, to an anchor welded to the world, at the object's scene
  pose: it holds the object while it sleeps (:mod:`tbbf_planner.sim.sleep`); the robot's base and first
  link do not collide with the table (neither moves against it).

The arm is driven by inverse dynamics on an arm-only, continuous controller plant (fingers welded open,
7 DoF; without an integral gain a stateless ``InverseDynamics`` behind matrix gains, so that the diagram
has no continuous state, otherwise an ``InverseDynamicsController``) tracking a cubic-Hermite
``PiecewisePolynomial`` through the trajectory's samples, with the joint impedance of
:class:`~tbbf_planner.sim.config.ArmControlConfig` as actuator PDs.
A trajectory with planned contact (``TimedTrajectory.wrench_W``) adds the feed-forward ``-J(q_plan)ᵀ w``
to the arm torques and, with ``SimConfig.force``, the admittance loop
(:class:`~tbbf_planner.sim.force_loop.ForceLoop`) that shifts the set-point and gates the feed-forward.
The fingers are PD-controlled actuators that close at each ``close`` event to just inside the object's
width and open at each ``open`` event at ``GraspConfig.finger_speed``.

Imported only when a simulation is built (it imports pydrake).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (AddCompliantHydroelasticProperties, AddContactMaterial, AddRigidHydroelasticProperties,
                              Box, Cylinder, MeshcatVisualizer, MeshcatVisualizerParams,
                              ProximityProperties, Role)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import PdControllerGains, RotationalInertia, SpatialInertia
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, MatrixGain, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from tbbf_planner.robot import PandaKinematics
from tbbf_planner.robot.drake_plant import PandaHandles, PandaPlant, add_panda, finalize_panda
from tbbf_planner.robot.limits import PandaLimits
from tbbf_planner.sim.bodies import mass_properties, mesh_resolution_hint
from tbbf_planner.sim.config import ContactConfig, SimConfig
from tbbf_planner.sim.contacts import BodyLabels
from tbbf_planner.sim.force_loop import ForceLoop
from tbbf_planner.sim.planned import Grasp
from tbbf_planner.sim.sleep import Sleeper

__all__ = ["SimDiagram", "Weld", "build_diagram"]

_N_ARM = 7


@dataclass(frozen=True)
class Weld:
    """The weld constraint ``constraint`` of one grasp: ``obj`` held at ``X_HO`` (4x4) from ``t_close``
    to ``t_open`` s (None: never released); ``tcp_gap`` m, how far the planned TCP is from the object's
    bounding box at the grasp (0 inside)."""

    obj: str
    t_close: float
    t_open: float | None
    constraint: object
    X_HO: np.ndarray
    tcp_gap: float


@dataclass(frozen=True, eq=False)
class SimDiagram:
    """The built diagram and the handles the run loop needs.

    Attributes:
        diagram: the Drake ``Diagram``. plant: its ``MultibodyPlant``. panda: the Panda's
            :class:`~tbbf_planner.robot.drake_plant.PandaPlant` handles (limits included).
        hand: the hand's body. bodies: object name -> its body. welds: one :class:`Weld` per grasp.
        labels: :class:`~tbbf_planner.sim.contacts.BodyLabels` of the plant's bodies.
        force_loop: the :class:`ForceLoop` system, or None. visualizer: the ``MeshcatVisualizer``, or None.
        controller_plant: the arm-only plant of the inverse dynamics (held here: the diagram's inverse
            dynamics system points to it). scene_graph: the ``SceneGraph``.
        sleepers: a :class:`~tbbf_planner.sim.sleep.Sleeper` per object the plan never acts on, held at its
            scene pose by a weld to an anchor welded to the world while it sleeps; none with
            ``SimConfig.sleep_margin`` None.
    """

    diagram: object
    plant: object
    panda: PandaPlant
    hand: object
    bodies: dict
    welds: tuple[Weld, ...]
    labels: BodyLabels
    force_loop: ForceLoop | None = None
    visualizer: object | None = None
    controller_plant: object | None = None
    scene_graph: object | None = None
    sleepers: tuple[Sleeper, ...] = ()


def build_diagram(scene, traj, cfg: SimConfig, grasps: list[Grasp], X_HOs: list[np.ndarray], *,
                  meshcat=None, limits: PandaLimits | None = None) -> SimDiagram:
    """The diagram of ``traj`` in ``scene`` (module docstring).

    Args:
        grasps, X_HOs: the plan's grasps and their hand-to-object poses
            (:func:`~tbbf_planner.sim.planned.planned_object_poses`).
        meshcat: a ``Meshcat`` to add a visualizer for (None: none).
        limits: the Panda's limits (default: the datasheet's, :meth:`PandaLimits.load`).
    """
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(
        time_step=cfg.time_step, discrete_contact_approximation=cfg.contact.approximation,
        contact_model=cfg.contact.model, sap_near_rigid_threshold=cfg.contact.near_rigid_threshold), builder)
    handles = _add_robot(plant, cfg, limits)
    _add_table(plant, scene.table, cfg)
    involved = {e.obj for e in traj.events} | {sg.obj for sg in traj.segments if sg.obj}
    bodies = {o.name: _add_object(plant, o.spec, cfg.contact, o.name in involved) for o in scene.objects}
    hand = plant.GetBodyByName(handles.description.tcp_parent, handles.model_instance)
    specs = {o.name: o.spec for o in scene.objects}
    welds = _add_grasp_welds(plant, hand, handles, bodies, specs, grasps, X_HOs)
    holds = _add_sleep_holds(plant, scene, bodies, involved, cfg)
    panda = finalize_panda(plant, scene_graph, handles)
    _filter_base_and_table(plant, scene_graph, handles)

    idc = _add_arm_controller(builder, plant, panda, cfg)
    t_hold = float(traj.t[-1]) + cfg.settle_time + 1.0
    arm_desired, force_loop = _add_arm_commands(builder, plant, panda, idc, traj, cfg, t_hold)
    widths = [_half_width(specs[g.obj], X_HO) for g, X_HO in zip(grasps, X_HOs)]
    _add_finger_commands(builder, plant, handles, arm_desired, traj, grasps, cfg, widths)
    visualizer = _add_meshcat(builder, scene_graph, meshcat, cfg) if meshcat is not None else None

    diagram = builder.Build()
    # every body labelled: robot bodies by name, objects by object name, the world (the table) by index
    inspector = scene_graph.model_inspector()
    labels = BodyLabels(
        robot={b.index(): b.name() for b in handles.bodies},
        object_of={b.index(): name for name, b in bodies.items()},
        body_of_geometry={g: b.index() for b in [plant.world_body(), *handles.bodies, *bodies.values()]
                          for g in plant.GetCollisionGeometriesForBody(b)},
        geometries_of_object={name: frozenset(plant.GetCollisionGeometriesForBody(b)) for name, b in bodies.items()},
        robot_hydroelastic=any(inspector.GetProximityProperties(g).HasProperty("hydroelastic", "compliance_type")
                               for b in handles.bodies for g in plant.GetCollisionGeometriesForBody(b)))
    if force_loop is not None:
        force_loop.labels = labels
    sleepers = tuple(Sleeper(name, cid, tuple(plant.GetCollisionGeometriesForBody(bodies[name])))
                     for name, cid in holds)
    return SimDiagram(diagram, plant, panda, hand, bodies, tuple(welds), labels, force_loop, visualizer,
                      idc.plant, scene_graph, sleepers)


# --------------------------------------------------------------------------------------- the plant
def _proximity(contact: ContactConfig, min_size: float, compliant: bool, modulus=None, friction=None,
               radius=None) -> ProximityProperties:
    """Proximity properties of a primitive with smallest dimension ``min_size`` (``radius``: a
    cylinder's): Coulomb friction, and rigid or compliant hydroelastic (unless point contact only)."""
    pr = ProximityProperties()
    mu = contact.friction if friction is None else friction
    AddContactMaterial(friction=CoulombFriction(mu, mu), properties=pr)
    pr.AddProperty("material", "relaxation_time", contact.relaxation_time)
    hint = mesh_resolution_hint(min_size, radius, contact.mesh_sagitta)  # boxes ignore it
    hydro = contact.model != "point"
    if hydro and compliant and min_size >= contact.thin_rigid:
        AddCompliantHydroelasticProperties(hint, modulus or contact.hydroelastic_modulus, pr)
    elif hydro:
        AddRigidHydroelasticProperties(hint, pr)
    return pr


def _filter_base_and_table(plant, scene_graph, handles: PandaHandles) -> None:
    """No contact between the table (the world's geometry) and the robot's base or first link: the base
    is welded to the world and the first link turns about the base's vertical axis, so neither moves
    against the table (the first link's collision cylinder reaches 9 cm into it, a contact pair that
    SAP would carry every step)."""
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    base = plant.GetBodyByName(handles.description.base_link, handles.model_instance)
    first = handles.arm_joints[0].child_body()
    robot = GeometrySet(plant.GetCollisionGeometriesForBody(base) + plant.GetCollisionGeometriesForBody(first))
    table = GeometrySet(plant.GetCollisionGeometriesForBody(plant.world_body()))
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeBetween(robot, table))


def _add_robot(plant, cfg: SimConfig, limits: PandaLimits | None) -> PandaHandles:
    """The Panda, its finger PDs and (with a joint impedance) its arm PDs."""
    handles = add_panda(plant, limits=limits)
    for a in handles.finger_actuators:
        a.set_controller_gains(PdControllerGains(p=cfg.grasp.finger_kp, d=cfg.grasp.finger_kd))
    arm = cfg.arm
    if arm.joint_stiffness is not None:
        # a PD per arm joint, integrated implicitly by SAP (stable at any stiffness with the plant's
        # step). SAP would clamp a PD actuator's total effort at its limit, and with the clamp active it
        # can stall on one step: the limit is lifted here and the logged net actuation (inverse dynamics
        # + feed-forward + PD) is checked against the limits instead
        for a, k, d in zip(handles.arm_actuators, arm.joint_stiffness, arm.joint_damping):
            a.set_controller_gains(PdControllerGains(p=float(k), d=float(d)))
            a.set_effort_limit(float("inf"))
    return handles


def _add_table(plant, table, cfg: SimConfig) -> None:
    """The table: a box of ``ContactConfig.table_thickness`` with its top at z = 0, compliant hydroelastic
    (``table_modulus``, with ``hydroelastic_margin``) for collision, and the same box for illustration."""
    lx, wy = table.size
    contact = cfg.contact
    thickness = contact.table_thickness
    X_WT = RigidTransform([table.center_xy[0], table.center_xy[1], -thickness / 2])
    props = ProximityProperties()
    mu = contact.friction
    AddContactMaterial(friction=CoulombFriction(mu, mu), properties=props)
    props.AddProperty("material", "relaxation_time", contact.relaxation_time)
    if contact.model != "point":
        AddCompliantHydroelasticProperties(thickness, contact.table_modulus, props)  # boxes ignore the hint
        if contact.hydroelastic_margin > 0.0:
            props.AddProperty("hydroelastic", "margin", contact.hydroelastic_margin)
    box = Box(lx, wy, thickness)
    plant.RegisterCollisionGeometry(plant.world_body(), X_WT, box, "table", props)
    plant.RegisterVisualGeometry(plant.world_body(), X_WT, box, "table_visual",
                                 np.r_[np.asarray(table.color) * 0.8, 1.0])


def _add_object(plant, spec, contact: ContactConfig, involved: bool):
    """A free body for ``spec`` (frame at O), one collision and visual geometry per primitive; it is
    compliant with ``compliant_objects``, or with ``compliant_task_objects`` if the plan acts on it."""
    mi = plant.AddModelInstance(f"object_{spec.name}")
    m, com, I = mass_properties(spec)
    M = SpatialInertia.MakeFromCentralInertia(m, com, RotationalInertia(I[0, 0], I[1, 1], I[2, 2],
                                                                        I[0, 1], I[0, 2], I[1, 2]))
    body = plant.AddRigidBody(spec.name, mi, M)
    compliant = contact.compliant_objects or (contact.compliant_task_objects and involved)
    for k, (shape, size, X_OP, color, _tex) in enumerate(spec.primitives()):
        h = size[2] if shape == "box" else size[1]
        X_OG = RigidTransform(np.asarray(X_OP)) @ RigidTransform([0.0, 0.0, h / 2])
        geom = Box(*size) if shape == "box" else Cylinder(size[0], size[1])
        dims = size if shape == "box" else (2 * size[0], size[1])
        props = _proximity(contact, min(dims), compliant, spec.contact_modulus, spec.friction,
                           size[0] if shape == "cylinder" else None)
        plant.RegisterCollisionGeometry(body, X_OG, geom, f"{spec.name}_{k}", props)
        plant.RegisterVisualGeometry(body, X_OG, geom, f"{spec.name}_{k}_visual", np.r_[color, 1.0])
    return body


def _add_sleep_holds(plant, scene, bodies: dict, involved: set, cfg: SimConfig) -> list[tuple[str, object]]:
    """``(name, weld)`` per object the plan never acts on: a weld holding it at its scene pose to an anchor
    body welded to the world (Drake 1.51 crashes on a weld constraint to the world body itself); none
    with ``SimConfig.sleep_margin`` None."""
    rest = [] if cfg.sleep_margin is None else [o for o in scene.objects if o.name not in involved]
    if not rest:
        return []
    anchor = plant.AddRigidBody("sleep_anchor", plant.AddModelInstance("sleep_anchor"),
                                SpatialInertia.SolidBoxWithMass(1.0, 0.01, 0.01, 0.01))
    plant.WeldFrames(plant.world_frame(), anchor.body_frame(), RigidTransform())
    return [(o.name, plant.AddWeldConstraint(anchor, RigidTransform(np.asarray(o.X_WO)), bodies[o.name],
                                             RigidTransform())) for o in rest]


def _add_grasp_welds(plant, hand, handles: PandaHandles, bodies: dict, specs: dict, grasps: list[Grasp],
                     X_HOs: list[np.ndarray]) -> list[Weld]:
    """One inactive weld per grasp at its planned ``X_HO``, with the planned TCP's gap to the object."""
    welds = []
    X_HE = np.asarray(handles.description.X_HE)
    for (obj, tc, to), X_HO in zip(grasps, X_HOs):
        cid = plant.AddWeldConstraint(hand, RigidTransform(X_HO), bodies[obj], RigidTransform())
        # how far the planned TCP is from the object's bounding box (0 inside): a plan that closes the
        # gripper away from the object grasps nothing
        p_OE = (np.linalg.inv(X_HO) @ X_HE)[:3, 3]
        pts = specs[obj].hull_points_O()
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        gap = float(np.linalg.norm(np.maximum(0.0, np.maximum(lo - p_OE, p_OE - hi))))
        welds.append(Weld(obj, tc, to, cid, X_HO, gap))
    return welds


# ---------------------------------------------------------------------------------- the controllers
class _ArmController:
    """The arm controller's ports: the desired state ``[q; dq]`` and acceleration in, the torques out."""

    def __init__(self, desired_state, desired_acceleration, control, plant) -> None:
        self._xd, self._ad, self._u = desired_state, desired_acceleration, control
        self.plant = plant  # the controller's plant: the inverse dynamics system keeps a pointer to it

    def get_input_port_desired_state(self):
        return self._xd

    def get_input_port_desired_acceleration(self):
        return self._ad

    def get_output_port_control(self):
        return self._u


def _add_arm_controller(builder, plant, panda: PandaPlant, cfg: SimConfig) -> _ArmController:
    """Inverse dynamics on an arm-only plant (fingers welded open), fed the arm's state.

    With ``ki`` 0 the commanded acceleration ``a_des + kp (q_des - q) + kd (dq_des - dq)`` is a sum of
    matrix gains into a stateless ``InverseDynamics``: the diagram then has no continuous state and the
    simulator only steps the discrete plant. With ``ki`` > 0 it is Drake's ``InverseDynamicsController``,
    whose integral is a continuous state that the simulator integrates between the plant's steps. Both
    compute the same torques for the same gains."""
    from pydrake.systems.controllers import InverseDynamics

    ctrl = MultibodyPlant(0.0)
    hc = add_panda(ctrl, add_gripper_actuators=False)
    for j in hc.finger_joints:
        pf, cf, axis = j.frame_on_parent(), j.frame_on_child(), np.asarray(j.translation_axis())
        ctrl.RemoveJoint(j)
        ctrl.WeldFrames(pf, cf, RigidTransform(axis * hc.description.finger_opening))
    ctrl.Finalize()
    arm = cfg.arm
    nq, nv = plant.num_positions(), plant.num_velocities()
    S = np.zeros((2 * _N_ARM, nq + nv))
    S[np.arange(_N_ARM), panda.arm_q_indices] = 1.0
    S[_N_ARM + np.arange(_N_ARM), nq + panda.arm_v_indices] = 1.0
    sel = builder.AddSystem(MatrixGain(S))
    builder.Connect(plant.get_state_output_port(), sel.get_input_port())
    if arm.ki > 0.0:
        idc = builder.AddSystem(InverseDynamicsController(ctrl, [arm.kp] * _N_ARM, [arm.ki] * _N_ARM,
                                                          [arm.kd] * _N_ARM, True))
        idc.set_name("arm_controller")
        builder.Connect(sel.get_output_port(), idc.get_input_port_estimated_state())
        return _ArmController(idc.get_input_port_desired_state(), idc.get_input_port_desired_acceleration(),
                              idc.get_output_port_control(), ctrl)
    eye = np.eye(_N_ARM)
    K = np.hstack([arm.kp * eye, arm.kd * eye])
    fb = builder.AddSystem(MatrixGain(-K))  # -kp q - kd dq, from the estimated state
    ref = builder.AddSystem(MatrixGain(K))  # kp q_des + kd dq_des
    acc = builder.AddSystem(Adder(3, _N_ARM))
    inv = builder.AddSystem(InverseDynamics(ctrl, InverseDynamics.InverseDynamicsMode.kInverseDynamics))
    inv.set_name("arm_controller")
    builder.Connect(sel.get_output_port(), fb.get_input_port())
    builder.Connect(sel.get_output_port(), inv.get_input_port_estimated_state())
    builder.Connect(fb.get_output_port(), acc.get_input_port(0))
    builder.Connect(ref.get_output_port(), acc.get_input_port(1))
    builder.Connect(acc.get_output_port(), inv.get_input_port_desired_acceleration())
    return _ArmController(ref.get_input_port(), acc.get_input_port(2), inv.get_output_port_generalized_force(), ctrl)


def _add_arm_commands(builder, plant, panda: PandaPlant, idc, traj, cfg: SimConfig, t_hold: float):
    """The trajectory source, the contact feed-forward and the force loop around the arm controller;
    returns (the output port of the arm's desired ``[q; dq]``, the force loop or None)."""
    # the last sample is held explicitly up to t_hold (a PiecewisePolynomial extrapolates its end pieces)
    t_k = np.r_[traj.t, t_hold]
    pp = PiecewisePolynomial.CubicHermite(t_k, np.c_[traj.q.T, traj.q[-1]], np.c_[traj.dq.T, np.zeros(_N_ARM)])
    src = builder.AddSystem(TrajectorySource(pp, output_derivative_order=1))
    # the feed-forward acceleration is the spline's own (consistent with q_des; a separately
    # interpolated ddq that does not integrate to q_des makes the arm drift in low-inertia directions)
    acc = builder.AddSystem(TrajectorySource(pp.derivative(2)))
    builder.Connect(acc.get_output_port(), idc.get_input_port_desired_acceleration())
    B = np.zeros((plant.num_actuators(), _N_ARM))
    B[panda.arm_actuator_indices, np.arange(_N_ARM)] = 1.0
    act = builder.AddSystem(MatrixGain(B))
    tau_ff = _contact_feedforward(traj, t_hold)
    arm_desired, force_loop = src.get_output_port(), None
    if tau_ff is None:
        builder.Connect(idc.get_output_port_control(), act.get_input_port())
    else:
        arm_desired, force_loop = _add_contact_control(builder, plant, idc, act, src, traj, cfg, tau_ff)
    builder.Connect(arm_desired, idc.get_input_port_desired_state())
    builder.Connect(act.get_output_port(), plant.get_actuation_input_port())
    return arm_desired, force_loop


def _add_contact_control(builder, plant, idc, act, src, traj, cfg: SimConfig, tau_ff):
    """Force-controlled Use: ``-J(q_plan)ᵀ w`` added to the arm torques, so that the tool presses on the
    surface with the planned wrench, and (with ``cfg.force``) the force loop, which shifts the arm's
    set-point and, with ``ForceConfig.ff_ramp``, gates the feed-forward by the measured contact."""
    add = builder.AddSystem(Adder(2, _N_ARM))
    builder.Connect(idc.get_output_port_control(), add.get_input_port(0))
    builder.Connect(add.get_output_port(), act.get_input_port())
    force = cfg.force
    if force is None:
        ff = builder.AddSystem(TrajectorySource(tau_ff))
        builder.Connect(ff.get_output_port(), add.get_input_port(1))
        return src.get_output_port(), None
    fl = builder.AddSystem(ForceLoop(traj, force, cfg.time_step, plant.num_positions() + plant.num_velocities(),
                                     tau_ff if force.ff_ramp is not None else None))
    fl.set_name("contact_force_loop")
    builder.Connect(plant.get_state_output_port(), fl.get_input_port(0))
    builder.Connect(plant.get_contact_results_output_port(), fl.get_input_port(1))
    if force.ff_ramp is not None:
        builder.Connect(fl.get_output_port(1), add.get_input_port(1))  # contact-gated feed-forward
    else:
        ff = builder.AddSystem(TrajectorySource(tau_ff))
        builder.Connect(ff.get_output_port(), add.get_input_port(1))
    shifted = builder.AddSystem(Adder(2, 2 * _N_ARM))
    builder.Connect(src.get_output_port(), shifted.get_input_port(0))
    builder.Connect(fl.get_output_port(0), shifted.get_input_port(1))
    return shifted.get_output_port(), fl


def _half_width(spec, X_HO: np.ndarray) -> float:
    """m, the finger opening that just touches the object: half its extent along the hand's finger axis
    (y of the hand frame) at the planned grasp pose."""
    pts_H = spec.hull_points_O() @ np.asarray(X_HO)[:3, :3].T + np.asarray(X_HO)[:3, 3]
    return 0.5 * float(pts_H[:, 1].max() - pts_H[:, 1].min())


def _add_finger_commands(builder, plant, handles: PandaHandles, arm_desired, traj, grasps: list[Grasp],
                         cfg: SimConfig, widths: list[float]) -> None:
    """The desired state ``[qd; vd]`` of the Panda's actuators: the fingers' opening schedule and, with
    a joint impedance, the arm's ``[q; dq]`` set-points."""
    t_f, open_f = _finger_schedule(traj, grasps, cfg, handles.description.finger_opening, widths)
    na = plant.num_actuators(handles.model_instance)
    acts = list(plant.GetJointActuatorIndices(handles.model_instance))
    rows = np.zeros((2 * na, t_f.size))
    for k in [acts.index(a.index()) for a in handles.finger_actuators]:
        rows[k] = open_f
    fsrc = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t_f, rows)))
    desired = plant.get_desired_state_input_port(handles.model_instance)
    if cfg.arm.joint_stiffness is None:
        builder.Connect(fsrc.get_output_port(), desired)
        return
    ak = [acts.index(a.index()) for a in handles.arm_actuators]
    P = np.zeros((2 * na, 2 * _N_ARM))
    P[ak, np.arange(_N_ARM)] = 1.0
    P[[na + k for k in ak], _N_ARM + np.arange(_N_ARM)] = 1.0
    arm_set = builder.AddSystem(MatrixGain(P))
    builder.Connect(arm_desired, arm_set.get_input_port())
    both = builder.AddSystem(Adder(2, 2 * na))
    builder.Connect(arm_set.get_output_port(), both.get_input_port(0))
    builder.Connect(fsrc.get_output_port(), both.get_input_port(1))
    builder.Connect(both.get_output_port(), desired)


def _add_meshcat(builder, scene_graph, meshcat, cfg: SimConfig):
    """A Meshcat visualizer of the illustration geometry, publishing at ``ReplayConfig.fps``."""
    params = MeshcatVisualizerParams()
    params.role = Role.kIllustration
    params.publish_period = 1.0 / cfg.replay.fps
    return MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)


# --------------------------------------------------------------------------------------- schedules
def _contact_feedforward(traj, t_hold: float):
    """``-J(q_plan)ᵀ w_W`` over time as a first-order-hold ``PiecewisePolynomial`` (zero at ``t_hold``),
    or None without planned contact."""
    W = getattr(traj, "wrench_W", None)
    if W is None or not np.any(W):
        return None
    kin = PandaKinematics()
    tau = np.zeros((traj.t.size, _N_ARM))
    for i in np.flatnonzero(np.any(W != 0.0, axis=1)):
        tau[i] = -kin.jacobian(traj.q[i]).T @ W[i]
    return PiecewisePolynomial.FirstOrderHold(np.r_[traj.t, t_hold], np.c_[tau.T, np.zeros(_N_ARM)])


def _finger_schedule(traj, grasps: list[Grasp], cfg: SimConfig, opening: float,
                     widths: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear finger opening (knot times s, openings m): open, closing from each t_close (to
    ``finger_squeeze`` inside the object's half width ``widths[k]``, at least ``finger_closed``),
    opening from each t_open, at ``finger_speed``."""
    g = cfg.grasp
    t_end = traj.t[-1] + cfg.settle_time + 1.0
    pts = [(0.0, opening)]
    for k, (_obj, tc, to) in enumerate(grasps):
        closed = float(np.clip(widths[k] - g.finger_squeeze, g.finger_closed, opening))
        ramp = max((opening - closed) / g.finger_speed, 1e-3)
        pts += [(tc, opening), (tc + ramp, closed)]
        if to is not None:
            pts += [(to, closed), (to + ramp, opening)]
    pts.append((max(t_end, pts[-1][0] + 1e-3), pts[-1][1]))
    t = np.array([p[0] for p in pts])
    v = np.array([p[1] for p in pts])
    keep = np.r_[True, np.diff(t) > 1e-9]  # drop coincident knots (event at t = 0)
    return t[keep], v[keep]
