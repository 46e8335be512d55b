"""Checks before the solve: what a few milliseconds of geometry and inverse kinematics can prove about a
problem (:func:`presolve`), said with the reason and the shortfall before any optimisation runs.

Four checks, over every grasp the transfer would try (the symmetry turns of each object,
:func:`~tbbf_planner.transfer.symmetry.symmetric_turns`, and the grasps turned about the fingers' axis,
:data:`~tbbf_planner.transfer.grasp_search.GRASP_ROLLS`):

* ``out_of_reach`` (a proof): a contact keyframe's TCP lies farther from the shoulder than any posture of
  the arm reaches (:func:`reach_bound`, a bound from the kinematic chain), whichever way the object is
  turned — the TCP of a turned object moves on a circle about its vertical axis, and the check takes the
  circle's nearest point.
* ``hand_blocked`` (a proof): at a Grasp, the hand, the fingers or link 7 — placed by the grasp pose
  alone, whatever the arm's posture — come into another object (or short of the clearance that link 7
  keeps), deeper than the pose tolerances could move them (:func:`hand_slack`), under every grasp of a
  box (both symmetric turns, every roll) or of an object without symmetry. Objects of continuous symmetry
  (cylinders) are not judged: the solve may take them at any heading.
* ``hand_blocked`` at a Use or Release (a proof, :func:`_contact_blocked`): the same, at the knots of a
  Use or Release, under every turn of its object and every turn of the grasp that holds what the hand
  carries there. The keyframes fix the hand relative to that object, and an object an earlier Release
  placed on it too (a block set on a pad before the second comes): where the demonstration's own hand
  comes as close, the finding says so (the demonstration itself collides under the hand's model).
* ``keyframe_unreachable`` (inverse kinematics, with restarts): a contact keyframe no grasp makes
  reachable within its tolerances, by more than :data:`IK_MARGIN_M` / :data:`IK_MARGIN_RAD`. IK is a
  local method, so this is evidence rather than proof; the margins keep it to poses far out.

The checks count their work on the transfer's budget (:mod:`~tbbf_planner.transfer.budget`), within a
share of :data:`PRESOLVE_WS` of it: on a work budget (the default) each inverse-kinematics call, each plan
built for another grasp and each check of the wrist's gaps is charged as the work it is
(:func:`~tbbf_planner.transfer.budget.presolve_ik_work`, ``presolve_plan_work``, ``presolve_gap_work``), so
how far the checks get, and so the verdict, is the same under any load; on a clock budget (``cpu``,
``wall``) the share is that many seconds of its clock. A check that runs out of its share gives no
verdict: the presolve only ever says ``infeasible`` for what it has established, and otherwise leaves the
problem to the solve.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer.budget import (PRESOLVE_WS, Budget, presolve_gap_work, presolve_ik_work,
                                          presolve_plan_work)
from tbbf_planner.transfer.clearance import wrist_gaps
from tbbf_planner.transfer.grasp_search import GRASP_ROLLS, HAND_BLOCK_TOL
from tbbf_planner.transfer.kinematics import SymbolicPanda
from tbbf_planner.transfer.retarget import CONTACT, Plan, build_plan
from tbbf_planner.transfer.symmetry import rz, symmetric_turns, yaw_symmetry

if TYPE_CHECKING:
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["Finding", "IK_MARGIN_M", "IK_MARGIN_RAD", "PRESOLVE_TIME_S", "PRESOLVE_WS", "Presolve", "hand_slack",
           "presolve", "reach_bound"]

log = logging.getLogger(__name__)

#: the presolve's share of the budget (:data:`~tbbf_planner.transfer.budget.PRESOLVE_WS`: ws on a work
#: budget, s of its clock on a clock budget)
PRESOLVE_TIME_S = PRESOLVE_WS
#: beyond the keyframe tolerances: an IK residual (best over the grasps) that marks a keyframe unreachable
IK_MARGIN_M, IK_MARGIN_RAD = 0.005, 0.05
@dataclass(frozen=True)
class Finding:
    """One thing the presolve established.

    Attributes:
        reason: ``"out_of_reach"``, ``"hand_blocked"`` or ``"keyframe_unreachable"``.
        segment, therblig, object: the segment (index), its therblig code and the object it acts on.
        knot, frame: the knot and demonstration frame of the keyframe (the worst one).
        shortfall: how far short (in ``unit``: m, or rad for an orientation IK cannot reach).
        unit: ``"m"`` or ``"rad"``.
        against: the other object (``hand_blocked``), else None.
        proof: whether it is a proof (geometry) or IK's evidence.
        detail: one sentence with the numbers.
        grasps: how many grasps (turn, roll) were checked.
    """

    reason: str
    segment: int
    therblig: str
    object: str | None
    knot: int
    frame: int
    shortfall: float
    unit: str
    detail: str
    against: str | None = None
    proof: bool = True
    grasps: int = 1

    def to_dict(self) -> dict[str, Any]:
        return {"reason": self.reason, "segment": self.segment, "therblig": self.therblig, "object": self.object,
                "knot": self.knot, "frame": self.frame, "shortfall": self.shortfall, "unit": self.unit,
                "against": self.against, "proof": self.proof, "grasps": self.grasps, "detail": self.detail}

    @property
    def families(self) -> tuple[str, ...]:
        """The constraint families the finding makes unsatisfiable together (a pose IK cannot reach: its
        position and orientation rows; a grasp excluded for either reason: those and the clearance)."""
        if self.reason == "hand_blocked":
            return ("object_clearance",)
        if self.reason == "out_of_reach":
            return ("keyframe_position",)
        if self.reason == "no_grasp":
            return ("keyframe_position", "keyframe_orientation", "object_clearance")
        return ("keyframe_position", "keyframe_orientation")


@dataclass(frozen=True)
class Presolve:
    """What :func:`presolve` found: ``findings`` (empty: nothing proved), its time (CPU s), whether every
    check ran to its end (``complete``; a check cut short by its share gives no verdict), each check's
    outcome, the work it charged (``work_ws``) and the budget's count (``clock``: ``"work"``, ``"cpu"``
    or ``"wall"``)."""

    findings: tuple[Finding, ...] = ()
    time_s: float = 0.0
    complete: bool = True
    checks: dict[str, str] = field(default_factory=dict)
    work_ws: float = 0.0
    clock: str = "work"

    @property
    def infeasible(self) -> bool:
        return bool(self.findings)

    def to_dict(self) -> dict[str, Any]:
        return {"infeasible": self.infeasible, "time_s": self.time_s, "complete": self.complete,
                "checks": dict(self.checks), "work_ws": self.work_ws, "clock": self.clock,
                "findings": [f.to_dict() for f in self.findings]}

    def message(self) -> str:
        """The findings, one clause each."""
        return "; ".join(f"{f.therblig}({f.object or '-'}) in segment {f.segment}: {f.detail}" for f in self.findings)


_REACH: dict[int, tuple[np.ndarray, float]] = {}


def reach_bound(kin: PandaKinematics) -> tuple[np.ndarray, float]:
    """``(S (3,), R)``: a point ``S`` on the first joint's axis and a radius ``R`` (m) with
    ``|p_WE(q) - S| <= R`` for EVERY configuration ``q`` (joint limits ignored: an upper bound).

    Each joint turns about an axis fixed in its parent link, so a point ``P_i`` on axis ``i`` and a
    point ``P_(i+1)`` on axis ``i + 1`` are both fixed in link ``i``: their distance is the same in every
    posture, and the triangle inequality bounds ``|p_WE - P_1|`` by the sum of those distances plus
    ``|p_WE - P_7|``. Any choice of the points gives a valid bound; the points along each axis are chosen
    to make it small (a convex problem, solved numerically)."""
    key = id(kin.model)
    if key in _REACH:
        return _REACH[key]
    import pinocchio as pin
    from scipy.optimize import minimize

    model, data = kin.model, kin.data
    q = np.asarray(kin.q_nominal, float)
    pin.forwardKinematics(model, data, q)
    o = np.array([data.oMi[i].translation for i in range(1, 8)])
    a = np.array([data.oMi[i].rotation[:, 2] for i in range(1, 8)])  # revolute about each joint frame's z
    p_E = np.asarray(kin.fk(q), float)[:3, 3]

    def length(s):
        P = o + s[:, None] * a
        return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum() + np.linalg.norm(p_E - P[-1]))

    s = minimize(length, np.zeros(7), method="Powell", options={"xtol": 1e-7, "ftol": 1e-10}).x
    out = (o[0] + s[0] * a[0], length(s))
    _REACH[key] = out
    return out


def hand_slack(tolerances, keyframe: bool, arm: np.ndarray) -> np.ndarray:
    """m, how far the pose tolerances let a sphere rigid with the TCP move at a keyframe (``keyframe``)
    or a path knot: the position tolerance plus the rotation tolerance's chord at the sphere's distance
    ``arm`` from the TCP (the clearance is 1-Lipschitz in the sphere's centre)."""
    tp, tr = ((tolerances.keyframe_position, tolerances.keyframe_rotation) if keyframe
              else (tolerances.path_position, tolerances.path_rotation))
    return tp + 2.0 * math.sin(0.5 * tr) * np.asarray(arm, float) + 1e-6


class _Kin:
    """The robot's kinematics with each inverse-kinematics call charged to ``budget``
    (:func:`~tbbf_planner.transfer.budget.presolve_ik_work`); every other attribute is the model's."""

    def __init__(self, kin: PandaKinematics, budget: Budget):
        self._kin, self._budget = kin, budget

    def __getattr__(self, name: str):
        return getattr(self._kin, name)

    def ik(self, X_WE_target, q_init=None, **kw):
        r = self._kin.ik(X_WE_target, q_init, **kw)
        self._budget.charge("presolve_ik", presolve_ik_work(r.iterations))
        return r


class _Ctx:
    """What the checks share: the problem, the default plan, the presolve's share of the budget (its work
    charged there), the plans of other grasps."""

    def __init__(self, problem: TransferProblem, plan: Plan, sp: SymbolicPanda, budget: Budget):
        self.problem, self.plan, self.sp, self.budget = problem, plan, sp, budget
        self.kin = _Kin(sp.kin, budget)
        self.specs = {o.name: o.spec for o in problem.scene.objects}
        self._plans: dict[tuple, Plan] = {}
        self.cut = False

    def late(self) -> bool:
        if self.budget.spent():
            self.cut = True
        return self.cut

    def build(self, problem: TransferProblem, turns: dict | None = None, rolls: dict | None = None) -> Plan:
        """:func:`~tbbf_planner.transfer.retarget.build_plan`, its work charged."""
        p = build_plan(problem, turns, rolls=rolls) if turns is not None or rolls else build_plan(problem)
        self.budget.charge("presolve_plan", presolve_plan_work(p.n, len(problem.scene.objects), bool(rolls)))
        return p

    def gaps(self, plan: Plan, knots, clearance: float | None = None):
        """:func:`~tbbf_planner.transfer.clearance.wrist_gaps` at ``knots`` of ``plan`` (``clearance``: the
        problem's by default), its work charged."""
        knots = list(knots)
        g = wrist_gaps(plan, self.sp, self.problem.limits.clearance if clearance is None else clearance, knots)
        self.budget.charge("presolve_gaps", presolve_gap_work(len(knots)))
        return g

    def variant(self, turns: dict[str, float], rolls: dict[str, float]) -> Plan:
        key = (tuple(sorted((k, round(v, 9)) for k, v in turns.items())),
               tuple(sorted((k, round(v, 9)) for k, v in rolls.items() if v)))
        if key not in self._plans:
            self._plans[key] = self.build(self.problem, turns, {k: v for k, v in rolls.items() if v})
        return self._plans[key]

    def turns(self, name: str | None) -> list[float] | None:
        """The symmetry turns of ``name`` the transfer may take (None: a continuous set)."""
        if name is None or name not in self.problem.X_WO_new:
            return [0.0]
        spec = self.specs.get(name)
        if spec is not None and yaw_symmetry(spec) == 0.0:
            return None
        return symmetric_turns(spec, self.problem.X_WO_new[name], self.problem.X_WO_demo[name])

    def contact_keyframes(self) -> list[int]:
        plan = self.plan
        return [int(k) for k in plan.keyframes if plan.knot_segments[plan.seg[k]].therblig in CONTACT]

    def held_at(self, seg_index: int) -> str | None:
        """The object of the last Grasp at or before segment ``seg_index`` (whose roll turns the hand there)."""
        for s in reversed(self.plan.knot_segments[:seg_index + 1]):
            if s.therblig is Therblig.GRASP:
                return s.obj
        return None

    def finding(self, reason: str, k: int, shortfall: float, unit: str, detail: str, **kw) -> Finding:
        plan = self.plan
        s = plan.knot_segments[plan.seg[k]]
        return Finding(reason, int(plan.seg[k]), s.therblig.code, s.obj, int(k), int(plan.frames[k]),
                       float(shortfall), unit, detail, **kw)


def _reach(c: _Ctx) -> list[Finding]:
    """``out_of_reach``: contact keyframes beyond :func:`reach_bound` at every turn of their object."""
    S, R = reach_bound(c.kin)
    tol = c.problem.tolerances.keyframe_position
    worst: dict[int, tuple[float, int, float]] = {}
    for k in c.contact_keyframes():
        s = c.plan.knot_segments[c.plan.seg[k]]
        p = c.plan.X_ref[k, :3, 3]
        if s.obj is not None and s.obj in c.problem.X_WO_new:
            ctr = np.asarray(c.problem.X_WO_new[s.obj], float)[:2, 3]
            rho = float(np.linalg.norm(p[:2] - ctr))  # any turn keeps the TCP on this circle about the object
            h = abs(float(np.linalg.norm(ctr - S[:2])) - rho)
        else:
            h = float(np.linalg.norm(p[:2] - S[:2]))
        d = math.hypot(h, float(p[2] - S[2]))
        short = d - R - tol
        if short > 0.0 and short > worst.get(int(c.plan.seg[k]), (0.0,))[0]:
            worst[int(c.plan.seg[k])] = (short, k, d)
    return [c.finding("out_of_reach", k, short,
                      "m", f"the keyframe at frame {int(c.plan.frames[k])} lies {d:.3f} m from the shoulder, the arm "
                      f"reaches at most {R:.3f} m (+ {1e3 * tol:.0f} mm tolerance): {1e3 * short:.1f} mm out of reach "
                      "whichever way the object is turned")
            for _, (short, k, d) in sorted(worst.items())]


def _grasp_variants(c: _Ctx, obj: str | None, held: str | None) -> list[tuple[dict, dict]] | None:
    """The ``(turns, rolls)`` of the grasps the transfer may use for a keyframe on ``obj`` while holding
    ``held`` (None: a continuous set of turns, not enumerable)."""
    turns = c.turns(obj)
    if turns is None:
        return None
    rolls = [0.0] + (list(GRASP_ROLLS) if held is not None and held in c.problem.X_WO_new else [])
    base = dict(c.plan.symmetry_turn)
    out = []
    for a in turns:
        for r in rolls:
            t = dict(base, **({obj: a} if obj in c.problem.X_WO_new else {}))
            out.append((t, {held: r} if r else {}))
    return out


def _ik_reach(c: _Ctx) -> list[Finding]:
    """``keyframe_unreachable``: contact keyframes that IK reaches under no grasp (see the module)."""
    tol = c.problem.tolerances
    kw = dict(position_tol=tol.keyframe_position, rotation_tol=tol.keyframe_rotation, margin=1e-4)
    out: list[Finding] = []
    done_segments: set[int] = set()
    for k in c.contact_keyframes():
        if c.late():
            break
        si = int(c.plan.seg[k])
        if c.plan.knot_segments[si].therblig is Therblig.GRASP:
            continue  # the grasps are judged by _grasps
        if si in done_segments or c.kin.ik(c.plan.X_ref[k], c.plan.q_demo[k], restarts=0, **kw).ok:
            continue
        s = c.plan.knot_segments[si]
        variants = _grasp_variants(c, s.obj, c.held_at(si))
        if variants is None:
            continue
        frame = int(c.plan.frames[k])
        best = (math.inf, math.inf)
        reached = False
        exact = _poses_exact(c, k, s.obj, variants)
        for turns, rolls in variants:
            if c.late():
                return out
            if exact:
                X, q0 = _variant_pose(c, k, s.obj, turns, rolls), c.plan.q_demo[k]
            else:
                p = c.variant(turns, rolls)
                j = int(np.searchsorted(p.frames, frame))
                if j >= p.n or p.frames[j] != frame:
                    reached = True  # not the same knots: no verdict
                    break
                X, q0 = p.X_ref[j], p.q_demo[j]
            r = c.kin.ik(X, q0, restarts=8, rng=frame, **kw)
            if r.ok or (r.position_error <= tol.keyframe_position + IK_MARGIN_M
                        and r.rotation_error <= tol.keyframe_rotation + IK_MARGIN_RAD):
                reached = True
                break
            best = min(best, (r.position_error, r.rotation_error),
                       key=lambda e: max(e[0] / IK_MARGIN_M, e[1] / IK_MARGIN_RAD))
        if reached:
            continue
        done_segments.add(si)
        pe, re = best
        by_pos = pe - tol.keyframe_position > IK_MARGIN_M
        short, unit = (pe - tol.keyframe_position, "m") if by_pos else (re - tol.keyframe_rotation, "rad")
        out.append(c.finding("keyframe_unreachable", k, short, unit,
                             f"inverse kinematics reaches the keyframe at frame {frame} under none of "
                             f"{len(variants)} grasps: the best ends {1e3 * pe:.1f} mm and {re:.3f} rad from it",
                             proof=False, grasps=len(variants)))
    return out


def _variant_pose(c: _Ctx, k: int, obj: str | None, turns: dict, rolls: dict) -> np.ndarray:
    """The reference pose of knot ``k`` under another grasp, from the default plan's: the object's
    symmetry turn moves the hand about the object's vertical axis, ``X_WO rz(a - a0) X_WO⁻¹ X``; a
    grasp turned by ``r`` about the fingers' axis turns the hand that holds the object about its own
    finger axis, ``X R_y(r)`` (:func:`~tbbf_planner.transfer.retarget.rolled_grasps`)."""
    X = np.array(c.plan.X_ref[k], float)
    if obj is not None and obj in c.problem.X_WO_new and obj in turns:
        X_WO = np.asarray(c.problem.X_WO_new[obj], float)
        d = float(turns[obj]) - float(c.plan.symmetry_turn.get(obj, 0.0))
        X = X_WO @ rz(d) @ np.linalg.inv(X_WO) @ X
    for r in rolls.values():
        ca_, sa = math.cos(r), math.sin(r)
        Ry = np.array([[ca_, 0.0, sa], [0.0, 1.0, 0.0], [-sa, 0.0, ca_]])
        X[:3, :3] = X[:3, :3] @ Ry
    return X


def _poses_exact(c: _Ctx, k: int, obj: str | None, variants: list[tuple[dict, dict]]) -> bool:
    """Whether :func:`_variant_pose` gives knot ``k``'s pose under the grasps ``variants``: checked against
    the plan retargeting builds for the one farthest from the default (the last; else every variant's plan
    is built)."""
    turns, rolls = variants[-1]
    p = c.variant(turns, rolls)
    frame = int(c.plan.frames[k])
    j = int(np.searchsorted(p.frames, frame))
    if j >= p.n or p.frames[j] != frame:
        return False
    return bool(np.abs(_variant_pose(c, k, obj, turns, rolls) - p.X_ref[j]).max() < 1e-6)


def _keyframe_ik(c: _Ctx, plan: Plan, k: int) -> tuple[bool, float, float]:
    """``(reached, position error m, rotation error rad)`` of IK at knot ``k`` of ``plan``: reached within the
    keyframe tolerances, or (with restarts) within :data:`IK_MARGIN_M` / :data:`IK_MARGIN_RAD` beyond them
    (no verdict)."""
    tol = c.problem.tolerances
    kw = dict(position_tol=tol.keyframe_position, rotation_tol=tol.keyframe_rotation, margin=1e-4)
    r = c.kin.ik(plan.X_ref[k], plan.q_demo[k], restarts=0, **kw)
    if r.ok:
        return True, r.position_error, r.rotation_error
    r = c.kin.ik(plan.X_ref[k], plan.q_demo[k], restarts=8, rng=int(plan.frames[k]), **kw)
    near = (r.position_error <= tol.keyframe_position + IK_MARGIN_M
            and r.rotation_error <= tol.keyframe_rotation + IK_MARGIN_RAD)
    return r.ok or near, r.position_error, r.rotation_error


def _grasp_excluded(c: _Ctx, plan: Plan, obj: str) -> dict | None:
    """Why the grasp of ``obj`` in ``plan`` cannot be had (None: nothing found): the hand there blocked
    beyond the tolerances (:func:`_grasp_shortfall`, a proof), or a keyframe of the Grasp out of IK's reach."""
    tol = c.problem.tolerances
    worst = _grasp_shortfall(c, plan, obj, c.problem.limits.clearance, tol)
    if worst is not None:
        return {"why": "blocked", "beyond": worst[0], "frame": worst[1], "against": worst[2], "raw": worst[3],
                "score": worst[0] / IK_MARGIN_M}
    seg = next((s for s in plan.knot_segments if s.therblig is Therblig.GRASP and s.obj == obj), None)
    if seg is None:
        return None
    for k in plan.keyframes:
        if not seg.start <= k < seg.stop:
            continue
        if c.late():
            return None
        ok, pe, re = _keyframe_ik(c, plan, int(k))
        if not ok:
            dp, dr = pe - tol.keyframe_position, re - tol.keyframe_rotation
            return {"why": "ik", "frame": int(plan.frames[k]), "pe": pe, "re": re,
                    "score": max(dp / IK_MARGIN_M, dr / IK_MARGIN_RAD)}
    return None


def _grasps(c: _Ctx) -> list[Finding]:
    """Per grasped object: every grasp the transfer may use (symmetry turns x turns about the fingers'
    axis) excluded — the hand blocked there (a proof) or a Grasp keyframe out of IK's reach."""
    problem = c.problem
    out: list[Finding] = []
    seen: set[str] = set()
    for s in c.plan.knot_segments:
        if s.therblig is not Therblig.GRASP or s.obj is None or s.obj in seen or s.obj not in problem.X_WO_new:
            continue
        seen.add(s.obj)
        if c.late():
            break
        if _grasp_excluded(c, c.plan, s.obj) is None:
            continue  # the default grasp is not excluded: no verdict
        variants = _grasp_variants(c, s.obj, s.obj)
        if variants is None:
            continue
        why = []
        for turns, rolls in variants:
            if c.late():
                return out
            w = _grasp_excluded(c, c.variant(turns, rolls), s.obj)
            if w is None:
                break
            why.append((w, turns.get(s.obj, 0.0), rolls.get(s.obj, 0.0)))
        else:
            out.append(_grasp_finding(c, s.obj, why))
    return out


def _grasp_finding(c: _Ctx, obj: str, why: list[tuple[dict, float, float]]) -> Finding:
    """The :class:`Finding` of an object none of whose grasps (``why``: reason, turn, roll each) can be had."""
    blocked = [w for w, _, _ in why if w["why"] == "blocked"]
    ik = [w for w, _, _ in why if w["why"] == "ik"]
    best, turn, roll = min(why, key=lambda x: x[0]["score"])
    parts = []
    if blocked:
        b = min(blocked, key=lambda w: w["beyond"])
        others = sorted({w["against"] for w in blocked})
        parts.append(f"{len(blocked)} of them put the hand into {' / '.join(others)} (the least: {1e3 * b['raw']:.1f} mm "
                     f"into it or short of its clearance at frame {b['frame']}, {1e3 * b['beyond']:.1f} mm beyond what "
                     "the pose tolerances can take up)")
    if ik:
        b = min(ik, key=lambda w: w["score"])
        parts.append(f"{len(ik)} leave a Grasp keyframe out of inverse kinematics' reach (the nearest: "
                     f"{1e3 * b['pe']:.1f} mm and {b['re']:.3f} rad from it at frame {b['frame']})")
    if best["why"] == "blocked":
        short, unit, reason, against = best["beyond"], "m", "hand_blocked", best["against"]
    else:
        tol = c.problem.tolerances
        dp = best["pe"] - tol.keyframe_position
        short, unit = (dp, "m") if dp / IK_MARGIN_M >= (best["re"] - tol.keyframe_rotation) / IK_MARGIN_RAD \
            else (best["re"] - tol.keyframe_rotation, "rad")
        reason, against = "keyframe_unreachable", None
    if blocked and ik:
        reason = "no_grasp"
    k = min(int(np.searchsorted(c.plan.frames, best["frame"])), c.plan.n - 1)
    detail = (f"none of the {len(why)} grasps of {obj} the transfer may use (symmetry turns x turns about the "
              f"fingers' axis) can be had: " + "; ".join(parts))
    return c.finding(reason, k, short, unit, detail, against=against, proof=not ik, grasps=len(why))


def _contact_blocked(c: _Ctx) -> list[Finding]:
    """``hand_blocked`` at a Use or Release: the hand, the fingers or link 7 at its knots come into
    another object (or short of the clearance link 7 keeps) deeper than the tolerances' slack under every
    grasp the transfer may use there (:func:`_grasp_variants`: the symmetry turns of the segment's object x
    the turns about the fingers' axis of the grasp that holds what the hand carries). The keyframes and
    the path fix the hand relative to the segment's object; an object placed earlier on that same object
    (a block already on the pad) is fixed relative to it too, so only another grasp could move the hand
    away, and none does. Objects of continuous symmetry are not judged (see the module)."""
    tol, clearance = c.problem.tolerances, c.problem.limits.clearance
    out: list[Finding] = []
    for si, s in enumerate(c.plan.knot_segments):
        if s.therblig not in (Therblig.USE, Therblig.RELEASE) or s.obj is None:
            continue
        if c.late():
            break
        if _segment_shortfall(c, c.plan, si, clearance, tol) is None:
            continue  # the default grasp keeps the hand clear: no verdict
        held = c.held_at(si)
        variants = _grasp_variants(c, s.obj, held)
        if variants is None:
            continue
        worst = []
        for turns, rolls in variants:
            if c.late():
                return out
            w = _segment_shortfall(c, c.variant(turns, rolls), si, clearance, tol)
            if w is None:
                break
            worst.append(w)
        else:
            out.append(_contact_finding(c, si, held, worst))
    return out


def _contact_finding(c: _Ctx, si: int, held: str | None, worst: list[tuple]) -> Finding:
    """The :class:`Finding` of a Use / Release (segment ``si``) that no grasp frees (``worst``: the
    :func:`_segment_shortfall` of each grasp), with the demonstration's own margin there against the same
    object where the demonstration's layout has it (a demonstrated hand as deep in it says the
    demonstration itself collides under the hand's collision model)."""
    plan, problem = c.plan, c.problem
    s = plan.knot_segments[si]
    beyond, frame, against, raw = min(worst, key=lambda w: w[0])
    k = min(int(np.searchsorted(plan.frames, frame)), plan.n - 1)
    others = sorted({w[2] for w in worst})
    whose = f"{held}'s" if held else "the"
    detail = (f"under none of the {len(worst)} grasps the transfer may use (the symmetry turns of {s.obj} x the "
              f"turns of {whose} grasp about the fingers' axis) does the hand at this "
              f"{s.therblig.name.lower()} clear {' / '.join(others)}: at best {1e3 * raw:.1f} mm into {against} "
              f"or short of its clearance at frame {frame}, {1e3 * beyond:.1f} mm beyond what the pose tolerances "
              "can take up")
    if against in problem.X_WO_demo and s.obj in problem.X_WO_demo:
        demo_plan = c.build(replace(problem, X_WO_new=dict(problem.X_WO_demo)))
        seg = demo_plan.knot_segments[si]
        g = c.gaps(demo_plan, range(seg.start, seg.stop))
        m = g.margin[g.other == against]
        if m.size and float(m.min()) < -HAND_BLOCK_TOL:
            detail += (f"; the demonstration's own hand there is {-1e3 * float(m.min()):.1f} mm into {against} or "
                       "short of its clearance too (the demonstration itself collides with it under the hand's "
                       "collision model)")
    return c.finding("hand_blocked", k, beyond, "m", detail, against=against, proof=True, grasps=len(worst))


def _grasp_shortfall(c: _Ctx, plan: Plan, obj: str, clearance: float, tol) -> tuple | None:
    """The worst shortfall beyond the tolerances' slack of the wrist spheres at the Grasp knots of ``obj``
    in ``plan`` (keyframes and path knots): ``(beyond, frame, against, raw)``, or None where none is short."""
    i = next((i for i, s in enumerate(plan.knot_segments) if s.therblig is Therblig.GRASP and s.obj == obj), None)
    return None if i is None else _segment_shortfall(c, plan, i, clearance, tol)


def _segment_shortfall(c: _Ctx, plan: Plan, index: int, clearance: float, tol) -> tuple | None:
    """The worst shortfall beyond the tolerances' slack of the wrist spheres at the knots of segment
    ``index`` of ``plan`` (its keyframes and path knots): ``(beyond, frame, against, raw)``, or None where
    none is short."""
    seg = plan.knot_segments[index]
    kf = set(int(k) for k in plan.keyframes)
    pk = set(int(k) for k in plan.path)
    knots = [k for k in range(seg.start, seg.stop) if k in kf or k in pk]
    if not knots:
        return None
    g = c.gaps(plan, knots, clearance)
    if g.margin.size == 0:
        return None
    is_kf = np.array([int(k) in kf for k in g.knot])
    slack = np.where(is_kf, hand_slack(tol, True, g.arm), hand_slack(tol, False, g.arm))
    beyond = -g.margin - slack
    j = int(np.argmax(beyond))
    if beyond[j] <= 0.0:
        return None
    return float(beyond[j]), int(plan.frames[g.knot[j]]), str(g.other[j]), float(-g.margin[j])


def presolve(problem: TransferProblem, sp: SymbolicPanda, plan: Plan | None = None, *,
             budget: Budget | None = None, time_s: float = PRESOLVE_WS) -> Presolve:
    """The checks of this module on ``problem`` (``plan``: its default plan, built if not given) within a
    share of ``time_s`` of ``budget`` (:meth:`~tbbf_planner.transfer.budget.Budget.within`: ws of work charged
    to its ledger on a work budget, s of its clock on a clock budget; default: a work budget of its own of
    ``time_s`` ws). ``Presolve.infeasible`` where one found a reason; see the module for each (``time_s``
    of the result: CPU seconds, ``work_ws``: the work charged)."""
    t0 = time.process_time()
    plan = plan if plan is not None else build_plan(problem)
    share = Budget.begin(time_s) if budget is None else budget.within(time_s)
    w0 = share.ledger.work
    c = _Ctx(problem, plan, sp, share)
    findings: list[Finding] = []
    checks = {}
    for name, fn in (("out_of_reach", _reach), ("grasps", _grasps), ("contact_blocked", _contact_blocked),
                     ("keyframe_unreachable", _ik_reach)):
        if c.late():
            checks[name] = "not run (time)"
            continue
        found = fn(c)
        checks[name] = "cut short (time)" if c.cut else ("found" if found else "passed")
        findings += found
        if found:
            break  # one established reason is the verdict
    dt = time.process_time() - t0
    out = Presolve(tuple(findings), dt, not c.cut, checks, share.ledger.work - w0, share.clock)
    log.info("presolve in %.3f CPU s (%.3f ws of work): %s", dt, out.work_ws,
             out.message() or "nothing found" + ("" if not c.cut else " (cut short)"))
    return out
