"""The regression suite (``problems/novel``): every problem solves, retimes and succeeds in simulation,
with no constraint of the transfer violated on the timed trajectory.

A problem the planner cannot do yet is listed in ``KNOWN_FAILURES`` with the reason; it runs as a strict
expected failure, so it is reported, and the day it passes the test says so (remove it from the list).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tbbf_planner.pipeline import run_problem

SUITE = Path(__file__).resolve().parents[1] / "problems" / "novel"

#: problem -> why it fails today
KNOWN_FAILURES: dict[str, str] = {
    "foam_block_flipping_sim": "the generated flip turns the hand about its x axis: at the Release the hand lies "
                               "~8 cm below the table, so the transfer is infeasible (named: the Release segments)",
    "foam_block_flipping_com": "as foam_block_flipping_sim",
    "paper_stamping_sim": "the 8-N ink-pad presses overshoot the band's 12 N on impact (a rigid simulated stamp "
                          "follows a spring-stamp demonstration)",
    "paper_stamping_com": "as paper_stamping_sim",
    "plate_scrubbing_sim": "chatter bursts when the brush's edge crosses the plate's rim keep the force in its band "
                           "for under 90 % of a scrubbing area",
    "plate_scrubbing_com": "as plate_scrubbing_sim, and the brush touches a distractor in transport",
    "spoon_tilting_sim": "the fingertips (not in the planner's collision model) touch the table at the Release "
                         "and knock the spoon",
}


def _params():
    for p in sorted(SUITE.glob("*.yaml")):
        marks = [pytest.mark.slow]
        if p.stem in KNOWN_FAILURES:
            marks.append(pytest.mark.xfail(reason=KNOWN_FAILURES[p.stem], strict=True))
        yield pytest.param(p, id=p.stem, marks=marks)


@pytest.mark.parametrize("path", list(_params()))
def test_suite_problem_succeeds_end_to_end(path, tmp_path):
    res = run_problem(path, tmp_path / "out", plots=False, diagnose=False)
    assert res.transfer_status == "solved", res.transfer.message
    assert res.timing_status in ("ok", "limits_slowed"), res.timing.message
    assert res.timed_report_satisfied, "a transfer constraint is violated on the timed trajectory"
    failed = [f"{c.name}: {c.detail}" for c in res.sim.failed()]
    assert res.sim_status == "success", failed
