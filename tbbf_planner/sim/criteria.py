"""Task success criteria checked on a simulated run (data only; evaluated in :mod:`.report`).

A :class:`SuccessCriteria` is written down per task/problem and saved as JSON next to it:

* :class:`TargetPose` — a moved object must end at ``X_WO`` within ``position_tol`` m and
  ``angle_tol_deg``.
* :class:`UseBand` — during a Use interval ``[t_start, t_stop)`` s the contact force between the hand (or
  the object it holds) and the environment stays in ``[force_lo, force_hi]`` N for at least
  ``min_fraction`` of the interval's samples (of those where the plan presses, where the band names
  them, ``pressed``, with the share it may leave out bounded by ``max_skip``); optionally the TCP follows
  an object-relative path ``p_OE(t)`` within ``path_tol`` m.
* :class:`UseEffect` — what a Use must do to the object it acts on, compared with what the demonstration
  did (:mod:`.effects`): a press's spot, a stroke's covered area, a tilt over an opening, a dip.
* :class:`PlacedPose` — a released object must end at the demonstration's final pose relative to its
  support (not to where the plan's grasp carries it).
* ``untouchable`` — objects neither the robot nor a held object may touch (distractors and objects the
  task does not involve).
* ``max_tracking_error`` rad and ``torque_ratio_max`` (of the Panda's ``tau_max``).

Every class round-trips through ``to_dict``/``from_dict``; inputs are validated with errors that name the
field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tbbf_planner.errors import ValidationError

__all__ = ["TargetPose", "UseBand", "UseEffect", "PlacedPose", "SuccessCriteria", "CRITERIA_FORMAT", "EFFECT_KINDS"]

CRITERIA_FORMAT = "tbbf.success_criteria"


def _pose(X: Any, fld: str) -> np.ndarray:
    arr = np.array(X, dtype=float)
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise ValidationError(f"shape {arr.shape}", field=fld, expected="a finite 4x4 pose")
    R = arr[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValidationError("rotation block is not a rotation", field=fld, expected="orthonormal, det +1")
    arr.setflags(write=False)
    return arr


def _positive(v: Any, fld: str, *, allow_zero: bool = False) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValidationError(f"{v!r} is not a number", field=fld, expected="a number") from None
    if not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ValidationError(f"{fld} = {v!r}", field=fld, expected=">= 0" if allow_zero else "> 0")
    return x


@dataclass(frozen=True, eq=False)
class TargetPose:
    """Where a moved object must end.

    Attributes:
        obj: object name in the scene.
        X_WO: ``(4, 4)`` target pose of the object frame O in W.
        position_tol: m; angle_tol_deg: degrees (of the relative rotation's angle).
    """

    obj: str
    X_WO: np.ndarray
    position_tol: float = 0.01
    angle_tol_deg: float = 5.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "X_WO", _pose(self.X_WO, f"targets[{self.obj}].X_WO"))
        object.__setattr__(self, "position_tol", _positive(self.position_tol, "position_tol"))
        object.__setattr__(self, "angle_tol_deg", _positive(self.angle_tol_deg, "angle_tol_deg"))

    def to_dict(self) -> dict:
        return {"object": self.obj, "X_WO": np.asarray(self.X_WO).tolist(), "position_tol": self.position_tol,
                "angle_tol_deg": self.angle_tol_deg}

    @classmethod
    def from_dict(cls, d: Mapping) -> TargetPose:
        return cls(str(d["object"]), d["X_WO"], d.get("position_tol", 0.01), d.get("angle_tol_deg", 5.0))


@dataclass(frozen=True, eq=False)
class UseBand:
    """A Use interval's contact-force band and optional object-relative tool path.

    Attributes:
        t_start, t_stop: s, the interval on the trajectory's clock.
        force_lo, force_hi: N, band of the magnitude of the net contact force between the hand (with
            what it holds) and the environment.
        min_fraction: fraction of the interval's logged samples that must lie in the band.
        obj: the object the Use acts on (its frame O is the path's frame); None if no path is checked.
        segment: index of the trajectory segment, for the per-therblig report (optional).
        path_t: ``(K,)`` s and path_p_OE: ``(K, 3)`` m, the TCP's reference position in O (optional).
        path_tol: m, the largest allowed distance of the TCP from the reference path.
        peak: check the interval's peak force instead of the fraction of samples: it must lie in
            ``[force_lo, force_hi]`` (a press must reach the band, and not exceed it; a press that never
            touches fails). ``min_fraction`` is then unused.
        on_object: check the contact force between the robot side and ``obj`` (``SimLog.touches``)
            instead of the net force of the whole environment: a tool pressing the table beside its
            object has 0 N on the object.
        pressed: ``((t_a, t_b), ...)`` s, the half-open spans of the interval in which the PLAN presses
            (its planned contact force at or above ``force_lo``); None: every sample is judged. With
            spans, of the ``N`` logged samples of the interval the ``N_p`` inside a span are judged, and
            at most ``max_skip`` of the ``N`` may be left out: the fraction in band is (judged samples
            in band) / ``max(N_p, ceil((1 - max_skip) N))``, so every sample the plan leaves out beyond
            ``max_skip`` counts as out of band (a plan that plans no contact where it should press is
            not exempt from its band). Not used with ``peak``.
        max_skip: in [0, 1], the largest share of the interval's samples the ``pressed`` spans may
            leave out (:func:`~tbbf_planner.sim.task_criteria.criteria_for_task`: the demonstration's
            own share of not pressing in that Use).
        stroke_edge: in [0, 0.5), the share of a ``pressed`` span left out of the judged samples at each
            of its ends that lies inside the interval: a stroke's touch-down and lift-off, where the
            force rises and falls (a brush lifted on its return strokes). Such samples count as pressed
            for ``max_skip`` but are not judged.
    """

    t_start: float
    t_stop: float
    force_lo: float
    force_hi: float
    min_fraction: float = 0.9
    obj: str | None = None
    segment: int | None = None
    path_t: np.ndarray | None = None
    path_p_OE: np.ndarray | None = None
    path_tol: float = 0.01
    peak: bool = False
    on_object: bool = False
    pressed: tuple[tuple[float, float], ...] | None = None
    max_skip: float = 0.0
    stroke_edge: float = 0.0

    def __post_init__(self) -> None:
        if self.on_object and self.obj is None:
            raise ValidationError("a force on the object needs the object", field="use_bands.obj")
        if not (math.isfinite(self.t_start) and math.isfinite(self.t_stop) and self.t_stop > self.t_start):
            raise ValidationError(f"[{self.t_start}, {self.t_stop})", field="use_bands.t_start/t_stop",
                                  expected="finite t_start < t_stop in s")
        lo = _positive(self.force_lo, "use_bands.force_lo", allow_zero=True)
        hi = _positive(self.force_hi, "use_bands.force_hi")
        if hi < lo:
            raise ValidationError(f"band [{lo}, {hi}] N", field="use_bands.force_hi", expected="force_hi >= force_lo")
        if not 0.0 < float(self.min_fraction) <= 1.0:
            raise ValidationError(f"{self.min_fraction}", field="use_bands.min_fraction", expected="in (0, 1]")
        if (self.path_t is None) != (self.path_p_OE is None):
            raise ValidationError("path_t and path_p_OE go together", field="use_bands.path_p_OE")
        if self.path_t is not None:
            pt = np.asarray(self.path_t, dtype=float)
            pp = np.asarray(self.path_p_OE, dtype=float)
            if pt.ndim != 1 or pp.shape != (pt.size, 3) or pt.size < 2:
                raise ValidationError(f"shapes {pt.shape}, {pp.shape}", field="use_bands.path_p_OE",
                                      expected="path_t (K,) and path_p_OE (K, 3), K >= 2")
            if self.obj is None:
                raise ValidationError("a tool path needs the object it is relative to", field="use_bands.obj")
            object.__setattr__(self, "path_t", pt)
            object.__setattr__(self, "path_p_OE", pp)
        object.__setattr__(self, "force_lo", lo)
        object.__setattr__(self, "force_hi", hi)
        object.__setattr__(self, "path_tol", _positive(self.path_tol, "use_bands.path_tol"))
        if not 0.0 <= float(self.max_skip) <= 1.0:
            raise ValidationError(f"{self.max_skip}", field="use_bands.max_skip", expected="in [0, 1]")
        object.__setattr__(self, "max_skip", float(self.max_skip))
        if not 0.0 <= float(self.stroke_edge) < 0.5:
            raise ValidationError(f"{self.stroke_edge}", field="use_bands.stroke_edge", expected="in [0, 0.5)")
        object.__setattr__(self, "stroke_edge", float(self.stroke_edge))
        if self.pressed is not None:
            spans = []
            for sp in self.pressed:
                try:
                    ta, tb = (float(v) for v in sp)
                except (TypeError, ValueError):
                    raise ValidationError(f"{sp!r}", field="use_bands.pressed",
                                          expected="(t_a, t_b) pairs of numbers in s") from None
                if not (math.isfinite(ta) and math.isfinite(tb) and tb > ta):
                    raise ValidationError(f"span [{ta}, {tb})", field="use_bands.pressed",
                                          expected="finite t_a < t_b in s")
                spans.append((ta, tb))
            object.__setattr__(self, "pressed", tuple(spans))

    def pressed_mask(self, t: np.ndarray, *, judged: bool = False) -> np.ndarray:
        """``(K,)`` bool, which times ``t`` (s) lie in a ``pressed`` span (all of them without spans); with
        ``judged`` only in a span's judged part (without its ends inside the interval, ``stroke_edge``)."""
        t = np.asarray(t, dtype=float)
        if self.pressed is None:
            return np.ones(t.shape, dtype=bool)
        m = np.zeros(t.shape, dtype=bool)
        eps = 1e-9
        for ta, tb in self.pressed:
            cut = self.stroke_edge * (tb - ta) if judged else 0.0
            a = ta + (cut if ta > self.t_start + eps else 0.0)
            b = tb - (cut if tb < self.t_stop - eps else 0.0)
            m |= (t >= a) & (t < b)
        return m

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"t_start": self.t_start, "t_stop": self.t_stop, "force_lo": self.force_lo,
                             "force_hi": self.force_hi, "min_fraction": self.min_fraction, "object": self.obj,
                             "segment": self.segment, "path_tol": self.path_tol, "peak": bool(self.peak),
                             "on_object": bool(self.on_object), "max_skip": self.max_skip,
                             "stroke_edge": self.stroke_edge,
                             "pressed": None if self.pressed is None else [list(sp) for sp in self.pressed]}
        if self.path_t is not None:
            d["path_t"] = np.asarray(self.path_t).tolist()
            d["path_p_OE"] = np.asarray(self.path_p_OE).tolist()
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> UseBand:
        return cls(float(d["t_start"]), float(d["t_stop"]), float(d["force_lo"]), float(d["force_hi"]),
                   float(d.get("min_fraction", 0.9)), d.get("object"), d.get("segment"),
                   None if d.get("path_t") is None else np.asarray(d["path_t"], dtype=float),
                   None if d.get("path_p_OE") is None else np.asarray(d["path_p_OE"], dtype=float),
                   float(d.get("path_tol", 0.01)), bool(d.get("peak", False)), bool(d.get("on_object", False)),
                   None if d.get("pressed") is None else tuple(tuple(sp) for sp in d["pressed"]),
                   float(d.get("max_skip", 0.0)), float(d.get("stroke_edge", 0.0)))


EFFECT_KINDS = ("press", "cover", "tilt", "dip")


def _points(P: Any, fld: str) -> np.ndarray:
    arr = np.array(P, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
        raise ValidationError(f"shape {arr.shape}", field=fld, expected="finite (N, 3) hull points in m")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class UseEffect:
    """What a Use interval ``[t_start, t_stop)`` s must do to ``obj`` with the held ``tool``, against the
    demonstration's effect ``demo`` (one entry of ``demo_effects(...)["uses"]``, in O's frame).

    Attributes:
        kind: ``press`` (the press's spot within ``spot_tol`` of the demonstrated one), ``cover`` (at least
            ``min_cover`` of the demonstrated raster covered in contact), ``tilt`` (the tool tilts to the
            demonstrated angle less ``tilt_tol_deg``, its pour point over ``obj``'s opening and within
            ``spot_tol`` of the demonstrated one) or ``dip`` (the tool touches ``obj``'s top; at the
            strongest contact, the demonstration's scoop point ``demo["point_T"]``, fixed in the tool's
            frame, inside the opening and within ``spot_tol`` of where the demonstration had it; no robot
            body but the tool touches ``obj`` with ``contact_min`` or more).
        tool_points, target_points: ``(N, 3)`` hull points of the tool and of ``obj`` in their frames.
        opening: m, the radius of ``obj``'s opening (a container's rim, less ``rim_margin``), for tilt/dip.
        contact_min: N, the contact force on ``obj`` from which the tool counts as touching it.
        target_symmetry: rad, the yaw symmetry of ``obj``'s shape about its own z axis (``0`` continuous, as
            a round plate; ``pi`` a box; ``2 pi`` none): the effect is compared in the best of O's equivalent
            frames, since a shape that looks the same turned has no observable heading.
        tool_symmetry: rad, the same of ``tool``: a dip's scoop point is taken in the best of the tool's
            equivalent frames (a box spoon held turned half a turn is the same spoon).
    """

    kind: str
    obj: str
    tool: str
    t_start: float
    t_stop: float
    demo: Mapping[str, Any]
    tool_points: np.ndarray
    target_points: np.ndarray
    segment: int | None = None
    spot_tol: float = 0.01
    min_cover: float = 0.9
    tilt_tol_deg: float = 10.0
    opening: float | None = None
    contact_min: float = 1.0
    target_symmetry: float = 2 * math.pi
    tool_symmetry: float = 2 * math.pi

    def __post_init__(self) -> None:
        if self.kind not in EFFECT_KINDS:
            raise ValidationError(f"kind {self.kind!r}", field="effects.kind", expected=", ".join(EFFECT_KINDS))
        if not (math.isfinite(self.t_start) and math.isfinite(self.t_stop) and self.t_stop > self.t_start):
            raise ValidationError(f"[{self.t_start}, {self.t_stop})", field="effects.t_start/t_stop",
                                  expected="finite t_start < t_stop in s")
        need = {"press": ("spot_O",), "cover": ("raster",), "tilt": ("spot_O", "tilt_deg"),
                "dip": ("spot_O", "point_T")}
        for k in need[self.kind]:
            if k not in self.demo:
                raise ValidationError(f"the demonstrated {self.kind} has no {k!r}", field=f"effects.demo.{k}")
        if self.kind in ("tilt", "dip") and self.opening is None:
            raise ValidationError(f"a {self.kind} needs the opening's radius", field="effects.opening")
        if self.kind == "dip":
            p_T = np.asarray(self.demo["point_T"], dtype=float)
            if p_T.shape != (3,) or not np.isfinite(p_T).all():
                raise ValidationError(f"point_T {self.demo['point_T']!r}", field="effects.demo.point_T",
                                      expected="the scoop point in the tool's frame, 3 finite numbers (m)")
        object.__setattr__(self, "tool_points", _points(self.tool_points, "effects.tool_points"))
        object.__setattr__(self, "target_points", _points(self.target_points, "effects.target_points"))
        for f in ("spot_tol", "min_cover", "tilt_tol_deg", "contact_min"):
            object.__setattr__(self, f, _positive(getattr(self, f), f"effects.{f}"))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "object": self.obj, "tool": self.tool, "t_start": self.t_start,
                "t_stop": self.t_stop, "demo": dict(self.demo), "tool_points": self.tool_points.tolist(),
                "target_points": self.target_points.tolist(), "segment": self.segment, "spot_tol": self.spot_tol,
                "min_cover": self.min_cover, "tilt_tol_deg": self.tilt_tol_deg, "opening": self.opening,
                "contact_min": self.contact_min, "target_symmetry": self.target_symmetry,
                "tool_symmetry": self.tool_symmetry}

    @classmethod
    def from_dict(cls, d: Mapping) -> UseEffect:
        return cls(str(d["kind"]), str(d["object"]), str(d["tool"]), float(d["t_start"]), float(d["t_stop"]),
                   dict(d["demo"]), d["tool_points"], d["target_points"], d.get("segment"),
                   float(d.get("spot_tol", 0.01)), float(d.get("min_cover", 0.9)),
                   float(d.get("tilt_tol_deg", 10.0)), d.get("opening"), float(d.get("contact_min", 1.0)),
                   float(d.get("target_symmetry", 2 * math.pi)), float(d.get("tool_symmetry", 2 * math.pi)))


@dataclass(frozen=True, eq=False)
class PlacedPose:
    """Where a released object must end: at ``X_SO`` relative to its support ``support``'s final pose (None:
    relative to the object's own start pose, for an object put back where it was picked).

    Attributes:
        centre_O: ``(3,)`` m, the object's hull centre in O, the point whose position is compared.
        symmetry: ``"box"`` (a turn by pi about any of O's axes looks the same), ``"cylinder"`` (only the
            axis's direction counts) or ``"none"``; the orientation error is the smallest over these.
        position_tol: m; angle_tol_deg: degrees.
        support_symmetry: rad, the yaw symmetry of the support's shape (as ``UseEffect.target_symmetry``):
            the demonstrated pose is taken relative to the best of the support's equivalent frames.
    """

    obj: str
    support: str | None
    X_SO: np.ndarray
    centre_O: tuple[float, float, float] = (0.0, 0.0, 0.0)
    symmetry: str = "none"
    position_tol: float = 0.01
    angle_tol_deg: float = 5.0
    support_symmetry: float = 2 * math.pi

    def __post_init__(self) -> None:
        object.__setattr__(self, "X_SO", _pose(self.X_SO, f"placements[{self.obj}].X_SO"))
        if self.symmetry not in ("box", "cylinder", "none"):
            raise ValidationError(f"symmetry {self.symmetry!r}", field="placements.symmetry",
                                  expected="box, cylinder or none")
        object.__setattr__(self, "centre_O", tuple(float(v) for v in self.centre_O))
        object.__setattr__(self, "position_tol", _positive(self.position_tol, "placements.position_tol"))
        object.__setattr__(self, "angle_tol_deg", _positive(self.angle_tol_deg, "placements.angle_tol_deg"))

    def to_dict(self) -> dict:
        return {"object": self.obj, "support": self.support, "X_SO": np.asarray(self.X_SO).tolist(),
                "centre_O": list(self.centre_O), "symmetry": self.symmetry, "position_tol": self.position_tol,
                "angle_tol_deg": self.angle_tol_deg, "support_symmetry": self.support_symmetry}

    @classmethod
    def from_dict(cls, d: Mapping) -> PlacedPose:
        return cls(str(d["object"]), d.get("support"), d["X_SO"], tuple(d.get("centre_O", (0.0, 0.0, 0.0))),
                   str(d.get("symmetry", "none")), float(d.get("position_tol", 0.01)),
                   float(d.get("angle_tol_deg", 5.0)), float(d.get("support_symmetry", 2 * math.pi)))


@dataclass(frozen=True)
class SuccessCriteria:
    """What a simulated run must achieve to count as a success.

    Attributes:
        targets: final poses of moved objects.
        use_bands: contact-force bands (and optional tool paths) during Use intervals.
        untouchable: names of objects the robot and held objects must not touch.
        max_tracking_error: rad, the largest allowed ``max_j |q_j - q_des_j|`` at any logged time,
            ``q_des`` the set-point the arm was commanded (the plan plus the force loop's shift).
        torque_ratio_max: the largest allowed ``max_j |tau_j| / tau_max_j`` (1 = the Panda's limits).
        touch_force_min: N, contact forces at or below this do not count as touching.
        max_disturbance: m, how far an untouchable object may move from where it lay (its largest
            displacement over the run); ``max_disturbance_angle``: rad, how far it may turn. A knock shows
            in the object's pose even where its touch falls between two logged samples.
        effects: what each Use must do to its object (:class:`UseEffect`).
        placements: where released objects must end relative to their supports (:class:`PlacedPose`).
    """

    targets: tuple[TargetPose, ...] = ()
    use_bands: tuple[UseBand, ...] = ()
    untouchable: tuple[str, ...] = ()
    max_tracking_error: float = 0.05
    torque_ratio_max: float = 1.0
    touch_force_min: float = 0.0
    meta: Mapping[str, Any] = field(default_factory=dict)
    max_disturbance: float = 0.005
    max_disturbance_angle: float = 0.0873
    effects: tuple[UseEffect, ...] = ()
    placements: tuple[PlacedPose, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "targets", tuple(self.targets))
        object.__setattr__(self, "effects", tuple(self.effects))
        object.__setattr__(self, "placements", tuple(self.placements))
        object.__setattr__(self, "use_bands", tuple(self.use_bands))
        object.__setattr__(self, "untouchable", tuple(str(s) for s in self.untouchable))
        _positive(self.max_tracking_error, "max_tracking_error")
        _positive(self.torque_ratio_max, "torque_ratio_max")
        _positive(self.touch_force_min, "touch_force_min", allow_zero=True)
        _positive(self.max_disturbance, "max_disturbance")
        _positive(self.max_disturbance_angle, "max_disturbance_angle")
        names = [t.obj for t in self.targets]
        if len(set(names)) != len(names):
            raise ValidationError("two targets for one object", field="targets", expected="one target per object")

    def check_objects(self, names: Sequence[str]) -> None:
        """Raise :class:`ValidationError` if a criterion names an object not in ``names``."""
        known = set(names)
        for fld, objs in (("targets", [t.obj for t in self.targets]), ("untouchable", list(self.untouchable)),
                          ("use_bands", [b.obj for b in self.use_bands if b.obj is not None]),
                          ("effects", [o for e in self.effects for o in (e.obj, e.tool)]),
                          ("placements", [o for p in self.placements for o in (p.obj, p.support) if o])):
            for o in objs:
                if o not in known:
                    raise ValidationError(f"unknown object {o!r}", field=fld,
                                          expected=f"one of {', '.join(sorted(known)) or '(none)'}")

    def to_dict(self) -> dict:
        return {"format": CRITERIA_FORMAT, "version": 1, "targets": [t.to_dict() for t in self.targets],
                "use_bands": [b.to_dict() for b in self.use_bands], "untouchable": list(self.untouchable),
                "max_tracking_error": self.max_tracking_error, "torque_ratio_max": self.torque_ratio_max,
                "touch_force_min": self.touch_force_min, "meta": dict(self.meta),
                "max_disturbance": self.max_disturbance, "max_disturbance_angle": self.max_disturbance_angle,
                "effects": [e.to_dict() for e in self.effects], "placements": [p.to_dict() for p in self.placements]}

    @classmethod
    def from_dict(cls, d: Mapping, *, file: str | None = None) -> SuccessCriteria:
        if not isinstance(d, Mapping) or d.get("format", CRITERIA_FORMAT) != CRITERIA_FORMAT:
            raise ValidationError("not a success-criteria document", file=file, field="format",
                                  expected=CRITERIA_FORMAT)
        try:
            return cls(targets=tuple(TargetPose.from_dict(t) for t in d.get("targets", [])),
                       use_bands=tuple(UseBand.from_dict(b) for b in d.get("use_bands", [])),
                       untouchable=tuple(d.get("untouchable", [])),
                       max_tracking_error=d.get("max_tracking_error", 0.05),
                       torque_ratio_max=d.get("torque_ratio_max", 1.0),
                       touch_force_min=d.get("touch_force_min", 0.0), meta=d.get("meta", {}),
                       max_disturbance=d.get("max_disturbance", 0.005),
                       max_disturbance_angle=d.get("max_disturbance_angle", 0.0873),
                       effects=tuple(UseEffect.from_dict(e) for e in d.get("effects", [])),
                       placements=tuple(PlacedPose.from_dict(p) for p in d.get("placements", [])))
        except KeyError as exc:
            raise ValidationError(f"missing key {exc.args[0]!r}", file=file, field=str(exc.args[0])) from None
        except ValidationError as exc:
            raise ValidationError(exc.message, file=file, field=exc.field, expected=exc.expected) from None

    def save(self, path) -> Any:
        import json

        from tbbf_planner.io import atomic_write_bytes

        return atomic_write_bytes(path, (json.dumps(self.to_dict(), indent=2) + "\n").encode())

    @classmethod
    def load(cls, path) -> SuccessCriteria:
        import json
        from pathlib import Path

        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValidationError(f"cannot read criteria: {exc}", file=p, expected="a JSON criteria file") from None
        return cls.from_dict(d, file=str(p))
