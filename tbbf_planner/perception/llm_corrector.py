"""LAP-VC through a vision LLM (the paper's GPT-4 corrector): an optional backend, never the default.

The request follows the OpenAI chat-completions protocol, which most model servers speak (OpenAI,
vLLM, llama.cpp's server, Ollama's OpenAI endpoint):

    POST {endpoint}/chat/completions
    {"model": MODEL, "temperature": 0, "seed": 0, "response_format": {"type": "json_object"},
     "messages": [{"role": "system", "content": PROMPT},
                  {"role": "user", "content": [
                      {"type": "text", "text": "{\"image_size\": [W, H], \"points\": [{\"id\": 0, ...}]}"},
                      {"type": "image_url", "image_url": {"url": "data:image/png;base64,..."}}]}]}

The image is the demonstration's RGB image with every prompt drawn on it as a numbered ring; the text gives
each prompt's id, therblig and pixel (u, v). The model answers, in ``choices[0].message.content``, a JSON
object ``{"points": [{"id": 0, "u": 412.5, "v": 230.0}, ...]}``: every prompt once, the pixel it should be
at. Each answered pixel is mapped back to the table through the calibrated camera, on the horizontal plane
of the prompt's own height (the keyframe's TCP height), so only x and y move, as with
:class:`~tbbf_planner.perception.correct.LocalCorrector`.

Nothing is guessed: an unreachable server, an HTTP error, an answer that is not that JSON, a prompt
missing or repeated, a pixel outside the image or a move longer than ``max_move_mm`` is a
:class:`~tbbf_planner.errors.ModelError` naming the endpoint and the field. No model can be reached from
this project's machines and none ships with it; the tests exercise the protocol against a local test server.

Configuration (arguments, or environment variables for the CLI and problem files): ``endpoint``
(``TBBF_LLM_ENDPOINT``, e.g. ``http://localhost:8000/v1``), ``model`` (``TBBF_LLM_MODEL``), an optional
``prompt_file`` (``TBBF_LLM_PROMPT_FILE``; default :data:`DEFAULT_PROMPT`), the key's variable
``api_key_env`` (``TBBF_LLM_API_KEY_ENV``, default ``OPENAI_API_KEY``; no key, no ``Authorization``
header) and ``timeout_s`` (``TBBF_LLM_TIMEOUT_S``, 60).
"""

from __future__ import annotations

import base64
import json
import logging
import math
import os
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tbbf_planner.camera import backproject_to_plane, project_points
from tbbf_planner.errors import ModelError
from tbbf_planner.perception.correct import Correction, _face, _outside, alignment_score
from tbbf_planner.perception.prompts import Prompt

logger = logging.getLogger(__name__)

__all__ = ["DEFAULT_PROMPT", "ENV", "LLMCorrector", "llm_corrector_from_env"]

#: the system prompt sent when no ``prompt_file`` is configured
DEFAULT_PROMPT = (
    "You correct keyframe points of a robot demonstration. The image shows a table top seen by a calibrated "
    "camera; each numbered ring marks where the robot's tool centre point was at a Grasp (G), Use (U) or "
    "Release (RL) keyframe, projected into the image. A point can be off: the camera calibration may shift "
    "every point the same way, or one grasp may be off its object's axis. Move each point onto the object it "
    "belongs to: a Grasp onto the middle of the grasped object's top face, across its long axis; a Use or "
    "Release onto the object the tool acts on or is put down on. Leave a point that is already right where "
    "it is. Answer only a JSON object {\"points\": [{\"id\": <id>, \"u\": <pixel column>, \"v\": <pixel row>}]} "
    "with every id exactly once.")

#: the environment variables :func:`llm_corrector_from_env` reads, by argument
ENV = {"endpoint": "TBBF_LLM_ENDPOINT", "model": "TBBF_LLM_MODEL", "prompt_file": "TBBF_LLM_PROMPT_FILE",
       "api_key_env": "TBBF_LLM_API_KEY_ENV", "timeout_s": "TBBF_LLM_TIMEOUT_S"}


