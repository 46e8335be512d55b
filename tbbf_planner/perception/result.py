"""The registration result: the task objects found in the demonstration image and again in the new image,
and every other object of the new image as an obstacle. Saved as JSON (``format: tbbf.registration``).

Poses are the paper's 2-D configurations on the table: ``x``, ``y`` (m, the centre of the object's
footprint in W), ``yaw`` (rad about W's z, the direction of the footprint's major axis for a box) and
``height`` (m, the top face above the table plane). ``symmetry`` is the turn (rad) that maps the object's
visible shape onto itself: pi for a box seen as a rectangle, 0 for a cylinder (any turn; its yaw means
something only when texture fixed it, ``yaw_from: "sift"``). Compare yaws modulo the symmetry.
"""

from __future__ import annotations

import enum
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tbbf_planner.io import atomic_write_bytes

__all__ = ["RegistrationStatus", "ObjectStatus", "PerceivedPose", "ObjectRegistration", "Obstacle", "Registration",
           "REGISTRATION_FORMAT"]

REGISTRATION_FORMAT = "tbbf.registration"
REGISTRATION_VERSION = 1


class RegistrationStatus(str, enum.Enum):
    """``ok``: every prompted object found once; ``ambiguous``: some object matched two candidates about
    equally (both reported); ``incomplete``: some object not found in one of the images."""

    OK = "ok"
    AMBIGUOUS = "ambiguous"
    INCOMPLETE = "incomplete"


class ObjectStatus(str, enum.Enum):
    OK = "ok"
    AMBIGUOUS = "ambiguous"
    NOT_IN_DEMO = "not_in_demo"
    NOT_FOUND = "not_found"


@dataclass(frozen=True)
class PerceivedPose:
    """x, y (m), yaw (rad), height (m) of an object on the table, and the footprint it was fitted from."""

    x: float
    y: float
    yaw: float
    height: float
    footprint: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"x": self.x, "y": self.y, "yaw": self.yaw, "height": self.height, "footprint": self.footprint}


@dataclass
class ObjectRegistration:
    """One task object.

    Attributes:
        name: the object's name from the segments' labels (``object_<k>`` when unlabelled).
        prompts: the keyframe prompts that selected it (``Prompt.to_dict``).
        status: :class:`ObjectStatus`.
        demo_candidate, candidate: its candidate index in the demonstration and new segmentations.
        demo_pose, new_pose: perceived poses (None when not found).
        shape: "box" or "cylinder" as perceived; symmetry: rad (see the module docstring).
        confidence: 0..1 (1 - second score / best score, scaled down for few inliers).
        method: "sift" (identity from feature inliers) or "shape" (textureless: area, height, sides).
        match: match statistics of the chosen candidate (``Match.to_dict`` plus the cross-checks); for an
            object not found, ``hidden_behind``: the new view's taller objects that could hide it
            (:func:`~tbbf_planner.perception.occlusion.hiding_places`).
        alternatives: the other candidates that passed the area / height filter, with their scores (and
            poses, for an ambiguous match).
    """

    name: str
    prompts: list[dict[str, Any]]
    status: ObjectStatus
    demo_candidate: int | None = None
    candidate: int | None = None
    demo_pose: PerceivedPose | None = None
    new_pose: PerceivedPose | None = None
    shape: str | None = None
    symmetry: float | None = None
    confidence: float = 0.0
    method: str | None = None
    match: dict[str, Any] = field(default_factory=dict)
    alternatives: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status.value, "prompts": self.prompts,
                "demo_candidate": self.demo_candidate, "candidate": self.candidate,
                "demo_pose": None if self.demo_pose is None else self.demo_pose.to_dict(),
                "new_pose": None if self.new_pose is None else self.new_pose.to_dict(),
                "shape": self.shape, "symmetry": self.symmetry, "confidence": self.confidence,
                "method": self.method, "match": self.match, "alternatives": self.alternatives}


@dataclass(frozen=True)
class Obstacle:
    """An object of the new image that no prompt names: its candidate, footprint and height (m).

    ``parts``: where the object is not one prism under its top (a pen holder's low tray and its tall pens,
    a bottle's narrower cap), the prisms that cover it, each ``{"footprint": ..., "height": ...}`` (the
    footprint dicts as ``footprint``'s, in W); empty: the one prism of ``footprint`` and ``height``. The
    footprint and height hold every part (the table's layout and the overlay use them); the planner keeps
    clear of the parts (:meth:`prisms`)."""

    candidate: int
    footprint: dict[str, Any]
    height: float
    parts: tuple[dict[str, Any], ...] = ()

    def prisms(self) -> list[tuple[dict[str, Any], float]]:
        """``(footprint, height)`` of each prism that covers the object: its parts, or its one prism."""
        if self.parts:
            return [(p["footprint"], float(p["height"])) for p in self.parts]
        return [(self.footprint, float(self.height))]

    def to_dict(self) -> dict[str, Any]:
        out = {"candidate": self.candidate, "footprint": self.footprint, "height": self.height}
        if self.parts:
            out["parts"] = [dict(p) for p in self.parts]
        return out


@dataclass
class Registration:
    """The whole result (module docstring). ``status`` is always set; ``notes`` say what went wrong where."""

    status: RegistrationStatus
    objects: list[ObjectRegistration]
    obstacles: list[Obstacle]
    backend: str
    planes: dict[str, Any]
    seconds: float
    notes: list[str] = field(default_factory=list)
    #: the prompt correction (LAP-VC, ``Correction.to_dict`` plus ``prompts_given``); None without a corrector
    correction: dict[str, Any] | None = None
    #: the two segmentations (demonstration, new) the result came from, for the overlay; not saved
    segmentations: tuple[Any, Any] | None = field(default=None, repr=False)

    def object(self, name: str) -> ObjectRegistration:
        for o in self.objects:
            if o.name == name:
                return o
        raise KeyError(name)

    def new_poses(self) -> dict[str, list[float]]:
        """object -> [x, y, yaw] (m, rad) in the new scene, for the objects found (not the ambiguous ones)."""
        return {o.name: [round(o.new_pose.x, 5), round(o.new_pose.y, 5), round(o.new_pose.yaw, 5)]
                for o in self.objects if o.status == ObjectStatus.OK and o.new_pose is not None}

    def to_dict(self) -> dict[str, Any]:
        return {"format": REGISTRATION_FORMAT, "version": REGISTRATION_VERSION, "status": self.status.value,
                "backend": self.backend, "seconds": self.seconds, "planes": self.planes,
                "objects": [o.to_dict() for o in self.objects],
                "obstacles": [o.to_dict() for o in self.obstacles], "notes": self.notes,
                "correction": self.correction}

    def save(self, path: str | Path, *, overwrite: bool = True) -> Path:
        """Write the JSON (non-finite numbers as null)."""
        text = json.dumps(_finite(self.to_dict()), indent=2, allow_nan=False, default=_json_default)
        return atomic_write_bytes(path, text.encode(), overwrite=overwrite)


def _finite(v: Any) -> Any:
    """``v`` with every non-finite float (a pixel behind the camera, the residual of no inliers) as None."""
    import math

    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _json_default(v: Any) -> Any:
    import numpy as np

    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, enum.Enum):
        return v.value
    raise TypeError(f"{type(v).__name__} is not JSON-able")
