"""Datasets for therblig segmentation: loading, the 60/20/20 split by demonstration, features, normalisation.

Input contract: the 26 raw :data:`~tbbf_planner.demo.STATE_FEATURES` of a demonstration. The network
sees them together with derived features that do not depend on where the objects lie
(:data:`DERIVED_FEATURES`), because absolute joint angles and TCP positions change with every layout
while speeds, force magnitudes and relative height describe the motion itself:

* ``dq_norm`` — ‖dq‖, rad/s;
* ``v_E_x..z``, ``v_E_norm`` — TCP linear velocity from the central difference of ``p_WE``, m/s;
* ``w_E_norm`` — TCP angular speed from the difference of the rotation vector, rad/s;
* ``z_rel`` — TCP height above the lowest height of this demonstration, m;
* ``force_norm``, ``torque_norm`` — ‖f‖ N and ‖τ‖ N·m;
* ``force_rate`` — ‖df/dt‖ from the central difference of the wrist force, N/s;
* ``force_z_dev`` — wrist force along E's z minus its median over the demonstration (removes
  most of the slow sensor offset), N;
* ``turn_win``, ``move_win`` — rotation angle (rad) and displacement (m) of the TCP between the
  frames half a second before and after (a 1-s window, clamped at the ends);
* ``turn_ratio`` — ``log((L·turn_win + ε) / (move_win + ε))`` with L = 0.1 m, ε = 2 mm: positive
  while the hand turns a held object in place, negative while it carries it; it needs no contact
  force and no payload weight, so it also describes Use steps of light objects without contact.

Every feature is standardised with the mean and standard deviation of the TRAINING split
(:class:`Normalizer`), which is saved in the checkpoint.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tbbf_planner.demo import DQ, FORCE_E, NUM_FEATURES, P_WE, RVEC_WE, STATE_FEATURES, TORQUE_E, Demonstration
from tbbf_planner.errors import ValidationError

__all__ = ["DERIVED_FEATURES", "FEATURE_NAMES", "FEATURE_SETS", "feature_columns", "features", "Normalizer",
           "SplitDataset", "item_from_demo", "load_folder",
           "split_by_demonstration"]

logger = logging.getLogger(__name__)

DERIVED_FEATURES: tuple[str, ...] = ("dq_norm", "v_E_x", "v_E_y", "v_E_z", "v_E_norm", "w_E_norm", "z_rel",
                                     "force_norm", "torque_norm", "force_rate", "force_z_dev",
                                     "turn_win", "move_win", "turn_ratio")
#: Half-width of the window of ``turn_win`` / ``move_win`` in seconds, and the constants of ``turn_ratio``.
TURN_HALF_WINDOW_S = 0.5
TURN_LENGTH_M = 0.1
TURN_EPS_M = 0.002
#: Names of the columns the networks see: the 26 raw features, then the derived ones.
FEATURE_NAMES: tuple[str, ...] = STATE_FEATURES + DERIVED_FEATURES

#: Named subsets of :data:`FEATURE_NAMES` a network may be trained on. ``invariant`` drops the absolute
#: joint angles, TCP position and TCP orientation (they change with every layout and let a network
#: recognise the TASK instead of the motion) and keeps joint speeds, the wrist wrench (in the TCP frame)
#: and the derived features. ``invariant`` is the default of every model
#: (:class:`~tbbf_planner.segmentation.train.TrainConfig`): with the absolute pose a network learned
#: "hand tilted = Use" from the one training task that tilts (pouring), and read the Release and the
#: empty return of a flipped object, whose hand stays turned, as Use on the novel tasks.
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "all": FEATURE_NAMES,
    "invariant": tuple(n for n in FEATURE_NAMES if not n.startswith(("q_", "p_WE_", "rvec_WE_"))),
}


def feature_columns(feature_set: str) -> np.ndarray:
    """Column indices into :func:`features` of the named feature set."""
    if feature_set not in FEATURE_SETS:
        raise ValidationError(f"unknown feature set {feature_set!r}", field="feature_set",
                              expected="one of " + ", ".join(FEATURE_SETS))
    return np.array([FEATURE_NAMES.index(n) for n in FEATURE_SETS[feature_set]])


def features(states: np.ndarray, rate_hz: float = 10.0) -> np.ndarray:
    """All candidate network inputs ``(n, 40)`` float32 (:data:`FEATURE_NAMES`) from raw states ``(n, 26)``."""
    s = np.asarray(states, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != NUM_FEATURES:
        raise ValidationError(f"states has shape {s.shape}", field="states", expected=f"(n, {NUM_FEATURES})")
    n = s.shape[0]
    if n == 0:
        return np.zeros((0, len(FEATURE_NAMES)), np.float32)
    grad = (lambda a: np.gradient(a, axis=0) * rate_hz) if n > 1 else (lambda a: np.zeros_like(a))
    v = grad(s[:, P_WE])
    w = grad(s[:, RVEC_WE])
    f = s[:, FORCE_E]
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(s[:, RVEC_WE])
    h = max(int(round(TURN_HALF_WINDOW_S * rate_hz)), 1)
    lo, hi = np.clip(np.arange(n) - h, 0, n - 1), np.clip(np.arange(n) + h, 0, n - 1)
    turn = (R[lo].inv() * R[hi]).magnitude()
    move = np.linalg.norm(s[hi][:, P_WE] - s[lo][:, P_WE], axis=1)
    ratio = np.log((TURN_LENGTH_M * turn + TURN_EPS_M) / (move + TURN_EPS_M))
    d = np.column_stack([
        np.linalg.norm(s[:, DQ], axis=1),
        v, np.linalg.norm(v, axis=1),
        np.linalg.norm(w, axis=1),
        s[:, P_WE][:, 2] - s[:, P_WE][:, 2].min(),
        np.linalg.norm(f, axis=1),
        np.linalg.norm(s[:, TORQUE_E], axis=1),
        np.linalg.norm(grad(f), axis=1),
        f[:, 2] - np.median(f[:, 2]),
        turn, move, ratio,
    ])
    return np.concatenate([s, d], axis=1).astype(np.float32)


@dataclass(frozen=True)
class Normalizer:
    """Per-feature standardisation ``(x - mean) / std``, fitted on the training split; a checkpoint stores
    :meth:`to_dict` and :func:`~tbbf_planner.segmentation.train.load_checkpoint` reads it back, validated."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, seqs: list[np.ndarray]) -> Normalizer:
        allx = np.concatenate(seqs, axis=0).astype(np.float64)
        std = allx.std(0)
        return cls(allx.mean(0).astype(np.float32), np.where(std > 1e-8, std, 1.0).astype(np.float32))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