@dataclass
class LLMCorrector:
    """A vision-LLM corrector behind an OpenAI-compatible ``endpoint`` (module docstring).

    Attributes:
        endpoint: the API's base URL (``.../v1``); ``/chat/completions`` is appended.
        model: the model's name on that server.
        prompt_file: a text file with the system prompt (None: :data:`DEFAULT_PROMPT`).
        api_key_env: the environment variable holding the API key (unset: no key sent).
        timeout_s: s, the request's timeout.
        max_move_mm: the longest move accepted for one point on the table (a longer one is an error).
        search_radius_mm: how far from a corrected point its candidate object (for the record's
            alignment score) may lie.
    """

    endpoint: str | None = None
    model: str | None = None
    prompt_file: str | None = None
    api_key_env: str = "OPENAI_API_KEY"
    timeout_s: float = 60.0
    max_move_mm: float = 100.0
    search_radius_mm: float = 80.0
    name: str = "llm"

    def __post_init__(self) -> None:
        missing = [k for k in ("endpoint", "model") if not getattr(self, k)]
        if missing:
            raise ModelError(f"the vision-LLM corrector has no {' and no '.join(missing)}", field="corrector",
                             expected=f"an OpenAI-compatible endpoint and a vision model (arguments, or "
                                      f"{', '.join(ENV[k] for k in missing)}); or backend 'local'")
        if self.prompt_file is not None and not Path(self.prompt_file).is_file():
            raise ModelError(f"the prompt file {self.prompt_file} does not exist", file=str(self.prompt_file),
                             field="corrector.prompt_file", expected="a text file with the system prompt")

    # ------------------------------------------------------------------ the request
    def request_body(self, prompts: list[Prompt], view) -> dict:
        """The chat-completions request for ``prompts`` on ``view`` (the demonstration's image)."""
        h, w = view.rgb.shape[:2]
        uv = _pixels(prompts, view)
        text = json.dumps({"image_size": [int(w), int(h)],
                           "points": [{"id": i, "therblig": p.therblig.code, "u": round(float(uv[i, 0]), 2),
                                       "v": round(float(uv[i, 1]), 2)} for i, p in enumerate(prompts)]})
        system = Path(self.prompt_file).read_text() if self.prompt_file else DEFAULT_PROMPT
        url = "data:image/png;base64," + base64.b64encode(_marked_png(view.rgb, prompts, uv)).decode("ascii")
        return {"model": self.model, "temperature": 0, "seed": 0, "response_format": {"type": "json_object"},
                "messages": [{"role": "system", "content": system},
                             {"role": "user", "content": [{"type": "text", "text": text},
                                                          {"type": "image_url", "image_url": {"url": url}}]}]}

    def _post(self, body: dict) -> dict:
        url = self.endpoint.rstrip("/") + "/chat/completions"
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env) if self.api_key_env else None
        if key:
            headers["Authorization"] = f"Bearer {key}"
        req = urllib.request.Request(url, json.dumps(body).encode(), headers, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:  # noqa: S310 - a configured URL
                raw = resp.read()
        except urllib.error.HTTPError as e:
            detail = e.read()[:300].decode("utf-8", "replace")
            raise ModelError(f"the vision-LLM server answered HTTP {e.code}: {detail}", file=url,
                             field="corrector.endpoint", expected="HTTP 200 with a chat completion") from None
        except (urllib.error.URLError, OSError) as e:
            raise ModelError(f"the vision-LLM server cannot be reached ({getattr(e, 'reason', e)})", file=url,
                             field="corrector.endpoint", expected="a reachable OpenAI-compatible server") from None
        try:
            return json.loads(raw)
        except ValueError:
            raise ModelError("the vision-LLM server's answer is not JSON", file=url, field="response",
                             expected="a chat-completion JSON object") from None

    # ------------------------------------------------------------------ the answer
    def answered_pixels(self, answer: dict, n: int, size: tuple[int, int]) -> np.ndarray:
        """``(n, 2)`` pixels (u, v) from a chat-completion ``answer`` for ``n`` prompts on an image of
        ``size`` (W, H) (module docstring); a ModelError names what is wrong."""
        url = self.endpoint.rstrip("/") + "/chat/completions"
        try:
            content = answer["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise ModelError("the answer has no message", file=url, field="choices[0].message.content",
                             expected="a chat completion with one message") from None
        text = str(content).strip()
        if text.startswith("```"):  # a fenced block: its body
            text = text.strip("`").removeprefix("json").strip()
        try:
            pts = json.loads(text)["points"]
            if not isinstance(pts, list):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            raise ModelError(f"the model's message is not the points object: {text[:200]!r}", file=url,
                             field="choices[0].message.content",
                             expected='{"points": [{"id": int, "u": float, "v": float}, ...]}') from None
        uv = np.full((n, 2), np.nan)
        for j, p in enumerate(pts):
            fld = f"content.points[{j}]"
            try:
                i, u, v = int(p["id"]), float(p["u"]), float(p["v"])
            except (KeyError, TypeError, ValueError):
                raise ModelError(f"point {p!r} is not an id with a pixel", file=url, field=fld,
                                 expected='{"id": int, "u": float, "v": float}') from None
            if not 0 <= i < n or not np.isnan(uv[i, 0]):
                raise ModelError(f"point id {i} is {'repeated' if 0 <= i < n else 'unknown'}", file=url,
                                 field=fld, expected=f"every id 0..{n - 1} exactly once")
            if not (math.isfinite(u) and math.isfinite(v) and 0 <= u < size[0] and 0 <= v < size[1]):
                raise ModelError(f"point {i} at pixel ({u}, {v}) is outside the image", file=url, field=fld,
                                 expected=f"0 <= u < {size[0]}, 0 <= v < {size[1]}")
            uv[i] = (u, v)
        if np.isnan(uv[:, 0]).any():
            raise ModelError(f"the answer has no point for ids {np.flatnonzero(np.isnan(uv[:, 0])).tolist()}",
                             file=url, field="content.points", expected=f"every id 0..{n - 1} exactly once")
        return uv

    def correct(self, prompts: list[Prompt], seg) -> Correction:
        """Ask the model to correct ``prompts`` on the demonstration view of ``seg`` (module docstring)."""
        t0 = time.perf_counter()
        if not prompts:
            return Correction([], status="unassigned", backend=self.name)
        view = seg.view
        h, w = view.rgb.shape[:2]
        uv = self.answered_pixels(self._post(self.request_body(prompts, view)), len(prompts), (w, h))
        out, points, moves = [], [], []
        faces = [_face(c) for c in seg.candidates]
        X_CW = np.linalg.inv(view.X_WC)
        for i, p in enumerate(prompts):
            xyz = backproject_to_plane(view.camera.K, view.X_WC, uv[i], p.p_WE[2])
            if not np.isfinite(xyz).all():
                raise ModelError(f"point {i}'s pixel {uv[i].tolist()} does not meet the table",
                                 field=f"content.points[{i}]", expected="a pixel on the table")
            move = (xyz[:2] - np.asarray(p.p_WE[:2])) * 1e3
            if float(np.hypot(*move)) > self.max_move_mm:
                raise ModelError(f"point {i} ({p.therblig.code}, frame {p.frame}) moves {np.hypot(*move):.0f} mm",
                                 field=f"content.points[{i}]", expected=f"a move of at most {self.max_move_mm:g} mm")
            uv0 = project_points(view.camera.K, X_CW, np.asarray(p.p_WE, dtype=np.float64))
            out.append(replace(p, p_WE=(float(xyz[0]), float(xyz[1]), p.p_WE[2]), uv=(float(uv[i, 0]), float(uv[i, 1]))))
            points.append(self._record(p, seg, faces, xyz, move, uv[i] - uv0))
            moves.append(move)
        m = np.mean(moves, axis=0)
        q = np.array([p.p_WE[:2] for p in prompts]) * 1e3
        logger.info("LAP-VC (%s, %s): %d points, mean move %.1f mm", self.name, self.model, len(prompts),
                    float(np.hypot(*m)))
        return Correction(out, points, (float(m[0]), float(m[1])), 0.0, (float(q[:, 0].mean()), float(q[:, 1].mean())),
                          0, "ok", self.name, time.perf_counter() - t0)

    def _record(self, p: Prompt, seg, faces, xyz, move, move_px) -> dict:
        """One point's record (as :class:`~tbbf_planner.perception.correct.Correction` describes): its
        candidate is the nearest top face to the corrected point within ``search_radius_mm``."""
        q = xyz[:2] * 1e3
        dist = [float(_outside(q[None], f)[0]) for f in faces]
        j = int(np.argmin(dist)) if dist and min(dist) <= self.search_radius_mm else None
        rec = {"segment": p.segment, "frame": p.frame, "therblig": p.therblig.code, "candidate": j,
               "correction_mm": [float(v) for v in move], "correction_px": [float(v) for v in move_px],
               "own_mm": [float(v) for v in move], "score_before": math.nan, "score_after": math.nan}
        if j is not None:
            c = seg.candidates[j]
            rec["score_before"] = alignment_score(seg.view, seg.plane, np.asarray(p.p_WE[:2]), c.height, c.top_mask)
            rec["score_after"] = alignment_score(seg.view, seg.plane, xyz[:2], c.height, c.top_mask)
        return rec


def _pixels(prompts: list[Prompt], view) -> np.ndarray:
    """``(n, 2)`` pixels of the prompts' TCP points in ``view``, projected through its calibrated camera.

    Raises:
        ModelError: a point projects behind the camera (nothing to show the model)."""
    uv = project_points(view.camera.K, np.linalg.inv(view.X_WC), np.array([p.p_WE for p in prompts], float))
    bad = np.flatnonzero(~np.isfinite(uv).all(axis=1))
    if bad.size:
        p = prompts[int(bad[0])]
        raise ModelError(f"the {p.therblig.code} keyframe at frame {p.frame} is behind the camera",
                         frame=p.frame, field="prompts", expected="keyframes the demonstration's camera sees")
    return uv


def _marked_png(rgb: np.ndarray, prompts: list[Prompt], uv: np.ndarray) -> bytes:
    """``rgb`` with each prompt drawn at its pixel ``uv[i]`` as a numbered ring, PNG-encoded."""
    import cv2

    img = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)
    for i, p in enumerate(prompts):
        c = (int(round(uv[i, 0])), int(round(uv[i, 1])))
        cv2.circle(img, c, 7, (0, 0, 255), 2)
        cv2.putText(img, f"{i}{p.therblig.code}", (c[0] + 9, c[1] - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 255), 1, cv2.LINE_AA)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ModelError("the demonstration image could not be encoded", field="demo.image", expected="uint8 RGB")
    return buf.tobytes()


def llm_corrector_from_env(**kw) -> LLMCorrector:
    """An :class:`LLMCorrector` from ``kw``, the rest from the environment variables :data:`ENV`."""
    for k, var in ENV.items():
        if k not in kw and os.environ.get(var):
            kw[k] = float(os.environ[var]) if k == "timeout_s" else os.environ[var]
    return LLMCorrector(**kw)
