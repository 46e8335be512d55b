"""LAP-VC, visual correction of the keyframe prompts: move each prompt onto the object it belongs to.

A demonstration's keyframe points can be wrong: the hand-eye calibration is off (every prompt lands
shifted by about the same amount on the table), or a grasp was not on the object's axis (one prompt off
on its own). The paper corrects the points with a vision LLM; a :class:`Corrector` here takes the prompts
and the demonstration's :class:`~tbbf_planner.perception.segment.Segmentation` and returns a
:class:`Correction`: the corrected prompts and what it changed.

:class:`LocalCorrector` (the default; no model) is a convex fit. In table coordinates (x, y of W, mm),
prompt i at ``q_i`` moves to

    q_i' = q_i + t + theta J (q_i - q_mean) + d_i        (J: a quarter turn)

with ``t``, ``theta`` shared by all prompts (the calibration's error on the table: a shift and a small
turn) and ``d_i`` the prompt's own offset. Each prompt is first assigned to a candidate of the
demonstration view (the nearest top face after the best shared shift among a few tried, within
``search_radius``); then one convex program (cvxpy) minimises

    w_inside * sum_i s_i                    s_i >= 0: how far q_i' lies outside its candidate's top face
                                            shrunk by the margin (a box: |u| <= half sides - margin + s_i in
                                            the face's axes; a disc: |q_i' - c| <= r - margin + s_i)
  + w_axis * sum_{i in G} huber(a_i - a0)   a Grasp's distance from the grasp axis beyond ``axis_dead``
                                            (a0, 5 mm: a grasp that close is on the axis): across a box's
                                            major axis (the fingers close across its width), from a
                                            disc's centre
  + lam_t |t|^2 + lam_theta theta^2 + lam_d sum_i |d_i|

The group penalty on ``d_i`` keeps per-prompt offsets sparse: a shift several prompts share goes to ``t``.
Use and Release keyframes carry no axis term (a tool's tip, not the hand, is on the target).

**Alignment score** (:func:`alignment_score`), in [0, 1]: the fraction of a fingertip-sized disc (radius
``ALIGN_RADIUS``, 12 mm, on the plane of the object's top face) around the point whose pixels fall on the
object's top-face mask. 1.0: the whole disc lies on the object's top face; 0: it misses the object.

:class:`~tbbf_planner.perception.llm_corrector.LLMCorrector` is the optional vision-LLM backend (an
OpenAI-compatible endpoint, a model and a prompt file from the configuration); none is reachable from this
project's machines, so it is never the default.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from tbbf_planner.camera import project_points
from tbbf_planner.perception.prompts import Prompt
from tbbf_planner.therbligs import Therblig

logger = logging.getLogger(__name__)

__all__ = ["ALIGN_RADIUS", "Correction", "Corrector", "LocalCorrector", "alignment_score", "make_corrector"]

#: m: radius of the fingertip disc of the alignment score
ALIGN_RADIUS = 0.012
_J = np.array([[0.0, -1.0], [1.0, 0.0]])


@dataclass
class Correction:
    """What a corrector did.

    Attributes:
        prompts: the corrected prompts (x, y of ``p_WE`` moved; ``uv`` re-projected), in the input's order.
        points: one record per prompt: segment, frame, therblig, candidate (demonstration view; None if no
            top face within reach), ``correction_mm`` (dx, dy on the table), ``correction_px`` (du, dv in
            the image), ``own_mm`` (its own part d_i), ``score_before`` / ``score_after`` (alignment score
            on the candidate's top face, perceived).
        shift_mm, turn_deg: the shared part (t, theta): the calibration error the prompts agree on.
        shift_support: how many objects (candidates) ask on their own for a move like the shared shift
            (at least 3 mm and within 45 degrees of it, :func:`_need`): with two or more the shift is
            the calibration's, not one grasp's offset.
        center_mm: the turn's centre (the given prompts' mean x, y).
        status: "ok", "unassigned" (no prompt near any object: nothing moved) or "failed" (the solver
            failed: nothing moved).
        backend, seconds, objective: which corrector, its wall time, the program's optimum.
    """

    prompts: list[Prompt]
    points: list[dict] = field(default_factory=list)
    shift_mm: tuple[float, float] = (0.0, 0.0)
    turn_deg: float = 0.0
    center_mm: tuple[float, float] = (0.0, 0.0)
    shift_support: int = 0
    status: str = "ok"
    backend: str = "local"
    seconds: float = 0.0
    objective: float = math.nan

    def to_dict(self) -> dict:
        return {"backend": self.backend, "status": self.status, "shift_mm": list(self.shift_mm),
                "turn_deg": self.turn_deg, "center_mm": list(self.center_mm),
                "shift_support": self.shift_support, "objective": self.objective, "seconds": self.seconds,
                "points": self.points, "alignment_radius_m": ALIGN_RADIUS}


class Corrector(Protocol):
    """The interface of a prompt corrector (LAP-VC)."""

    name: str

    def correct(self, prompts: list[Prompt], seg) -> Correction:
        """The corrected prompts of the demonstration view segmented as ``seg``."""
        ...


def alignment_score(view, plane, uv_or_xy: np.ndarray, height: float, top_mask: np.ndarray,
                    radius: float = ALIGN_RADIUS) -> float:
    """The alignment score (module docstring) of the point (x, y of W, m) on the plane at ``height``."""
    g = np.linspace(-1.0, 1.0, 9)
    gx, gy = np.meshgrid(g, g)
    keep = gx ** 2 + gy ** 2 <= 1.0
    xy = np.asarray(uv_or_xy, dtype=np.float64)[:2] + radius * np.stack([gx[keep], gy[keep]], axis=1)
    n = np.asarray(plane.normal)
    z = (height - plane.offset - n[0] * xy[:, 0] - n[1] * xy[:, 1]) / n[2]
    uv = project_points(view.camera.K, np.linalg.inv(view.X_WC), np.column_stack([xy, z]))
    H, W = top_mask.shape
    ok = np.isfinite(uv).all(axis=1)
    u = np.clip(np.round(uv[:, 0]), 0, W - 1).astype(int)
    v = np.clip(np.round(uv[:, 1]), 0, H - 1).astype(int)
    inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H) & top_mask[v, u]
    return float(inside.mean())


def _face(c) -> dict:
    """A candidate's top face as the program sees it (mm): centre, axes, half sides or radius."""
    fp = c.footprint
    out = {"c": np.array([fp.x, fp.y]) * 1e3, "kind": fp.kind, "h": c.height}
    if fp.kind == "box":
        out["R"] = np.array([[math.cos(fp.yaw), -math.sin(fp.yaw)], [math.sin(fp.yaw), math.cos(fp.yaw)]])
        out["half"] = np.array([fp.length, fp.width]) * 0.5e3
    else:
        out["r"] = fp.radius * 1e3
    return out


