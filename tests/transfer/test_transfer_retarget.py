"""Retargeting details: a press's force peak is a knot, so the planned contact force keeps it."""

from __future__ import annotations

import numpy as np

from tbbf_planner.data.generator import generate_demonstration
from tbbf_planner.evaluation.suite import new_layout_poses
from tbbf_planner.therbligs import Therblig
from tbbf_planner.transfer import make_problem
from tbbf_planner.transfer.retarget import _contact_peaks, build_plan


def test_press_peaks_become_knots():
    demo = generate_demonstration("paper_stamping", "sim", 0, index=0)
    plan = build_plan(make_problem(demo, new_layout_poses(demo, 1000, check_transfer=False)))
    for s in (s for s in demo.segments if s.therblig is Therblig.USE):
        f = demo.wrench_E[s.start:s.stop, :3]
        contact = np.linalg.norm(f - f[0], axis=1)
        peaks = _contact_peaks(demo, s)
        assert peaks and s.start + int(np.argmax(contact)) in peaks  # each press has its peak found
        assert set(peaks) <= set(plan.frames.tolist())
        # the plan's wrench over the segment's knots reaches the demonstration's peak contact force
        k = np.isin(plan.frames, np.arange(s.start, s.stop))
        w = plan.wrench_W[k, :3]
        assert np.linalg.norm(w - w[0], axis=1).max() >= 0.95 * contact.max()


def test_held_object_spheres_cover_its_box():
    """Every grasped object of every task: each corner of its bounding box lies inside a held-object
    sphere (at any grasp), and the spheres are at most 12 % larger than the box's cross-section."""
    from scipy.spatial.transform import Rotation

    from tbbf_planner.data.tasks import TASKS, task_objects
    from tbbf_planner.transfer.retarget import _held_spheres

    rng = np.random.default_rng(0)
    for task in TASKS.values():
        specs = {o.name: o for o in task_objects(task)}
        for name in task.grasps:
            spec = specs[name]
            X_EO = np.eye(4)
            X_EO[:3, :3] = Rotation.random(random_state=rng).as_matrix()
            X_EO[:3, 3] = rng.normal(0, 0.05, 3)
            S = _held_spheres(spec, X_EO)
            pts = spec.hull_points_O()
            lo, hi = pts.min(0), pts.max(0)
            g = np.stack(np.meshgrid(*[np.linspace(a, b, 9) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(-1, 3)
            g_E = g @ X_EO[:3, :3].T + X_EO[:3, 3]
            inside = (np.linalg.norm(g_E[:, None, :] - S[None, :, :3], axis=2) <= S[None, :, 3] + 1e-12).any(axis=1)
            assert inside.all(), (task.name, name, g[~inside][:3])
            ext = np.sort(hi - lo)
            assert S[:, 3].max() <= 1.12 * 0.5 * np.hypot(ext[0], ext[1]), (task.name, name)
