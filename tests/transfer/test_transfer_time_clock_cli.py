"""``tbbf solve --time-clock {work,cpu,wall}``: the parser takes the budget's count beside ``--time-limit``
and hands it on to the transfer as its ``time_clock`` option; nothing else is passed when it is left out."""

import pytest

from tbbf_planner.cli import build_parser
from tbbf_planner.stage_cli import TIME_CLOCKS
from tbbf_planner.transfer.budget import BUDGET_CLOCKS


class _Stop(Exception):
    pass


def _solve_options(monkeypatch, tmp_path, *flags: str) -> dict:
    """The keyword options ``tbbf solve P -o OUT FLAGS`` gives :func:`tbbf_planner.pipeline.run_problem`."""
    import tbbf_planner.pipeline as pipeline

    seen: dict = {}

    def fake(problem, output, **kw):
        seen.update(kw)
        raise _Stop

    monkeypatch.setattr(pipeline, "run_problem", fake)
    args = build_parser().parse_args(["solve", str(tmp_path / "p.yaml"), "-o", str(tmp_path / "out"), *flags])
    with pytest.raises(_Stop):
        args.func(args)
    return seen


def test_the_cli_clocks_are_the_budgets():
    assert TIME_CLOCKS == BUDGET_CLOCKS


@pytest.mark.parametrize("clock", ["work", "cpu", "wall"])
def test_time_clock_reaches_the_transfer(monkeypatch, tmp_path, clock):
    kw = _solve_options(monkeypatch, tmp_path, "--time-limit", "7", "--time-clock", clock, "--json")
    assert kw["time_clock"] == clock and kw["time_limit"] == 7.0


def test_without_the_flag_the_problems_own_clock_stands(monkeypatch, tmp_path):
    kw = _solve_options(monkeypatch, tmp_path, "--json")
    assert "time_clock" not in kw and "time_limit" not in kw


def test_an_unknown_clock_is_refused_by_the_parser(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["solve", str(tmp_path / "p.yaml"), "-o", str(tmp_path), "--time-clock", "gpu"])
    assert exc.value.code == 2
    assert "--time-clock" in capsys.readouterr().err
