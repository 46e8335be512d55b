"""The regression suite (``problems/novel``): every problem solves, retimes and succeeds in simulation,
with no constraint of the transfer violated on the timed trajectory.

A problem the planner cannot do yet is listed in ``KNOWN_FAILURES`` with the reason; it runs as a strict
expected failure, so it is reported, and the day it passes the test says so (remove it from the list).
A problem whose layout blocks a demonstrated grasp whichever way round (``BLOCKED``: the hand at the
grasp's keyframes inside a distractor) cannot be done as demonstrated: its test is the diagnosis.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tbbf_planner.pipeline import run_problem

SUITE = Path(__file__).resolve().parents[1] / "problems" / "novel"

#: problem -> why it fails today (under the task-effect judge: what the run did to its object, compared with
#: what the demonstration did)
KNOWN_FAILURES: dict[str, str] = {}

#: problem -> (object whose grasp is blocked, the object the hand would be in)
BLOCKED: dict[str, tuple[str, str]] = {
    # the leaning grasp of foam_block_a: the hand 36 mm into the soda can beside it one way round, out of
    # reach (joint limits) the other; turned about the fingers' axis by up to 0.6 rad, still 41 mm short
    "foam_block_flipping_com": ("foam_block_a", "soda_can"),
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
    if path.stem in BLOCKED:
        obj, other = BLOCKED[path.stem]
        # (the status is the solver's - infeasible, or the iteration limit with the grasp turned about the
        # fingers as far as it helps: no turn clears it); the diagnosis is the test
        assert res.transfer_status in ("infeasible", "iteration_limit"), res.transfer.message
        got = [(b["object"], b["against"]) for b in res.transfer.blocking["blocked_objects"]]
        assert got == [(obj, other)], res.transfer.message
        assert f"keyframes of {obj} is" in res.transfer.message and other in res.transfer.message
        from rich.console import Console

        from tbbf_planner.transfer.report import print_report

        with open(tmp_path / "inspect.txt", "w") as fh:
            print_report(tmp_path / "out", Console(file=fh, width=200))
        text = (tmp_path / "inspect.txt").read_text()
        assert f"layout blocks {obj}:" in text and other in text, text
        return
    assert res.transfer_status == "solved", res.transfer.message
    assert res.timing_status in ("ok", "limits_slowed"), res.timing.message
    assert res.timed_report_satisfied, "a transfer constraint is violated on the timed trajectory"
    failed = [f"{c.name}: {c.detail}" for c in res.sim.failed()]
    assert res.sim_status == "success", failed
