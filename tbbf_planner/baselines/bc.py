"""Behaviour cloning (the paper's BC rows): a shallow CNN policy on the scene image and the robot state that
predicts the next joint target and the gripper command, rolled out closed loop.

The policy (:func:`make_policy`, torch):

* **image**: the scene's RGB-D camera image before the task, downsampled to :data:`IMAGE_WH` (96 x 72):
  RGB in [0, 1] and the depth as ``(z - 1 m) / 0.3 m`` (no reading: 0), 4 channels
  (:func:`image_features`). Three convolutions (16, 32, 32 channels; strides 2, 2, 1) and a spatial
  softmax give 32 image keypoints (x, y) - where in the image each feature is strongest;
* **state**: the joint angles (normalised by the training set's mean and spread), the gripper (1 closed,
  0 open) and the phase ``u`` = frame / (frames - 1) with its Fourier features ``sin, cos(2^k pi u)``,
  k < :data:`PHASE_FREQS` (:func:`policy_state`; so the network can tell one second of the task from the
  next);
* **output**: the next joint target ``q[f + 1]`` (7, normalised as the input joints) and the logit of the
  gripper being closed at the next frame (1). An MLP (256, 256) on the keypoints and the state.

The rollout (:func:`rollout`) starts from the trial's start configuration with the gripper open, feeds the
policy its own predicted state each frame (kinematic: the next state is the predicted target, clipped to
the joint range; no rate limit: the retiming slows what moves too fast) for the demonstration's number of
frames (10 Hz), and closes / opens the gripper where the thresholded gripper output changes.
:func:`plan_bc` lays that rollout on the knots of the problem's retargeting plan (the same frames,
segments and plan record as every baseline, :func:`tbbf_planner.baselines.common.knot_path`) with the
policy's own gripper events, read at the segments' ends (where the retiming times every gripper event):
a close names the object whose hull is nearest the TCP in the scene the image shows, an open the held
object. The policy commands no force (zero contact wrench). Whether it did
the task is the simulation's verdict, as for every method.

The image it sees is the new scene rendered as a camera would take it (:func:`scene_image`): the true
scene where the problem knows it (a perceived problem), otherwise the problem's new scene, under a
new-scene lighting seeded from the demonstration's seed - the policy gets pixels, not the registration.

The four methods (:data:`VARIANTS`): ``bc_st1`` / ``bc_st100`` one policy per task trained on 1 / 100
demonstrations of that task; ``bc_mt1`` / ``bc_mt100`` one policy trained on 1 / 100 demonstrations of
each of the five novel tasks. Checkpoints (:func:`checkpoint_path`) are made by
:mod:`tbbf_planner.baselines.bc_train`; see ``models/baselines/README.md``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tbbf_planner.errors import ModelError, ValidationError

if TYPE_CHECKING:
    from tbbf_planner.baselines.common import BaselineOutcome
    from tbbf_planner.scene import Scene
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["VARIANTS", "IMAGE_WH", "MODEL_DIR", "BCRollout", "checkpoint_path", "image_features",
           "policy_state", "make_policy", "load_policy", "rollout", "plan_bc", "scene_image", "gripper_labels"]

log = logging.getLogger(__name__)

#: method name -> (``st`` one policy per task | ``mt`` one for the five novel tasks, demonstrations per task)
VARIANTS: dict[str, tuple[str, int]] = {"bc_st1": ("st", 1), "bc_st100": ("st", 100), "bc_mt1": ("mt", 1),
                                        "bc_mt100": ("mt", 100)}
#: (width, height) px of the policy's image
IMAGE_WH = (96, 72)
#: the Fourier features of the phase: frequencies 2^k pi, k < PHASE_FREQS
PHASE_FREQS = 6
#: the state vector's length: q (7), gripper, phase, its sines and cosines
STATE_DIM = 9 + 2 * PHASE_FREQS
#: where the shipped checkpoints lie
MODEL_DIR = Path(__file__).resolve().parents[2] / "models" / "baselines"
TRAIN_COMMAND = "python -m tbbf_planner.baselines.bc_train --tasks T --demos K -o models/baselines/"


def checkpoint_path(method: str, task: str | None, model_dir: str | Path | None = None) -> Path:
    """The checkpoint of ``method`` (:data:`VARIANTS`) for ``task``: ``bc_stK_TASK.pt`` (single task) or
    ``bc_mtK.pt`` (multi-task) in ``model_dir`` (default :data:`MODEL_DIR`)."""
    if method not in VARIANTS:
        raise ValidationError(f"unknown behaviour-cloning method {method!r}", field="method",
                              expected=f"one of {list(VARIANTS)}")
    kind, k = VARIANTS[method]
    d = MODEL_DIR if model_dir is None else Path(model_dir)
    if kind == "mt":
        return d / f"bc_mt{k}.pt"
    if not task:
        raise ValidationError("no task to pick the single-task policy by", field="demo.meta.task",
                              expected="the demonstration's task name")
    return d / f"bc_st{k}_{task}.pt"


def image_features(rgb: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
    """``(4, H, W)`` float32 of :data:`IMAGE_WH` from an RGB image ``(h, w, 3)`` uint8 and its depth
    ``(h, w)`` m (NaN: no reading; None: a zero channel)."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValidationError(f"image shape {rgb.shape}", field="image", expected="(H, W, 3) RGB")
    w, h = IMAGE_WH
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    out = np.zeros((4, h, w), np.float32)
    out[:3] = small.transpose(2, 0, 1)
    if depth is not None:
        d = np.asarray(depth, np.float32)
        if d.shape != rgb.shape[:2]:
            raise ValidationError(f"depth shape {d.shape}", field="depth", expected=f"{rgb.shape[:2]}")
        valid = np.isfinite(d)
        dn = np.where(valid, (d - 1.0) / 0.3, 0.0).astype(np.float32)
        # area-average over valid readings only
        num = cv2.resize(dn * valid, (w, h), interpolation=cv2.INTER_AREA)
        den = cv2.resize(valid.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        out[3] = np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)
    return out