@dataclass
class Item:
    """One demonstration ready for a network: raw features ``x (n, 40)``, labels ``y (n,)``, task, file."""

    x: np.ndarray
    y: np.ndarray
    task: str
    name: str


def load_folder(folder: str | Path, *, limit: int | None = None) -> list[Item]:
    """Load every labelled ``*.npz`` demonstration in ``folder`` (sorted by name)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValidationError("not a folder", file=folder, expected="a folder of demonstration .npz files")
    files = sorted(folder.glob("*.npz"))
    if not files:
        raise ValidationError("no .npz demonstrations", file=folder, expected="files *.npz")
    items = []
    for f in files[:limit]:
        d = Demonstration.load(f)
        if d.labels is None:
            raise ValidationError("demonstration has no labels", file=f, field="labels",
                                  expected="labelled demonstrations for training and evaluation")
        items.append(item_from_demo(d, f.name))
    logger.info("loaded %d demonstrations from %s", len(items), folder)
    return items


def item_from_demo(d: Demonstration, name: str | None = None) -> Item:
    rate = 1.0 / d.dt if d.n_frames > 1 else 10.0
    return Item(features(d.states, rate), None if d.labels is None else d.labels.astype(np.int64),
                str(d.task or "unknown"), name or str(d.source or "demo"))


def split_by_demonstration(items: list[Item], seed: int, fractions=(0.6, 0.2, 0.2)) -> tuple[list, list, list]:
    """Seeded 60/20/20 split of whole demonstrations, stratified by task (each task split alike)."""
    rng = np.random.default_rng(seed)
    by_task: dict[str, list[int]] = defaultdict(list)
    for i, it in enumerate(items):
        by_task[it.task].append(i)
    tr, va, te = [], [], []
    for task in sorted(by_task):
        idx = np.array(by_task[task])
        rng.shuffle(idx)
        n = idx.size
        n_tr = int(round(fractions[0] * n))
        n_va = int(round(fractions[1] * n))
        if n >= 3:
            n_tr, n_va = max(n_tr, 1), max(n_va, 1)
            n_tr = min(n_tr, n - 2)
        tr += idx[:n_tr].tolist()
        va += idx[n_tr:n_tr + n_va].tolist()
        te += idx[n_tr + n_va:].tolist()
    return ([items[i] for i in sorted(tr)], [items[i] for i in sorted(va)], [items[i] for i in sorted(te)])


@dataclass
class SplitDataset:
    """Train/validation/test items and the normaliser fitted on the training items."""

    train: list[Item]
    val: list[Item]
    test: list[Item]
    normalizer: Normalizer

    @classmethod
    def from_items(cls, items: list[Item], seed: int) -> SplitDataset:
        """Split ``items`` 60/20/20 by demonstration (seeded, stratified by task); fit the normaliser."""
        tr, va, te = split_by_demonstration(items, seed)
        return cls(tr, va, te, Normalizer.fit([it.x for it in tr]))

    def subsampled(self, n_total: int, seed: int) -> SplitDataset:
        """The dataset-size ablation: keep ``0.6 n_total`` training and ``0.2 n_total`` validation
        demonstrations (stratified by task, seeded), the SAME test split, and refit the normaliser."""
        tr = _subsample(self.train, int(round(0.6 * n_total)), seed)
        va = _subsample(self.val, max(int(round(0.2 * n_total)), 1), seed + 1)
        return SplitDataset(tr, va, self.test, Normalizer.fit([it.x for it in tr]))


def _subsample(items: list[Item], n: int, seed: int) -> list[Item]:
    """``n`` of ``items``, spread over the tasks as evenly as possible (seeded)."""
    rng = np.random.default_rng(10_000 + seed)
    by_task: dict[str, list[int]] = defaultdict(list)
    for i, it in enumerate(items):
        by_task[it.task].append(i)
    tasks = sorted(by_task)
    order = rng.permutation(len(tasks))
    per = {tasks[j]: n // len(tasks) + (1 if r < n % len(tasks) else 0) for r, j in enumerate(order)}
    keep = []
    for t in tasks:
        idx = np.array(by_task[t])
        rng.shuffle(idx)
        keep += idx[:max(per[t], 0)].tolist()
    return [items[i] for i in sorted(keep)]
