"""Resting objects that nothing comes near are held still instead of simulated: :class:`Sleepers`.

An object the plan never acts on (not grasped, not named by a segment) rests on the table where the
scene puts it; simulating it costs as much as the arm (a hydroelastic contact patch with the table,
a dozen SAP constraints, every step). While no other geometry — the robot, a held or moving object —
is within ``SimConfig.sleep_margin`` of it, such an object *sleeps*: a SAP weld built at its scene
pose holds it, and its contacts with the table and the other sleeping objects are filtered out. The
run loop checks every ``log_dt`` (:meth:`Sleepers.update`, one signed-distance query); the first time
anything comes within the margin the object wakes for the rest of the run: the weld is switched off and
its contacts are allowed again, so it is simulated as before from its resting pose, at rest. A woken
object is never put back to sleep, so an object that is touched, knocked or merely approached is
simulated from before the approach on. The margin is several times what the arm moves in one logging
period, so nothing reaches a sleeping object between two checks.

Imported only when a simulation is built (it imports pydrake).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

__all__ = ["Sleeper", "Sleepers"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sleeper:
    """An object that may sleep: its name, the weld constraint holding it at its scene pose, and its
    collision geometries."""

    obj: str
    constraint: object
    geometries: tuple


class Sleepers:
    """The sleeping objects of one run (module docstring); ``woken`` maps each woken object to the
    simulated time (s) it woke at."""

    def __init__(self, plant, scene_graph, sleepers: tuple[Sleeper, ...], table: tuple, margin: float) -> None:
        self.plant, self.scene_graph, self.margin = plant, scene_graph, float(margin)
        self.asleep = {s.obj: s for s in sleepers}
        self.table = tuple(table)
        self.woken: dict[str, float] = {}
        self._owner = {g: s.obj for s in sleepers for g in s.geometries}

    def start(self, root_context) -> None:
        """Put every sleeper to sleep: weld on, its contacts with the table and the other sleepers off."""
        if not self.asleep:
            return
        pc = self.plant.GetMyMutableContextFromRoot(root_context)
        for s in self.asleep.values():
            self.plant.SetConstraintActiveStatus(pc, s.constraint, True)
        sg = self.scene_graph.GetMyMutableContextFromRoot(root_context)
        mine = GeometrySet([g for s in self.asleep.values() for g in s.geometries])
        decl = CollisionFilterDeclaration().ExcludeWithin(mine).ExcludeBetween(mine, GeometrySet(list(self.table)))
        self.scene_graph.collision_filter_manager(sg).Apply(decl)

    def update(self, root_context) -> list[str]:
        """Wake every sleeper that some unfiltered geometry is within the margin of; returns their names."""
        if not self.asleep:
            return []
        sg = self.scene_graph.GetMyContextFromRoot(root_context)
        query = self.scene_graph.get_query_output_port().Eval(sg)
        near = set()
        try:
            pairs = query.ComputeSignedDistancePairwiseClosestPoints(self.margin)
        except RuntimeError as exc:  # a shape pair without signed distance: simulate everything from now on
            log.warning("distance query failed (%s): every sleeping object wakes", exc)
            pairs, near = [], set(self.asleep)
        for pair in pairs:
            for g in (pair.id_A, pair.id_B):
                name = self._owner.get(g)
                if name is not None and name in self.asleep:
                    near.add(name)
        for name in sorted(near):
            self._wake(root_context, name)
        return sorted(near)

    def _wake(self, root_context, name: str) -> None:
        s = self.asleep.pop(name)
        pc = self.plant.GetMyMutableContextFromRoot(root_context)
        self.plant.SetConstraintActiveStatus(pc, s.constraint, False)
        sg = self.scene_graph.GetMyMutableContextFromRoot(root_context)
        others = GeometrySet(list(self.table) + [g for o in self.asleep.values() for g in o.geometries])
        # only the pairs start() excluded are allowed again: with the table and the still sleeping objects
        # (pairs with the objects woken before were allowed when those woke)
        decl = CollisionFilterDeclaration().AllowBetween(GeometrySet(list(s.geometries)), others)
        self.scene_graph.collision_filter_manager(sg).Apply(decl)
        t = float(root_context.get_time())
        self.woken[name] = t
        log.debug("%r woke at %.3f s", name, t)