def policy_state(q: np.ndarray, gripper: np.ndarray, phase: np.ndarray, q_mean: np.ndarray,
                 q_std: np.ndarray) -> np.ndarray:
    """``(..., STATE_DIM)`` float32: normalised joints, gripper (0/1), phase in [0, 1] and its Fourier
    features."""
    q = (np.asarray(q, np.float32) - q_mean) / q_std
    u = np.asarray(phase, np.float32)[..., None]
    w = (np.pi * 2.0 ** np.arange(PHASE_FREQS)).astype(np.float32)
    g = np.broadcast_to(np.asarray(gripper, np.float32)[..., None], u.shape)
    return np.concatenate([q, g, u, np.sin(u * w), np.cos(u * w)], axis=-1).astype(np.float32)


def gripper_labels(demo) -> np.ndarray:
    """``(n,)`` bool: whether the gripper is closed at each frame of ``demo`` - from the end of each Grasp
    segment to the end of the following Release (the planner's gripper events)."""
    from tbbf_planner.therbligs import Therblig

    g = np.zeros(demo.n_frames, bool)
    closed_at = None
    for s in demo.segments:
        if s.therblig is Therblig.GRASP:
            closed_at = s.stop
        elif s.therblig is Therblig.RELEASE and closed_at is not None:
            g[closed_at:s.stop] = True
            closed_at = None
    if closed_at is not None:
        g[closed_at:] = True
    return g


