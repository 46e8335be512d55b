"""A Use's knots keep its demonstration-timed cubic on the demonstrated heights: a fast descent that stops
on a surface (a spoon's dip, a stamp's press) gets the knots that stop the cubic overshooting into it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from tbbf_planner.data.generator import generate_demonstration
from tbbf_planner.evaluation.suite import new_layout_poses
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.transfer import make_problem
from tbbf_planner.transfer.retarget import USE_SPLINE_TOL_Z, _spline_gap_frames, build_plan


def _gap(z: np.ndarray, s: Segment, frames) -> np.ndarray:
    """Per frame of ``s``, |clamped cubic of z through ``frames`` (at frame times) - z|, as timing does it."""
    k = np.array(sorted({f - s.start for f in frames if s.start <= f < s.stop}))
    zs = z[s.start:s.stop]
    return np.abs(CubicSpline(k.astype(float), zs[k], bc_type="clamped")(np.arange(zs.size, dtype=float)) - zs)


def test_a_descent_that_stops_gets_knots_and_a_smooth_one_none():
    n = 60
    t = np.arange(n, dtype=float)
    # 7 cm down within 3 frames, then still: sampled every 3rd frame the cubic dips below the stop
    z = 0.17 - 0.07 * np.clip((t - 20.0) / 3.0, 0.0, 1.0)
    s = Segment(Therblig.USE, 0, n)
    coarse = list(range(0, n, 3)) + [n - 1]
    assert _gap(z, s, coarse).max() > 2 * USE_SPLINE_TOL_Z  # the problem is real at this stride
    fine = _spline_gap_frames(z, s, coarse)
    assert set(coarse) <= set(fine) and len(fine) > len(coarse)
    assert _gap(z, s, fine).max() <= USE_SPLINE_TOL_Z
    assert all(14 <= f <= 30 for f in set(fine) - set(coarse))  # added around the descent only
    smooth = 0.17 - 0.02 * np.sin(np.pi * t / (n - 1))
    assert _spline_gap_frames(smooth, s, coarse) == sorted(set(coarse))


@pytest.mark.parametrize("scenario,seed", [("sim", 0), ("com", 0), ("sim", 1), ("sim", 2)])
def test_spoon_dip_knots_keep_the_cubic_on_the_demonstrated_heights(scenario, seed):
    demo = generate_demonstration("spoon_tilting", scenario, seed)
    plan = build_plan(make_problem(demo, new_layout_poses(demo, seed, check_transfer=False)))
    z = demo.p_WE[:, 2]
    frames = set(plan.frames.tolist())
    uses = [s for s in demo.segments if s.therblig is Therblig.USE]
    dip = uses[0]  # the scoop in the sugar bowl
    stride = list(range(dip.start, dip.stop, 3)) + [dip.stop - 1]
    assert _gap(z, dip, stride).max() > USE_SPLINE_TOL_Z  # every-3rd-frame knots miss the dip's stop
    for s in uses:
        mine = [f for f in frames if s.start <= f < s.stop]
        assert _gap(z, s, mine).max() <= USE_SPLINE_TOL_Z + 1e-12
        # the cubic through the plan's knots goes no lower than the demonstrated lowest point (+ tol)
        k = np.array(sorted(mine)) - s.start
        x = np.linspace(0.0, s.stop - s.start - 1.0, 20 * (s.stop - s.start))
        low = CubicSpline(k.astype(float), z[s.start:s.stop][k], bc_type="clamped")(x).min()
        assert low >= z[s.start:s.stop].min() - USE_SPLINE_TOL_Z
