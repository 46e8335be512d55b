"""Identity and relative pose of an object seen in two views: SIFT on top-down warps, FLANN, ratio test and
a RANSAC fit of a rotation + translation on the table plane.

Both views are warped to top-down images of the plane of the object's top face
(:func:`~tbbf_planner.perception.planar.topdown_homography`, ``RES`` m per pixel), where the object looks
as it would from straight above, whatever its place in the image: a rigid motion on the table is then a
rigid motion of the warped images. SIFT keypoints and descriptors (``cv2.SIFT_create``) of each warp,
restricted to the top face's mask, are matched with FLANN (k-d trees, two nearest neighbours) and Lowe's
ratio test; :func:`ransac_rigid` fits the 2-D rigid motion (2-point samples, least-squares refit on the
inliers) between the matched positions in metres of W. A :class:`Match` holds the motion (from the
demonstration's pose to the new one), its inliers and residual. Everything random is seeded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tbbf_planner.perception.planar import TablePlane, View, topdown_homography

__all__ = ["RES", "TopDown", "Features", "Match", "topdown", "features", "match_features", "ransac_rigid"]

#: m per pixel of the top-down warps (the camera's pixels cover 2.3-2.9 mm on the table).
RES = 0.0012
#: m: margin around a top face in its warp.
MARGIN = 0.012
#: Lowe's ratio test.
RATIO = 0.8
#: m: a RANSAC inlier lies this close to its match after the motion.
INLIER_TOL = 0.003
RANSAC_ITERS = 400


@dataclass(eq=False)
class TopDown:
    """A top-down warp of one object's top face: image, mask and the (x0, y0) of W its pixel (0, 0) shows."""

    gray: np.ndarray
    mask: np.ndarray
    origin: tuple[float, float]
    res: float


@dataclass(eq=False)
class Features:
    """SIFT keypoint positions (N, 2) in W (m) and descriptors (N, 128) float32 of one warp."""

    xy: np.ndarray
    desc: np.ndarray


@dataclass(frozen=True)
class Match:
    """The rigid motion on the table that takes the demonstration's object to the new one.

    Attributes:
        rotation: rad, counter-clockwise about W's z.
        translation: (2,) m, so that ``p_new = R(rotation) p_demo + translation`` for points on the top face.
        n_demo, n_new: keypoints on the two top faces.
        good: matches passing the ratio test.
        inliers: RANSAC inliers.
        rms: m, RMS residual of the inliers after the refit.
    """

    rotation: float
    translation: tuple[float, float]
    n_demo: int
    n_new: int
    good: int
    inliers: int
    rms: float

    def apply(self, xy: np.ndarray) -> np.ndarray:
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        return np.asarray(xy) @ np.array([[c, s], [-s, c]]) + np.asarray(self.translation)

    def to_dict(self) -> dict:
        return {"rotation": self.rotation, "translation": list(self.translation), "keypoints_demo": self.n_demo,
                "keypoints_new": self.n_new, "good_matches": self.good, "inliers": self.inliers, "rms": self.rms}


def topdown(view: View, plane: TablePlane, top_mask: np.ndarray, height: float, xy_box: np.ndarray,
            res: float = RES) -> TopDown:
    """The top-down warp of ``view`` on the plane at ``height`` over the W rectangle around the points
    ``xy_box`` (N, 2), with ``top_mask`` warped alongside (nearest neighbour)."""
    import cv2

    lo = xy_box.min(axis=0) - MARGIN
    hi = xy_box.max(axis=0) + MARGIN
    size = np.ceil((hi - lo) / res).astype(int) + 1
    H = topdown_homography(view, plane, height, (float(lo[0]), float(lo[1])), res)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    gray = cv2.cvtColor(view.rgb, cv2.COLOR_RGB2GRAY)
    img = cv2.warpPerspective(gray, H, (int(size[0]), int(size[1])), flags=flags)
    m = cv2.warpPerspective(top_mask.astype(np.uint8) * 255, H, (int(size[0]), int(size[1])),
                            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    return TopDown(img, m > 0, (float(lo[0]), float(lo[1])), res)


_SIFT = None


def features(td: TopDown) -> Features:
    """SIFT keypoints inside the warp's mask (eroded by a few pixels so edges against the table do not
    count), as positions in W and descriptors."""
    import cv2

    global _SIFT
    if _SIFT is None:
        _SIFT = cv2.SIFT_create(nfeatures=600, contrastThreshold=0.02)
    mask = cv2.erode(td.mask.astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    kps, desc = _SIFT.detectAndCompute(td.gray, mask)
    if desc is None or not kps:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
    pts = np.array([k.pt for k in kps], dtype=np.float64)
    xy = np.asarray(td.origin) + pts * td.res
    return Features(xy, desc.astype(np.float32))


def match_features(a: Features, b: Features, *, ratio: float = RATIO) -> tuple[np.ndarray, np.ndarray]:
    """FLANN two-nearest-neighbour matches of ``a`` in ``b`` passing the ratio test: matched (M, 2) xy in
    ``a`` and in ``b``."""
    import cv2

    if len(a.desc) < 2 or len(b.desc) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 48})
    pairs = flann.knnMatch(a.desc, b.desc, k=2)
    ia, ib = [], []
    for p in pairs:
        if len(p) == 2 and p[0].distance < ratio * p[1].distance:
            ia.append(p[0].queryIdx)
            ib.append(p[0].trainIdx)
    return a.xy[ia], b.xy[ib]


