"""The record that travels with a stage's output: everything the next stage needs, and nothing live.

A joint path (``tbbf solve``) and a timed trajectory (``tbbf retime``) carry a :class:`Handoff` in their
metadata (``meta["handoff"]``). It names the problem file the plan was made for (with its SHA-256, so a
changed file is noticed), the robot's limits file, the task whose success criteria judge the result, and
it carries the new scene, the payload masses, the held object of every segment and the clearance the
retiming keeps to. A later stage rebuilds from it — the limits, the transfer's clearance families
(:class:`~tbbf_planner.transfer.evaluator.PlanEvaluator` from problem + path), the criteria — so running
the stages one by one from the command line gives the same bits as ``tbbf solve``.

This module is light: it imports only the standard library, numpy and the package's bottom layer.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from tbbf_planner.errors import ValidationError

__all__ = ["HANDOFF_FORMAT", "HANDOFF_VERSION", "Handoff", "file_sha256"]

HANDOFF_FORMAT = "tbbf-handoff"
#: version of the record; a reader refuses another version with a named error
HANDOFF_VERSION = 1

#: what the clearance the transfer and the retiming keep is measured against
OBSTACLE_MODEL = ("the transfer's clearance families: covering spheres of the arm, hand and held object "
                  "against each object's box/cylinder and the table top (transfer.constraints)")


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class Handoff:
    """What the stages after the transfer need, saved in each artefact's metadata.

    Attributes:
        problem: absolute path of the problem file the plan was made for (None: built in code; then the
            clearance families cannot be rebuilt from the files alone).
        problem_sha256: SHA-256 of that file when the plan was made.
        limits_file: absolute path of the robot's limits file (None: the datasheet,
            ``models/panda/limits.yaml``); every stage checks against these limits.
        task: the task name whose success criteria the simulation checks (None: the default criteria).
        scene: the new scene (:meth:`tbbf_planner.scene.Scene.to_dict`) the plan was made for and the
            simulation runs in.
        payload_masses: kg per object, for the torque limits while an object is held.
        held: per segment of the path, the object held during it (None: the hand is empty).
        clearance: m, the clearance the transfer keeps between the arm (and a held object) and the
            objects and table.
        retime_clearance: m, the clearance a retimed trajectory must keep between knots (half of
            ``clearance``: the transfer's own criterion between knots).
        obstacle_model: what the clearance is measured against, in words.
        effects: what the demonstration did to its objects, in their frames
            (:func:`tbbf_planner.sim.effects.demo_effects`): the task-effect criteria the simulation judges
            the run by. None: no demonstrated effects (the weaker criteria of force bands and planned poses).
        true_scene: the scene as it truly is, where the plan was made for a perceived ``scene`` and the
            truth is known (a generated new-scene image carries it): the simulation runs in it and every
            success criterion is built from it. None: the simulation runs in ``scene``.
        perceived: ``scene`` is the registered (perceived) one, not a given layout.
    """

    problem: str | None
    problem_sha256: str | None
    limits_file: str | None
    task: str | None
    scene: dict[str, Any]
    payload_masses: dict[str, float]
    held: tuple[str | None, ...]
    clearance: float
    retime_clearance: float
    obstacle_model: str = OBSTACLE_MODEL
    effects: dict[str, Any] | None = None
    true_scene: dict[str, Any] | None = None
    perceived: bool = False
    version: int = field(default=HANDOFF_VERSION)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["held"] = list(self.held)
        return {"format": HANDOFF_FORMAT, **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, file: str | Path | None = None) -> Handoff:
        """The record saved by :meth:`to_dict`; a missing or other-version record is a named error."""
        if not isinstance(d, Mapping) or d.get("format") != HANDOFF_FORMAT:
            raise ValidationError("no stage hand-off record", file=file, field="meta.handoff",
                                  expected="an artefact written by tbbf solve or tbbf retime")
        if d.get("version") != HANDOFF_VERSION:
            raise ValidationError(f"hand-off record version {d.get('version')!r}", file=file,
                                  field="meta.handoff.version", expected=f"version {HANDOFF_VERSION}")
        try:
            return cls(problem=d["problem"], problem_sha256=d["problem_sha256"], limits_file=d["limits_file"],
                       task=d["task"], scene=dict(d["scene"]),
                       payload_masses={str(k): float(v) for k, v in d["payload_masses"].items()},
                       held=tuple(d["held"]), clearance=float(d["clearance"]),
                       retime_clearance=float(d["retime_clearance"]),
                       obstacle_model=str(d.get("obstacle_model", OBSTACLE_MODEL)),
                       effects=None if d.get("effects") is None else dict(d["effects"]),
                       true_scene=None if d.get("true_scene") is None else dict(d["true_scene"]),
                       perceived=bool(d.get("perceived", False)), version=int(d["version"]))
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ValidationError(f"malformed hand-off record ({exc})", file=file, field="meta.handoff",
                                  expected="the record tbbf solve writes") from None

    @classmethod
    def of(cls, artefact: Any, *, file: str | Path | None = None) -> Handoff:
        """The record in a :class:`~tbbf_planner.trajectory.JointPath`'s or
        :class:`~tbbf_planner.trajectory.TimedTrajectory`'s ``meta``."""
        return cls.from_dict(artefact.meta.get("handoff"), file=file)

    def check_problem_file(self) -> Path:
        """The problem file, checked to be the one the plan was made for.

        Raises:
            ValidationError: the record names no problem file, the file is gone, or it changed since.
        """
        if self.problem is None:
            raise ValidationError("the plan was built in code and names no problem file", field="meta.handoff.problem",
                                  expected="a plan solved from a problem file (or run the stages from the library "
                                           "with the problem)")
        p = Path(self.problem)
        if not p.is_file():
            raise ValidationError("the problem file the plan was made for is gone", file=p,
                                  field="meta.handoff.problem", expected="the problem file, unchanged")
        if self.problem_sha256 is not None and file_sha256(p) != self.problem_sha256:
            raise ValidationError("the problem file changed since the plan was made", file=p,
                                  field="meta.handoff.problem_sha256",
                                  expected="the file as it was when solved (solve again)")
        return p

    def panda_limits(self):
        """The robot's limits (:class:`tbbf_planner.robot.PandaLimits`) from :attr:`limits_file`."""
        from tbbf_planner.robot import PandaLimits

        return PandaLimits.load(self.limits_file)

    def new_scene(self):
        """The new :class:`tbbf_planner.scene.Scene` the plan was made for."""
        from tbbf_planner.scene import Scene

        return Scene.from_dict(self.scene)

    def judge_scene(self):
        """``(scene, judged_in)``: the scene the simulation runs in and the criteria are built from —
        :attr:`true_scene` (``"true"``) where known, else the planned scene: ``"perceived"`` when that was
        registered from an image (the weaker judge: no truth to check the perception against), ``"given"``
        when the problem gave the layout itself."""
        from tbbf_planner.scene import Scene

        if self.true_scene is not None:
            return Scene.from_dict(self.true_scene), "true"
        return Scene.from_dict(self.scene), "perceived" if self.perceived else "given"
