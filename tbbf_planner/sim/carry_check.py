"""The planned motion against the simulation's own collision geometry, kinematically: :func:`carry_contacts`.

The simulation judges a plan with the Panda's collision geometry (the URDF's cylinders and spheres) and the
scene's objects, a held object welded to the hand at its planned ``X_HO``. A robot-side contact that the
plan does not intend makes the arm fight the contact: the inverse dynamics tracks a motion the geometry
forbids, and the run fails with a tracking error and joint torques several times the limits, while the
contact itself appears in no criterion (the robot meeting the object a segment acts on, or the held object
meeting the robot, are not contacts with an untouchable object). :func:`carry_contacts` finds those contacts
without running the dynamics: it poses the robot at the trajectory's samples, each held object at
``X_WH(t) X_HO`` and the other objects where the plan has them, and asks the diagram's ``SceneGraph`` for the
penetrating pairs (its collision filters apply, so adjacent links and the robot's base on the table are
not pairs).

Intended contacts are not reported:

* the held object against the hand and the fingers (the grasp itself);
* in a Grasp or Release segment, the robot and the held object against the segment's object;
* in a Use segment, the held object against the segment's object (the tool works on it);
* in a transport, the held object against the object the transport leaves from or goes to (it still
  touches, or already touches, a surface at the transport's ends), and against the table within
  ``end_window`` s of the transport's ends (it is lifted off the table, or set down on it);
* in a Grasp, Use or Release segment, the held object against the table (it is picked from, worked on or
  put down on it).

Everything else — an arm link or the hand against any object or the table, the held object against an arm
link, another object or the table in mid-transport — is a :class:`CarryContact`.

Imported only where a check runs (it builds the simulation's diagram with pydrake).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbbf_planner.sim.config import SimConfig

__all__ = ["CarryContact", "carry_contacts"]

#: Therblig codes of the segments whose object the robot may touch.
_GRASPING = ("G", "RL")
#: Therblig codes of the transports.
_TRANSPORT = ("TE", "TL")
#: Robot bodies that hold a grasped object (its contacts with them are the grasp).
_GRIP_BODIES = ("panda_hand", "panda_leftfinger", "panda_rightfinger")


@dataclass(frozen=True)
class CarryContact:
    """A robot-side penetration the plan does not intend, at one sample.

    Attributes:
        t: s, the sample's time. segment: its segment index; therblig: that segment's code.
        mine: the robot body, or the held object, in the pair. other: the body it penetrates (an object,
            "table", or a robot link). depth: m, the penetration depth.
    """

    t: float
    segment: int
    therblig: str
    mine: str
    other: str
    depth: float

    def to_dict(self) -> dict:
        return {"t": self.t, "segment": self.segment, "therblig": self.therblig, "mine": self.mine,
                "other": self.other, "depth": self.depth}


def _held_intervals(traj, scene):
    """Per grasp ``(object, t_close, t_open or inf, X_HO)`` and the object poses the plan has after each
    release (``(object, t_open, X_WO)``)."""
    from tbbf_planner.sim.planned import hand_poses, pair_events, planned_object_poses

    grasps = pair_events(traj, list(scene.object_names))
    _, X_HOs = planned_object_poses(scene, traj)
    held, placed = [], []
    for (obj, tc, to), X_HO in zip(grasps, X_HOs):
        held.append((obj, float(tc), float("inf") if to is None else float(to), np.asarray(X_HO)))
        if to is not None:
            X_WH = hand_poses(np.atleast_2d(traj.at(float(to))[0]))[0]
            placed.append((obj, float(to), X_WH @ np.asarray(X_HO)))
    return grasps, X_HOs, held, placed


def _segment_table(traj) -> list[tuple[str, str | None, float, float, str | None]]:
    """Per segment ``(code, object, t_start, t_stop, object of the previous segment)``."""
    out, prev = [], None
    tt = traj.t
    for s in traj.segments:
        a = float(tt[min(s.start, tt.size - 1)])
        b = float(tt[s.stop]) if s.stop < tt.size else float(tt[-1]) + 1e-9
        out.append((s.therblig.code, s.obj, a, b, prev))
        prev = s.obj
    return out


def _intended(code: str, seg_obj, prev_obj, mine: str, other: str, held: str, at_end: bool) -> bool:
    """Whether the pair (``mine`` on the robot side, ``other``) is a contact the segment intends
    (``at_end``: the sample lies within the end window of the segment's ends)."""
    if held and {mine, other} & {held} and {mine, other} & set(_GRIP_BODIES):
        return True  # the grasp
    if code in _GRASPING and other == seg_obj:
        return True
    if mine != held:
        return False
    if code in (*_GRASPING, "U"):
        return other in (seg_obj, "table")
    return code in _TRANSPORT and (other in (seg_obj, prev_obj) or (other == "table" and at_end))


def carry_contacts(scene, traj, *, rate_hz: float = 50.0, min_depth: float = 2e-4, end_window: float = 0.2,
                   limits=None, config: SimConfig | None = None) -> list[CarryContact]:
    """The robot-side penetrations of ``traj`` in ``scene`` that the plan does not intend (module
    docstring), sampled at ``rate_hz``; pairs shallower than ``min_depth`` m are left out (resting
    contact at the solver's tolerance); ``end_window`` s, see the module docstring. ``limits`` and
    ``config`` build the diagram as :func:`~tbbf_planner.sim.simulate.simulate` does. Returns the contacts
    in time order (empty: the geometry agrees with the plan)."""
    from pydrake.math import RigidTransform

    from tbbf_planner.sim.diagram import build_diagram

    cfg = config if config is not None else SimConfig()
    grasps, X_HOs, held, placed = _held_intervals(traj, scene)
    sim = build_diagram(scene, traj, cfg, grasps, X_HOs, limits=limits)
    plant, sg = sim.plant, sim.scene_graph
    ctx = sim.diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(ctx)
    sgc = sg.GetMyContextFromRoot(ctx)
    names = {**sim.labels.robot, **sim.labels.object_of}
    robot = set(sim.labels.robot)
    body_of = sim.labels.body_of_geometry
    world = plant.world_body().index()
    segs = _segment_table(traj)
    t_s = np.arange(float(traj.t[0]), float(traj.t[-1]), 1.0 / rate_hz)
    q_s = np.atleast_2d(traj.at(t_s)[0])
    out: list[CarryContact] = []
    seg_k = 0
    for t, q in zip(t_s, q_s):
        while seg_k + 1 < len(segs) and t >= segs[seg_k][3]:
            seg_k += 1
        code, seg_obj, t_a, t_b, prev_obj = segs[seg_k]
        at_end = t - t_a <= end_window or t_b - t <= end_window
        sim.panda.set_positions(pc, q)
        X_WH = plant.EvalBodyPoseInWorld(pc, sim.hand).GetAsMatrix4()
        holding = ""
        for o in scene.objects:  # where the plan has each object at t
            X = np.asarray(o.X_WO)
            for obj, t_open, X_WO in placed:
                if obj == o.name and t >= t_open:
                    X = X_WO
            for obj, tc, to, X_HO in held:
                if obj == o.name and tc <= t < to:
                    X, holding = X_WH @ X_HO, obj
            plant.SetFreeBodyPose(pc, sim.bodies[o.name], RigidTransform(X))
        robot_side = robot | ({sim.bodies[holding].index()} if holding else set())
        query = sg.get_query_output_port().Eval(sgc)
        for pen in query.ComputePointPairPenetration():
            if pen.depth < min_depth:
                continue
            a, b = body_of.get(pen.id_A), body_of.get(pen.id_B)
            if a in robot and b in robot:
                continue  # two robot links: the plant filters the self-collisions it does not simulate
            if a not in robot_side:
                a, b = b, a
            if a not in robot_side:
                continue  # two objects, or an object on the table
            mine, other = names.get(a, "?"), ("table" if b == world else names.get(b, "?"))
            if _intended(code, seg_obj, prev_obj, mine, other, holding, at_end):
                continue
            out.append(CarryContact(float(t), seg_k, code, mine, other, float(pen.depth)))
    return out