def _outside(q: np.ndarray, f: dict) -> np.ndarray:
    """Distance (mm) of points ``q`` (N, 2) outside face ``f`` (0 inside)."""
    d = q - f["c"]
    if f["kind"] == "box":
        u = np.abs(d @ f["R"]) - f["half"]
        return np.linalg.norm(np.maximum(u, 0.0), axis=1)
    return np.maximum(np.linalg.norm(d, axis=1) - f["r"], 0.0)


def _need(q: np.ndarray, f: dict, grasp: bool, margin: float, dead: float) -> np.ndarray:
    """The smallest move (mm) that takes point ``q`` into face ``f`` shrunk by the margin and, for a grasp,
    within ``dead`` of its axis: what this prompt alone asks of a shared shift."""
    d = q - f["c"]
    if f["kind"] == "box":
        u = f["R"].T @ d
        lim = f["half"] - np.minimum(margin, 0.4 * f["half"])
        if grasp:
            lim = np.array([lim[0], min(lim[1], dead)])
        return f["R"] @ (np.clip(u, -lim, lim) - u)
    lim = f["r"] - min(margin, 0.4 * f["r"])
    lim = min(lim, dead) if grasp else lim
    r = float(np.linalg.norm(d))
    return np.zeros(2) if r <= lim else -d * (1.0 - lim / r)


