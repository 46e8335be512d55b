"""The trained mask backend: a one-class YOLOv8n-seg instance segmenter on the RGB, geometry from depth.

:class:`YoloBackend` implements :class:`~tbbf_planner.perception.segment.MaskBackend`:

1. the table plane and the height image exactly as the classical backend computes them (RANSAC on
   depth: :meth:`~tbbf_planner.perception.segment.ClassicalBackend.fit_plane`);
2. the network (weights :data:`DEFAULT_WEIGHTS`, trained by :mod:`tbbf_planner.perception.detector_train`
   on the randomised scenes of :mod:`tbbf_planner.perception.detector_data`, which exclude the novel
   tasks' objects) on the RGB at ``imgsz``: instance masks at the image's resolution (``retina_masks``),
   kept at confidence ``conf`` or more;
3. a label image from the masks: each instance's mask grown by ``grow_px`` (the network's masks come from
   a 4x coarser grid), painted lowest confidence first, then the masks themselves painted the same way,
   so an instance keeps its own pixels and the grown margin only fills what no instance claims; then
   cut to the classical foreground (height above the table, or a colour the table has not) where that
   keeps at least half of the instance, so a mask does not spill onto the table;
4. with ``grow``, each instance extended to the classical foreground component (height or colour, cut at
   height edges) it overlaps when no other instance claims that component (under :data:`GROW_OTHERS` of
   it): a long object the network covers only in part (a rolling pin longer than anything it saw in
   training) gets its whole mask back, while touching objects the network splits stay split;
5. with ``classical_fill``, every classical foreground component (height or colour, cut at height edges)
   that no instance covers (under :data:`FILL_COVERED` of its pixels claimed) joins as one more instance:
   what the network missed, the classical backend still offers;
6. per instance, the classical backend's top faces (height plateaus inside the mask), top-face height and
   footprint fitted on the plane at that height, and colour — the same :class:`Candidate` fields.

So the network decides what is one object (touching objects, a sheet on a box, clutter) and depth gives the
metric geometry: "a detector plus classical masks". Needs depth, like the classical backend (a named
error otherwise). ultralytics and torch are imported on the first :meth:`YoloBackend.segment`, never at
import time; a missing weights file is a :class:`~tbbf_planner.errors.ModelError` naming it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tbbf_planner.errors import ModelError
from tbbf_planner.perception.planar import View
from tbbf_planner.perception.segment import ClassicalBackend, Segmentation

__all__ = ["DEFAULT_WEIGHTS", "FILL_COVERED", "GROW_OTHERS", "YoloBackend", "load_model"]

logger = logging.getLogger(__name__)

#: The shipped weights (model card: ``models/perception/README.md``).
DEFAULT_WEIGHTS = Path(__file__).resolve().parents[2] / "models" / "perception" / "yolov8n_seg_object.pt"

#: a classical component less covered than this by the network's instances is added (``classical_fill``)
FILL_COVERED = 0.2
#: another instance holding more than this fraction of a component keeps an instance from growing into it
GROW_OTHERS = 0.05

_MODELS: dict[str, object] = {}


def load_model(weights: str | Path | None = None):
    """The ultralytics model of ``weights`` (default :data:`DEFAULT_WEIGHTS`), cached per path."""
    path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
    if not path.is_file():
        raise ModelError("no such weights file", file=path, field="weights",
                         expected="the YOLO-seg weights models/perception/README.md trains "
                                  "(python -m tbbf_planner.perception.detector_train)")
    key = str(path.resolve())
    if key not in _MODELS:
        from tbbf_planner.perception.detector_train import ultralytics_env

        ultralytics_env()
        from ultralytics import YOLO

        try:
            _MODELS[key] = YOLO(key, task="segment")
        except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is one model error
            raise ModelError(f"cannot load the weights ({exc})", file=path, field="weights",
                             expected="an ultralytics YOLO-seg checkpoint (.pt)") from None
    return _MODELS[key]


@dataclass
class YoloBackend:
    """The trained backend (module docstring). ``threads``: torch CPU threads for inference (None keeps
    torch's setting)."""

    name: str = "yolo"
    weights: str | Path | None = None
    conf: float = 0.25
    iou: float = 0.6
    imgsz: int = 320
    grow_px: int = 3
    threads: int | None = 1
    grow: bool = True
    classical_fill: bool = False
    classical: ClassicalBackend = field(default_factory=ClassicalBackend)

    def instance_masks(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The network's instance masks (N, H, W) bool and confidences (N,) on an RGB image."""
        model = load_model(self.weights)
        if self.threads is not None:
            import torch

            torch.set_num_threads(self.threads)
        res = model.predict(np.ascontiguousarray(rgb[:, :, ::-1]), imgsz=self.imgsz, conf=self.conf, iou=self.iou,
                            retina_masks=True, device="cpu", verbose=False)[0]
        if res.masks is None or len(res.masks) == 0:
            return np.zeros((0, *rgb.shape[:2]), bool), np.zeros(0)
        masks = res.masks.data.cpu().numpy() > 0.5
        if masks.shape[1:] != rgb.shape[:2]:
            raise ModelError(f"the network's masks are {masks.shape[2]}x{masks.shape[1]} px", file=self.weights,
                             field="masks", expected=f"masks of the image's size {rgb.shape[1]}x{rgb.shape[0]}")
        return masks, res.boxes.conf.cpu().numpy().astype(np.float64)

    def segment(self, view: View, *, file: str | None = None) -> Segmentation:
        """Segment ``view`` (module docstring); :class:`~tbbf_planner.errors.ValidationError` for unusable
        images, :class:`~tbbf_planner.errors.ModelError` for missing weights."""
        cl = self.classical
        view, plane, height = cl.height_image(view, file=file)
        masks, conf = self.instance_masks(view.rgb)
        fg, ab = cl._foreground(view.rgb, height, getattr(view, "robot_mask", None))  # (robot self-filter)
        labels = self._labels(masks, conf, fg)
        if self.grow or self.classical_fill:
            comps = cl._components(fg, height)
            if self.grow:
                labels = _grow(labels, comps)
            if self.classical_fill:
                labels = self._fill(labels, comps)
        cands = []
        for k in range(1, int(labels.max()) + 1):
            if int((labels == k).sum()) < cl.min_area_px:
                continue
            for c in cl._candidates(view, plane, height, labels, k):
                c.color_ab = tuple(float(v) for v in ab[c.top_mask].mean(axis=0))
                cands.append(c)
        cands.sort(key=lambda c: -c.area_px)
        for i, c in enumerate(cands):
            c.index = i
        logger.debug("yolo: %d instances, %d candidates", len(masks), len(cands))
        return Segmentation(view, plane, height, cands, self.name)

    def _fill(self, labels: np.ndarray, comps: np.ndarray) -> np.ndarray:
        """``labels`` with each classical component that the instances leave uncovered added (step 4)."""
        n = int(labels.max())
        counts = np.bincount(comps.ravel(), minlength=int(comps.max()) + 1)
        claimed = np.bincount(comps.ravel(), weights=(labels > 0).ravel(), minlength=len(counts))
        for k in np.flatnonzero(counts >= self.classical.min_area_px):
            if k and claimed[k] < FILL_COVERED * counts[k]:
                n += 1
                labels[(comps == k) & (labels == 0)] = n
        return labels

    def _labels(self, masks: np.ndarray, conf: np.ndarray, fg: np.ndarray) -> np.ndarray:
        """int32 (H, W): 0 none, k the k-th instance (step 3 of the module docstring)."""
        import cv2

        labels = np.zeros(fg.shape, np.int32)
        order = np.argsort(conf, kind="stable")  # lowest first: the most confident is painted last
        if self.grow_px > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.grow_px + 1, 2 * self.grow_px + 1))
            for k in order:
                labels[cv2.dilate(masks[k].astype(np.uint8), kernel) > 0] = k + 1
        for k in order:
            labels[masks[k]] = k + 1
        for k in order:
            own = labels == k + 1
            cut = own & fg
            if cut.sum() >= 0.5 * masks[k].sum():
                labels[own & ~fg] = 0
            else:  # the foreground misses it (a sheet the table's colour): the network's own mask
                labels[own & ~masks[k]] = 0
        return labels


def _grow(labels: np.ndarray, comps: np.ndarray) -> np.ndarray:
    """``labels`` with each instance grown over the unclaimed pixels of a component only it holds (step 4)."""
    n_comp, n_inst = int(comps.max()) + 1, int(labels.max()) + 1
    if n_comp < 2 or n_inst < 2:
        return labels
    joint = np.bincount(comps.ravel() * n_inst + labels.ravel(), minlength=n_comp * n_inst).reshape(n_comp, n_inst)
    for k in range(1, n_comp):
        held = joint[k, 1:]
        if held.sum() == 0:
            continue
        j = int(np.argmax(held))
        if (held.sum() - held[j]) <= GROW_OTHERS * joint[k].sum():
            labels[(comps == k) & (labels == 0)] = j + 1
    return labels