def make_policy(n_keypoints: int = 32, hidden: int = 256):
    """A new policy network (torch ``nn.Module``): ``forward(image (B, 4, 72, 96), state (B, STATE_DIM)) -> (B, 8)``
    (7 normalised next joint targets, 1 gripper logit); ``encode(image)`` and ``head(keys, state)``
    split it so a rollout encodes its one image once."""
    import torch
    from torch import nn

    class SpatialSoftmax(nn.Module):
        def forward(self, x):  # (B, C, H, W) -> (B, 2C): expected (x, y) in [-1, 1] of each channel
            b, c, h, w = x.shape
            p = torch.softmax(x.reshape(b, c, h * w), dim=-1).reshape(b, c, h, w)
            ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype)
            xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype)
            return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=1)

    class BCPolicy(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.conv = nn.Sequential(nn.Conv2d(4, 16, 5, stride=2, padding=2), nn.ReLU(),
                                      nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
                                      nn.Conv2d(32, n_keypoints, 3, stride=1, padding=1), SpatialSoftmax())
            self.mlp = nn.Sequential(nn.Linear(2 * n_keypoints + STATE_DIM, hidden), nn.ReLU(),
                                     nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 8))

        def encode(self, image):
            return self.conv(image)

        def head(self, keys, state):
            return self.mlp(torch.cat([keys, state], dim=-1))

        def forward(self, image, state):
            return self.head(self.encode(image), state)

    return BCPolicy()


@dataclass(frozen=True, eq=False)
class LoadedPolicy:
    """A trained policy (``net``, eval mode) with its normalisation and its checkpoint's record."""

    net: Any
    q_mean: np.ndarray
    q_std: np.ndarray
    meta: dict
    file: Path


def load_policy(file: str | Path) -> LoadedPolicy:
    """The policy of checkpoint ``file`` (written by :mod:`tbbf_planner.baselines.bc_train`).

    Raises:
        ModelError: the file is missing or not a behaviour-cloning checkpoint."""
    file = Path(file)
    if not file.is_file():
        raise ModelError(f"behaviour-cloning checkpoint missing (train it: {TRAIN_COMMAND})", file=file,
                         expected="a checkpoint of models/baselines/README.md")
    import torch

    try:
        ck = torch.load(file, map_location="cpu", weights_only=True)
        net = make_policy(int(ck["meta"]["n_keypoints"]), int(ck["meta"]["hidden"]))
        net.load_state_dict(ck["state_dict"])
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the same named error
        raise ModelError(f"not a behaviour-cloning checkpoint: {exc}", file=file,
                         expected="state_dict, q_mean, q_std, meta (bc_train)") from exc
    net.eval()
    return LoadedPolicy(net, np.asarray(ck["q_mean"], np.float32), np.asarray(ck["q_std"], np.float32),
                        dict(ck["meta"]), file)


@dataclass(frozen=True, eq=False)
class BCRollout:
    """A closed-loop rollout: joints ``q (n, 7)`` and gripper ``closed (n,)`` per frame (10 Hz)."""

    q: np.ndarray
    closed: np.ndarray


def rollout(policy: LoadedPolicy, image: np.ndarray, q0: np.ndarray, n_frames: int, q_min: np.ndarray,
            q_max: np.ndarray) -> BCRollout:
    """Roll ``policy`` out from ``q0`` (gripper open) on its own predicted states for ``n_frames`` frames;
    ``image`` is :func:`image_features`' ``(4, H, W)``. Deterministic."""
    import torch

    if n_frames < 2:
        raise ValidationError(f"{n_frames} frames", field="n_frames", expected=">= 2")
    Q = np.zeros((n_frames, 7))
    G = np.zeros(n_frames, bool)
    Q[0] = np.asarray(q0, float)
    with torch.no_grad():
        keys = policy.net.encode(torch.from_numpy(np.asarray(image, np.float32))[None])
        for f in range(n_frames - 1):
            s = policy_state(Q[f], float(G[f]), f / (n_frames - 1), policy.q_mean, policy.q_std)
            out = policy.net.head(keys, torch.from_numpy(s)[None])[0].numpy().astype(float)
            Q[f + 1] = np.clip(policy.q_mean + policy.q_std * out[:7], q_min, q_max)
            G[f + 1] = out[7] > 0.0
    return BCRollout(Q, G)


def scene_image(problem: TransferProblem) -> tuple[np.ndarray, Scene]:
    """The policy's image of ``problem``'s new scene (module docstring) and the scene it shows."""
    from tbbf_planner.perception.scene_image import render_new_scene
    from tbbf_planner.pipeline import new_scene_of

    scene = problem.true_scene if problem.true_scene is not None else new_scene_of(problem)
    seed = int(problem.demo.meta.get("seed", 0) or 0)
    shot = render_new_scene(scene, np.random.default_rng(np.random.SeedSequence([seed, 0xBC])))
    return image_features(shot.rgb, shot.depth), scene


