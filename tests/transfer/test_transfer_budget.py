"""The transfer's budget: deterministic work by default, so the same problem gives the same plan and verdict
however slow the machine's clock runs; the old clock budgets on request; a far clock net.

The solves here are of the moved stamp (about 1 s of CPU each; the file takes about 10 s)."""

import logging
import time
from pathlib import Path

import numpy as np
import pytest

import tbbf_planner.transfer.budget as B
from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.budget import Budget
from tbbf_planner.transfer.problem import load_problem
from tbbf_planner.transfer.solve import TransferStatus, solve

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


@pytest.fixture(scope="module")
def moved():
    return load_problem(PROBLEMS / "paper_stamping_sim_moved.yaml")


def test_work_budget_counts_what_is_charged_and_shares_it():
    b = Budget.begin(2.0)
    assert b.clock == "work" and b.left() == 2.0 and not b.spent()
    part = b.until(0.5)
    assert part.take("candidate", 0.75)  # something was left: the step is taken and charged
    assert b.used() == pytest.approx(0.75) and part.left() == pytest.approx(0.25)
    assert part.take("candidate", 0.1)  # 0.25 left: taken
    part.charge("ipopt", 0.5)
    assert part.spent() and not part.take("candidate", 0.1) and not b.spent()
    assert b.ledger.by_kind == {"candidate": pytest.approx(0.85), "ipopt": 0.5}
    assert b.ledger.counts == {"candidate": 2, "ipopt": 1}
    assert b.to_dict()["work_used_ws"] == pytest.approx(1.35)


def test_iterations_come_from_what_is_left():
    b = Budget.begin(1.0)
    assert b.iterations(0.1, 0.2, 300) == 8       # (1.0 - 0.2) / 0.1
    assert b.iterations(0.1, 0.2, 5) == 5         # the solver's own cap
    assert b.iterations(0.1, 0.2, 300, seconds=0.5) == 3  # a per-solve limit, read as ws
    b.charge("ipopt", 5.0)
    assert b.iterations(0.1, 0.2, 300) == B.MIN_SOLVER_ITERS  # spent: still one short solve
    assert Budget.begin(1.0, "cpu").iterations(0.1, 0.2, 300) == 300  # a clock budget caps by time instead


def test_bad_clock_is_a_named_error():
    with pytest.raises(ValidationError, match="time_clock"):
        Budget.begin(1.0, "sundial")
    r = solve(PROBLEMS / "paper_stamping_sim_moved.yaml", time_clock="sundial")
    assert r.status is TransferStatus.INVALID_INPUT and "time_clock" in r.message


def test_the_clock_net_stops_a_work_budget(monkeypatch, caplog):
    monkeypatch.setattr(B, "NET_FACTOR", 1.0)
    monkeypatch.setattr(B, "NET_SLACK_S", 0.0)
    b = Budget.begin(0.05)
    assert not b.spent()
    t = time.process_time()
    while time.process_time() - t < 0.1:  # CPU time past the net, nothing charged
        pass
    with caplog.at_level(logging.WARNING, logger="tbbf_planner.transfer.budget"):
        assert b.spent() and b.ledger.net_hit and b.left() == 0.0
    assert "clock net" in caplog.text


@pytest.mark.parametrize("limit", [0.4, 0.6, 30.0])
def test_a_slow_clock_changes_neither_the_plan_nor_the_verdict(moved, loaded_cpu_clock, limit):
    """The same problem solved twice, the second time with the CPU clock three times as fast (a loaded
    machine): bit-identical joint paths, the same verdict, iterations and work. At 0.4 and 0.6 ws the
    budget cuts the solve (IPOPT's iterations come from it); at 30 ws it does not. (On the CPU clock, 0.5
    and 0.6 s gave other iterations and paths under the fast clock, 0.5 s another verdict.)"""
    a = solve(moved, time_limit=limit)
    loaded_cpu_clock(3.0)
    b = solve(moved, time_limit=limit)
    assert a.status is b.status and a.stats["time_limit_hit"] == b.stats["time_limit_hit"]
    assert np.array_equal(a.path.q, b.path.q)
    for k in ("iterations", "attempts", "raw_status", "work_used_ws", "work_counts", "time_used_s"):
        assert a.stats[k] == b.stats[k], k
    assert a.stats["time_clock"] == "work" and not a.stats["safety_net_hit"]
    if limit < 1.0:
        assert a.status is TransferStatus.ITERATION_LIMIT and a.stats["time_limit_hit"]
        assert a.stats["raw_status"] == "Maximum_Iterations_Exceeded" and "ws of work" in a.message
    else:
        assert a.status is TransferStatus.SOLVED and not a.stats["time_limit_hit"]
        assert a.stats["work_used_ws"] < limit and a.stats["work_by_kind_ws"]["ipopt"] > 0.0


def test_the_cpu_clock_budget_is_kept_on_request(moved):
    r = solve(moved, time_limit=30.0, time_clock="cpu", diagnose=False)
    assert r.status is TransferStatus.SOLVED and r.stats["time_clock"] == "cpu"
    assert 0.0 < r.stats["time_used_s"] <= r.stats["cpu_used_s"] + 1e-6  # CPU s, not ws
    assert r.stats["work_by_kind_ws"]["ipopt"] > 0.0  # the work is still recorded


def test_fatrop_takes_its_iterations_from_the_work_budget(moved, loaded_cpu_clock):
    """Fatrop has no time limit of its own: a work budget too small for the moved stamp cuts its iterations
    (charged as Fatrop's work), the same under a clock three times as fast."""
    a = solve(moved, solver="fatrop", time_limit=1.0, diagnose=False)
    loaded_cpu_clock(3.0)
    b = solve(moved, solver="fatrop", time_limit=1.0, diagnose=False)
    assert a.status is TransferStatus.ITERATION_LIMIT and a.stats["time_limit_hit"], a.message
    assert a.stats["work_counts"]["fatrop"] >= 1 and a.stats["iterations"] < 35  # 35 solve it unbounded
    assert b.status is a.status and b.stats["iterations"] == a.stats["iterations"]
    assert np.array_equal(a.path.q, b.path.q)