def _kabsch2(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle and translation of the least-squares rigid motion q ~ R p + t."""
    cp, cq = p.mean(axis=0), q.mean(axis=0)
    P, Q = p - cp, q - cq
    s = float((P[:, 0] * Q[:, 1] - P[:, 1] * Q[:, 0]).sum())
    c = float((P * Q).sum())
    th = math.atan2(s, c)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return th, cq - R @ cp


def ransac_rigid(p: np.ndarray, q: np.ndarray, *, tol: float = INLIER_TOL, iters: int = RANSAC_ITERS,
                 seed: int = 0) -> tuple[float, np.ndarray, np.ndarray]:
    """RANSAC for ``q ~ R(theta) p + t`` (points (M, 2), m): 2-point samples, the largest consensus within
    ``tol``, refit on its inliers (twice). Returns (theta, t, inlier mask); no inliers for M < 2."""
    m = len(p)
    if m < 2:
        return 0.0, np.zeros(2), np.zeros(m, bool)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, m, iters)
    j = rng.integers(0, m, iters)
    keep = i != j
    i, j = i[keep], j[keep]
    dp, dq = p[j] - p[i], q[j] - q[i]
    th = np.arctan2(dq[:, 1], dq[:, 0]) - np.arctan2(dp[:, 1], dp[:, 0])
    # consistent pairs only: a rigid motion keeps their distance
    ok = np.abs(np.linalg.norm(dp, axis=1) - np.linalg.norm(dq, axis=1)) < 2 * tol
    i, th = i[ok], th[ok]
    if len(i) == 0:
        return 0.0, np.zeros(2), np.zeros(m, bool)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    # every hypothesis at once: t_k = q_i - R_k p_i, residuals (K, M)
    tx = q[i, 0] - (np.cos(th) * p[i, 0] - np.sin(th) * p[i, 1])
    ty = q[i, 1] - (np.sin(th) * p[i, 0] + np.cos(th) * p[i, 1])
    rx = c * p[None, :, 0] - s * p[None, :, 1] + tx[:, None] - q[None, :, 0]
    ry = s * p[None, :, 0] + c * p[None, :, 1] + ty[:, None] - q[None, :, 1]
    inl_all = rx * rx + ry * ry < tol * tol
    best = inl_all[int(np.argmax(inl_all.sum(axis=1)))]
    if best.sum() < 2:
        return 0.0, np.zeros(2), np.zeros(m, bool)
    for _ in range(2):
        theta, t = _kabsch2(p[best], q[best])
        R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        inl = np.linalg.norm(p @ R.T + t - q, axis=1) < tol
        if inl.sum() < 2:
            break
        best = inl
    theta, t = _kabsch2(p[best], q[best])
    return theta, t, best


def match_views(fa: Features, fb: Features, *, seed: int = 0) -> Match:
    """The :class:`Match` of features ``fa`` (demonstration) to ``fb`` (new view)."""
    pa, pb = match_features(fa, fb)
    theta, t, inl = ransac_rigid(pa, pb, seed=seed)
    n_in = int(inl.sum())
    if n_in >= 2:
        R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
        rms = float(np.sqrt(np.mean(np.sum((pa[inl] @ R.T + t - pb[inl]) ** 2, axis=1))))
    else:
        rms = float("nan")
    return Match(float(theta), (float(t[0]), float(t[1])), len(fa.xy), len(fb.xy), len(pa), n_in, rms)
