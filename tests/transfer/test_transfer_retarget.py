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
