"""The contacts of one simulated instant, from the plant's ``ContactResults``.

A contact is a pair of bodies and the force on the second one: point pairs give ``contact_force()`` (on
body B), hydroelastic surfaces ``F_Ac_W`` (on the body of geometry M, so the force on the other is its
negative). The robot's side of a pair is a robot body or the held object; the environment is everything
else (the table, i.e. the world body, and the other objects). Only numpy is imported here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BodyLabels", "contact_pairs", "env_force_on_robot", "log_contacts"]


@dataclass(frozen=True)
class BodyLabels:
    """Names of the plant's bodies, by ``BodyIndex``.

    Attributes:
        robot: the robot's bodies -> body name.
        object_of: the objects' bodies -> object name.
        body_of_geometry: every collision ``GeometryId`` of the world, the robot and the objects -> the
            ``BodyIndex`` of its body.
    """

    robot: dict
    object_of: dict
    body_of_geometry: dict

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


def env_force_on_robot(results, labels: BodyLabels, held: str) -> np.ndarray:
    """Net contact force (N, in W) of the environment on the robot and the held object ``held``."""
    f_env = np.zeros(3)
    for a, b, f_B in contact_pairs(results, labels):
        a_side, b_side = labels.on_robot_side(a, held), labels.on_robot_side(b, held)
        if a_side != b_side:
            f_env += -f_B if a_side else f_B
    return f_env


def log_contacts(results, labels: BodyLabels, held: str, i: int, env: np.ndarray, touches: dict,
                 touch_body: dict) -> None:
    """Log the contacts of sample ``i`` (see :class:`~tbbf_planner.sim.report.SimLog`): ``env[i]`` the
    magnitude of the environment's net force on the robot side, and per object touched by the robot
    side the largest pair force ``touches[name][i]`` and the robot body (or held object) in that pair
    ``touch_body[name][i]``. Pairs within one side (a grasp, or two objects) are not contacts of the
    robot."""
    f_env = np.zeros(3)
    for a, b, f_B in contact_pairs(results, labels):
        a_side, b_side = labels.on_robot_side(a, held), labels.on_robot_side(b, held)
        if a_side == b_side:
            continue
        if a_side:
            f_on_robot, other, mine = -f_B, b, a
        else:
            f_on_robot, other, mine = f_B, a, b
        f_env += f_on_robot
        name = labels.object_of.get(other)
        if name is not None:
            mag = float(np.linalg.norm(f_B))
            if mag >= touches[name][i]:
                touches[name][i] = mag
                touch_body[name][i] = labels.robot.get(mine, labels.object_of.get(mine, "?"))
    env[i] = float(np.linalg.norm(f_env))
