"""The contacts of one simulated instant, from the plant's ``ContactResults``.

A contact is a pair of bodies and the force on the second one: point pairs give ``contact_force()`` (on
body B), hydroelastic surfaces ``F_Ac_W`` (on the body of geometry M, so the force on the other is its
negative). The robot's side of a pair is a robot body or the held object; the environment is everything
else (the table, i.e. the world body, and the other objects). Only numpy is imported here.

The run loop logs the robot side's contacts every ``SimConfig.log_dt`` and the force loop measures them
every period, so :func:`robot_side_pairs` reads only what they need: a hydroelastic surface is read only
when one of its geometries can be on the robot's side (the robot's own geometry meets objects as point
contact unless :attr:`BodyLabels.robot_hydroelastic`; a held object's surfaces are found by geometry), and
a pair's force only when it joins the two sides.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["BodyLabels", "contact_pairs", "robot_side_pairs", "env_force_on_robot", "log_contacts"]


@dataclass(frozen=True)
class BodyLabels:
    """Names of the plant's bodies, by ``BodyIndex``.

    Attributes:
        robot: the robot's bodies -> body name.
        object_of: the objects' bodies -> object name.
        body_of_geometry: every collision ``GeometryId`` of the world, the robot and the objects -> the
            ``BodyIndex`` of its body.
        geometries_of_object: object name -> the ``GeometryId`` set of its collision geometries (empty:
            unknown, every hydroelastic surface is then read).
        robot_hydroelastic: whether a robot geometry has hydroelastic properties (then every
            hydroelastic surface is read, held object or not).
    """

    robot: dict
    object_of: dict
    body_of_geometry: dict
    geometries_of_object: dict = field(default_factory=dict)
    robot_hydroelastic: bool = True

    def on_robot_side(self, body, held: str) -> bool:
        """Whether ``body`` is a robot body or the held object ``held`` ("" for none)."""
        return body in self.robot or bool(held and self.object_of.get(body) == held)


def contact_pairs(results, labels: BodyLabels) -> list[tuple[object, object, np.ndarray]]:
    """``(body A, body B, force on B (N, in W))`` per point pair and hydroelastic surface of ``results``."""
    pairs = []
    for c in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(c)
        pairs.append((info.bodyA_index(), info.bodyB_index(), np.asarray(info.contact_force())))
    for c in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(c)
        surf = info.contact_surface()
        pairs.append((labels.body_of_geometry.get(surf.id_M()), labels.body_of_geometry.get(surf.id_N()),
                      -np.asarray(info.F_Ac_W().translational())))
    return pairs


def robot_side_pairs(results, labels: BodyLabels, held: str) -> list[tuple[object, object, np.ndarray]]:
    """``(robot-side body, other body, force on the robot side (N, in W))`` per pair of ``results`` that
    joins the robot's side (a robot body or the held object ``held``) and the environment: the pairs of
    :func:`contact_pairs` whose two bodies lie on different sides, read without the others' forces."""
    out = []
    robot, object_of = labels.robot, labels.object_of

    def side(body) -> bool:
        return body in robot or bool(held and object_of.get(body) == held)

    for c in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(c)
        a, b = info.bodyA_index(), info.bodyB_index()
        sa, sb = side(a), side(b)
        if sa != sb:
            f_B = np.asarray(info.contact_force())
            out.append((a, b, -f_B) if sa else (b, a, f_B))
    n_hydro = results.num_hydroelastic_contacts()
    if not n_hydro or not (held or labels.robot_hydroelastic):
        return out  # no geometry of the robot's side can be in a hydroelastic contact
    mine = labels.geometries_of_object.get(held) if held and not labels.robot_hydroelastic else None
    for c in range(n_hydro):
        info = results.hydroelastic_contact_info(c)
        surf = info.contact_surface()
        gM, gN = surf.id_M(), surf.id_N()
        if mine and gM not in mine and gN not in mine:
            continue
        a, b = labels.body_of_geometry.get(gM), labels.body_of_geometry.get(gN)
        sa, sb = side(a), side(b)
        if sa != sb:
            f_B = -np.asarray(info.F_Ac_W().translational())
            out.append((a, b, -f_B) if sa else (b, a, f_B))
    return out


def env_force_on_robot(results, labels: BodyLabels, held: str) -> np.ndarray:
    """Net contact force (N, in W) of the environment on the robot and the held object ``held``."""
    f_env = np.zeros(3)
    for _mine, _other, f in robot_side_pairs(results, labels, held):
        f_env += f
    return f_env


def log_contacts(results, labels: BodyLabels, held: str, i: int, env: np.ndarray, touches: dict,
                 touch_body: dict) -> None:
    """Log the contacts of sample ``i`` (see :class:`~tbbf_planner.sim.report.SimLog`): ``env[i]`` the
    magnitude of the environment's net force on the robot side, and per object touched by the robot
    side the largest pair force ``touches[name][i]`` and the robot body (or held object) in that pair
    ``touch_body[name][i]``. Pairs within one side (a grasp, or two objects) are not contacts of the
    robot."""
    f_env = np.zeros(3)
    for mine, other, f_on_robot in robot_side_pairs(results, labels, held):
        f_env += f_on_robot
        name = labels.object_of.get(other)
        if name is not None:
            mag = float(np.linalg.norm(f_on_robot))
            if mag >= touches[name][i]:
                touches[name][i] = mag
                touch_body[name][i] = labels.robot.get(mine, labels.object_of.get(mine, "?"))
    env[i] = float(np.linalg.norm(f_env))