def _nearest_object(scene: Scene, p: np.ndarray) -> tuple[str, float]:
    """The object of ``scene`` whose hull points lie nearest ``p`` (W) and that distance (m)."""
    best, dist = "", float("inf")
    for o in scene.objects:
        pts = o.spec.hull_points_O() @ np.asarray(o.X_WO)[:3, :3].T + np.asarray(o.X_WO)[:3, 3]
        d = float(np.linalg.norm(pts - p, axis=1).min())
        if d < dist:
            best, dist = o.name, d
    return best, dist


def _events(ro: BCRollout, plan, scene: Scene, kin) -> tuple[list, list[dict]]:
    """The rollout's gripper as knot events ``(knot, action, object)`` and their record.

    The retiming times a gripper event at the end of the segment it falls in, one per segment
    (:func:`tbbf_planner.timing.segments.events_by_segment`), so the policy's gripper is read at each
    segment's last knot: where it differs from the previous segment's end, an event there (a flicker
    inside a segment is none). A close names the object nearest the TCP at that knot."""
    from tbbf_planner.trajectory import GripperEvent

    events, record, held = [], [], None
    for seg in plan.knot_segments:
        k = int(seg.stop - 1)
        f = int(plan.frames[k])
        if ro.closed[f] and held is None:
            obj, d = _nearest_object(scene, kin.fk(ro.q[f])[:3, 3])
            if not obj:
                continue
            events.append(GripperEvent(k, "close", obj))
            record.append({"frame": f, "knot": k, "action": "close", "object": obj, "distance_m": d})
            held = obj
        elif not ro.closed[f] and held is not None:
            events.append(GripperEvent(k, "open", held))
            record.append({"frame": f, "knot": k, "action": "open", "object": held})
            held = None
    return events, record


def plan_bc(problem: TransferProblem, method: str, *, model_dir: str | Path | None = None,
            kin=None) -> BaselineOutcome:
    """The behaviour-cloning policy ``method`` (:data:`VARIANTS`) rolled out on ``problem``: its joint path.

    Raises:
        ModelError: the method's checkpoint for the problem's task is missing or unreadable.
        ValidationError: an unknown method, or a problem whose demonstration names no task (single task).
    """
    from tbbf_planner.baselines.common import BaselineOutcome, knot_path
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.retarget import build_plan

    t0 = time.perf_counter()
    task = problem.demo.meta.get("task")
    policy = load_policy(checkpoint_path(method, task, model_dir))
    if VARIANTS[method][0] == "mt" and task not in policy.meta.get("tasks", []):
        log.warning("%s: task %r is not among the policy's training tasks %s", method, task, policy.meta.get("tasks"))
    lim = problem.panda_limits()
    kin = PandaKinematics(limits=lim) if kin is None else kin
    image, scene = scene_image(problem)
    demo = problem.demo
    ro = rollout(policy, image, demo.q[0], demo.n_frames, lim.q_min, lim.q_max)
    plan = build_plan(problem)
    events, record = _events(ro, plan, scene, kin)
    path = knot_path(problem, plan, ro.q[plan.frames], method, wrench_W=np.zeros((plan.n, 6)),
                     extra_meta={"bc_checkpoint": policy.file.name, "bc_events": record})
    path = replace(path, events=tuple(events)).validate()
    closes = sum(1 for e in events if e.action == "close")
    stats = {"method": method, "knots": plan.n, "frames": int(demo.n_frames), "closes": closes,
             "opens": len(events) - closes, "checkpoint": policy.file.name, "plan_time_s": time.perf_counter() - t0}
    msg = f"{method}: policy rolled out for {demo.n_frames} frames, {closes} grasp(s), {plan.n} knots"
    return BaselineOutcome(method, True, path, msg, [], stats)