@dataclass
class LocalCorrector:
    """The convex LAP-VC (module docstring). Lengths in mm, weights per mm (or mm^2, degree^2)."""

    name: str = "local"
    search_radius: float = 80.0
    margin: float = 12.0
    w_inside: float = 2.0
    w_axis: float = 0.02
    axis_dead: float = 5.0
    huber_m: float = 10.0
    lam_t: float = 0.001
    lam_turn_deg: float = 1.0
    lam_d: float = 0.3

    def _assign(self, q: np.ndarray, faces: list[dict], t: np.ndarray) -> tuple[list[int | None], float]:
        """Each prompt's face after the shift ``t`` (nearest; the highest among faces it lies in), and
        the summed distance outside (unassigned prompts count ``search_radius``)."""
        out, cost = [], 0.0
        for qi in q + t:
            dist = np.array([_outside(qi[None], f)[0] for f in faces]) if faces else np.zeros(0)
            near = [j for j in range(len(faces)) if dist[j] <= self.search_radius]
            if not near:
                out.append(None)
                cost += self.search_radius
                continue
            best = min(near, key=lambda j: (round(dist[j], 0), -faces[j]["h"]))
            out.append(best)
            cost += dist[best]
        return out, cost + self.lam_t * float(t @ t) / self.w_inside

    def _program(self, q, faces, assign, grasp):
        """Solve the convex program for fixed assignments: (t, theta, d, objective)."""
        import cvxpy as cp

        n = len(q)
        qc = q.mean(axis=0)
        t, th, d, s = cp.Variable(2), cp.Variable(), cp.Variable((n, 2)), cp.Variable(n, nonneg=True)
        cons, axis_terms = [], []
        for i, j in enumerate(assign):
            if j is None:
                cons.append(d[i] == 0)
                continue
            f = faces[j]
            qi = q[i] + t + th * (_J @ (q[i] - qc)) + d[i]
            rel = qi - f["c"]
            if f["kind"] == "box":
                u = f["R"].T @ rel
                lim = f["half"] - np.minimum(self.margin, 0.4 * f["half"])
                cons += [u <= lim + s[i], -u <= lim + s[i]]
                if grasp[i]:
                    axis_terms.append(cp.huber(cp.pos(cp.abs(u[1]) - self.axis_dead), self.huber_m))
            else:
                cons.append(cp.norm(rel) <= f["r"] - min(self.margin, 0.4 * f["r"]) + s[i])
                if grasp[i]:
                    axis_terms.append(cp.huber(cp.pos(cp.norm(rel) - self.axis_dead), self.huber_m))
        lam_th = self.lam_turn_deg * (180.0 / math.pi) ** 2
        obj = (self.w_inside * cp.sum(s) + self.lam_t * cp.sum_squares(t) + lam_th * cp.square(th)
               + self.lam_d * cp.sum(cp.norm(d, 2, axis=1)))
        if axis_terms:
            obj = obj + self.w_axis * cp.sum(cp.hstack(axis_terms))
        prob = cp.Problem(cp.Minimize(obj), cons)
        prob.solve(solver=cp.CLARABEL)
        if prob.status not in ("optimal", "optimal_inaccurate"):
            raise RuntimeError(prob.status)
        return np.asarray(t.value), float(th.value), np.asarray(d.value), float(prob.value)

    def correct(self, prompts: list[Prompt], seg) -> Correction:
        """Correct ``prompts`` on the demonstration view segmented as ``seg`` (module docstring)."""
        t0 = time.perf_counter()
        if not prompts:
            return Correction([], status="unassigned", backend=self.name)
        faces = [_face(c) for c in seg.candidates]
        q = np.array([p.p_WE[:2] for p in prompts], dtype=np.float64) * 1e3
        grasp = [p.therblig == Therblig.GRASP for p in prompts]
        # shared shifts to try: none, and each grasp prompt onto each face centre within reach
        tries = [np.zeros(2)] + [f["c"] - q[i] for i in range(len(q)) if grasp[i] for f in faces
                                 if np.linalg.norm(f["c"] - q[i]) <= self.search_radius]
        t_init = min(tries, key=lambda t: self._assign(q, faces, t)[1])
        assign, _ = self._assign(q, faces, t_init)
        status, t, th, d, obj = "ok", np.zeros(2), 0.0, np.zeros_like(q), math.nan
        if all(a is None for a in assign):
            status = "unassigned"
        else:
            for _ in range(3):  # re-assign after the fit until the assignment holds
                try:
                    t, th, d, obj = self._program(q, faces, assign, grasp)
                except Exception as exc:  # noqa: BLE001 - a solver failure leaves the prompts as they were
                    logger.warning("LAP-VC: the convex program failed (%s); prompts left as they were", exc)
                    status, t, th, d = "failed", np.zeros(2), 0.0, np.zeros_like(q)
                    break
                new_assign, _ = self._assign(q + th * ((q - q.mean(axis=0)) @ _J.T) + d, faces, t)
                if new_assign == assign:
                    break
                assign = [a if a is not None else b for a, b in zip(new_assign, assign)]
        q_new = q + t + th * ((q - q.mean(axis=0)) @ _J.T) + d
        return self._result(prompts, seg, q, q_new, d, assign, t, th, status, obj, time.perf_counter() - t0)

    def _result(self, prompts, seg, q, q_new, d, assign, t, th, status, obj, seconds) -> Correction:
        view, X_CW = seg.view, np.linalg.inv(seg.view.X_WC)
        out, points = [], []
        for i, p in enumerate(prompts):
            xy = q_new[i] / 1e3
            p_new = (float(xy[0]), float(xy[1]), p.p_WE[2])
            uv = project_points(view.camera.K, X_CW, np.array(p_new))
            uv0 = project_points(view.camera.K, X_CW, np.array(p.p_WE, dtype=np.float64))  # the given point's
            out.append(replace(p, p_WE=p_new, uv=(float(uv[0]), float(uv[1]))))
            j = assign[i]
            rec = {"segment": p.segment, "frame": p.frame, "therblig": p.therblig.code, "candidate": j,
                   "correction_mm": [float(v) for v in q_new[i] - q[i]],
                   "correction_px": [float(uv[0] - uv0[0]), float(uv[1] - uv0[1])],
                   "own_mm": [float(v) for v in d[i]], "score_before": math.nan, "score_after": math.nan}
            if j is not None:
                c = seg.candidates[j]
                rec["score_before"] = alignment_score(view, seg.plane, q[i] / 1e3, c.height, c.top_mask)
                rec["score_after"] = alignment_score(view, seg.plane, xy, c.height, c.top_mask)
            points.append(rec)
        qc = q.mean(axis=0)
        faces = [_face(c) for c in seg.candidates]
        support = set()
        for i, p in enumerate(prompts):
            if assign[i] is None or np.linalg.norm(t) < 1e-6:
                continue
            need = _need(q[i], faces[assign[i]], p.therblig == Therblig.GRASP, self.margin, self.axis_dead)
            n_need, n_t = float(np.linalg.norm(need)), float(np.linalg.norm(t))
            if n_need >= 3.0 and need @ t >= math.cos(math.radians(45.0)) * n_need * n_t:
                support.add(assign[i])
        return Correction(out, points, (float(t[0]), float(t[1])), float(math.degrees(th)),
                          (float(qc[0]), float(qc[1])), len(support), status, self.name, seconds, obj)


def make_corrector(backend: str = "local", **kw) -> Corrector:
    """``"local"``: :class:`LocalCorrector`; ``"llm"``: the vision-LLM backend
    (:class:`~tbbf_planner.perception.llm_corrector.LLMCorrector`), configured by ``kw`` and the
    environment (:func:`~tbbf_planner.perception.llm_corrector.llm_corrector_from_env`; a
    :class:`~tbbf_planner.errors.ModelError` names what is missing)."""
    if backend == "local":
        return LocalCorrector(**kw)
    if backend == "llm":
        from tbbf_planner.perception.llm_corrector import llm_corrector_from_env

        return llm_corrector_from_env(**kw)
    from tbbf_planner.errors import ValidationError

    raise ValidationError(f"unknown corrector backend {backend!r}", field="corrector", expected="'local' or 'llm'")

