"""Methods on the same trials: the dispatch of a trial to a baseline (a fake ``tbbf_planner.baselines``), the
``--methods`` verb into OUT/<method>/ with Table III (markdown, CSV, PNG) paired on the trial seeds, the
exact McNemar test, and ``--workers`` / ``--attribute`` through the CLI (fake trials via monkeypatch)."""

from __future__ import annotations

import csv
import json
import sys
import types

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation import harness, table3
from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, attribute


def test_exact_mcnemar():
    assert table3.mcnemar_exact(0, 0) == 1.0
    assert table3.mcnemar_exact(5, 0) == pytest.approx(2 / 32)  # 2 * 0.5^5
    assert table3.mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    assert table3.mcnemar_exact(3, 3) == 1.0
    assert table3.mcnemar_exact(7, 2) == pytest.approx(2 * sum(__import__("math").comb(9, i) for i in range(3)) / 512)


def test_a_non_tbbf_method_runs_the_baselines_run_method_on_the_same_problem(monkeypatch, tmp_path):
    seen = {}

    def run_method(method, problem, out_dir, *, simulate, sim_config):
        seen.update(method=method, problem=problem, out_dir=out_dir, simulate=simulate, sim_config=sim_config)
        return "result of " + method

    fake = types.ModuleType("tbbf_planner.baselines")
    fake.METHODS, fake.run_method = ("tbbf", "fake"), run_method
    monkeypatch.setitem(sys.modules, "tbbf_planner.baselines", fake)

    def run_problem(*a, **k):
        raise AssertionError("a baseline's trial must not run this planner")

    cfg = EvaluationConfig(method="fake", simulate=False)
    out = harness._plan(cfg, "PROBLEM", tmp_path, run_problem, plots=False, simulate=False, sim_config="SC")
    assert out == "result of fake" and seen == {"method": "fake", "problem": "PROBLEM", "out_dir": tmp_path,
                                                "simulate": False, "sim_config": "SC"}
    assert harness._plan(EvaluationConfig(), "P", tmp_path, lambda p, d, **k: ("tbbf", p, k["sim_config"]),
                         plots=False, simulate=True, sim_config="SC") == ("tbbf", "P", "SC")
    with pytest.raises(ValidationError) as exc:
        EvaluationConfig(method="nope")
    assert exc.value.field == "--methods" and "fake" in exc.value.expected


def _fake_trials(monkeypatch, outcomes):
    """``run_trial_isolated`` replaced: ``outcomes(method, segments, seed)`` -> success."""
    calls = []

    def run(trial, config, folder):
        calls.append((config.method, config.segments, trial.key))
        row = harness._blank_row(trial, config)
        ok = outcomes(config.method, config.segments, trial.seed)
        row.update(success=ok, verdict="success" if ok else "failed", transfer="solved", timing="ok",
                   simulation="success" if ok else "failed", failed_criteria="" if ok else "object_pose")
        row.update(attribute(row))
        return row

    monkeypatch.setattr(harness, "run_trial_isolated", run)
    monkeypatch.setattr(harness, "method_names", lambda: ("tbbf", "fake"))
    return calls


def test_methods_run_on_the_same_trials_into_their_folders_and_table3_pairs_them(monkeypatch, tmp_path, capsys):
    from tbbf_planner.cli import main

    calls = _fake_trials(monkeypatch, lambda m, s, seed: seed % 2 == 0 if m == "tbbf" else seed < 2)
    out = tmp_path / "ev"
    assert main(["evaluate", "--tasks", "paper_stamping,board_rolling", "--scenarios", "sim", "--seeds", "0:6",
                 "--methods", "tbbf,fake", "--workers", "2", "-o", str(out)]) == 0
    by_method = {m: sorted(k for mm, _, k in calls if mm == m) for m in ("tbbf", "fake")}
    assert by_method["tbbf"] == by_method["fake"] and len(by_method["tbbf"]) == 12  # the same trials
    for m in ("tbbf", "fake"):
        assert json.loads((out / m / "evaluation.json").read_text())["method"] == m
        assert len((out / m / "trials.jsonl").read_text().splitlines()) == 6 * 2
    with open(out / "table3.csv") as fh:
        rows = {(r["method"], r["task"]): r for r in csv.DictReader(fh)}
    avg = rows[("fake", "average")]
    # tbbf succeeds on seeds 0, 2, 4; fake on 0, 1: only tbbf on 2 and 4, only fake on 1 (per task)
    assert (avg["trials"], avg["success"], avg["paired_trials"], avg["ref_only"], avg["method_only"]) == \
        ("12", "4", "12", "4", "2")
    assert float(avg["mcnemar_p"]) == pytest.approx(table3.mcnemar_exact(4, 2))
    assert rows[("tbbf", "paper_stamping")]["success"] == "3" and rows[("tbbf", "average")]["mcnemar_p"] == "nan"
    md = (out / "table3.md").read_text()
    assert "| tbbf | 3/6 = 50.0 % [18.8, 81.2] | 3/6 = 50.0 % [18.8, 81.2] | 6/12 = 50.0 % [25.4, 74.6] | – |" in md
    assert "4 / 2 of 12, p = 0.688" in md
    assert (out / "table3.png").stat().st_size > 5000
    calls.clear()  # a rerun resumes every method from its cache
    assert main(["evaluate", "--tasks", "paper_stamping,board_rolling", "--scenarios", "sim", "--seeds", "0:6",
                 "--methods", "tbbf,fake", "-o", str(out)]) == 0
    assert calls == []


def test_attribute_through_the_verb_writes_the_failure_table(monkeypatch, tmp_path):
    from tbbf_planner.cli import main

    # fails with the predicted segments on odd seeds, succeeds on the labels
    calls = _fake_trials(monkeypatch, lambda m, s, seed: s == "oracle" or seed % 2 == 0)
    out = tmp_path / "ev"
    assert main(["evaluate", "--tasks", "paper_stamping", "--scenarios", "sim", "com", "--seeds", "0:4",
                 "--segments", "predict", "--workers", "2", "--attribute", "-o", str(out)]) == 0
    assert sorted(k for _, s, k in calls if s == "oracle") == sorted(
        Trial("paper_stamping", sc, seed).key for sc in ("sim", "com") for seed in (1, 3))
    with open(out / "failures.csv") as fh:
        table = {r["category"]: r for r in csv.DictReader(fh)}
    assert table["therblig segmentation"]["failures"] == "4" and table["therblig segmentation"]["failures_com"] == "2"
    assert table["all failures"]["failures"] == "4" and table["trials"]["failures"] == "8"
    assert "therblig segmentation" in (out / "failures.md").read_text()


def test_unknown_methods_are_refused_before_anything_runs(monkeypatch, tmp_path, capsys):
    from tbbf_planner.cli import main

    monkeypatch.setattr(harness, "method_names", lambda: ("tbbf", "fake"))
    assert main(["evaluate", "--methods", "tbbf,juggler", "-o", str(tmp_path / "x")]) == 2
    assert "field '--methods'" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_table3_from_evaluation_folders_labels_rows_by_their_modes(monkeypatch, tmp_path, capsys):
    """The end-to-end row beside an oracle row, from two finished folders on the same seeds."""
    from tbbf_planner.evaluation.harness import plan_trials, run_evaluation

    _fake_trials(monkeypatch, lambda m, s, seed: s == "oracle" or seed == 0)
    trials = plan_trials(["paper_stamping"], ["sim"], range(4))
    run_evaluation(trials, EvaluationConfig(segments="predict"), tmp_path / "e2e")
    run_evaluation(trials, EvaluationConfig(), tmp_path / "oracle")
    assert table3.main([str(tmp_path / "e2e"), str(tmp_path / "oracle"), "-o", str(tmp_path / "t3")]) == 0
    with open(tmp_path / "t3" / "table3.csv") as fh:
        rows = {r["method"]: r for r in csv.DictReader(fh) if r["task"] == "average"}
    e2e, oracle = "tbbf (segments predict, poses oracle)", "tbbf (segments oracle, poses oracle)"
    assert rows[e2e]["success"] == "1" and rows[oracle]["success"] == "4"
    assert (rows[oracle]["ref_only"], rows[oracle]["method_only"]) == ("0", "3")
    with pytest.raises(ValidationError):
        table3.load_evaluation(tmp_path)


def test_trials_that_were_not_simulated_get_no_rate_in_table3(monkeypatch, tmp_path):
    rows = [{**harness._blank_row(Trial("paper_stamping", "sim", k), EvaluationConfig(simulate=False)),
             "verdict": "planned", "transfer": "solved", "timing": "ok"} for k in range(3)]
    md, csv_path, png = table3.write_table3({"tbbf": rows, "paper": rows}, tmp_path, planned=3, machine="m",
                                            modes="not simulated")
    assert "not simulated (3 trials)" in md.read_text() and "0.0 %" not in md.read_text()
    with open(csv_path) as fh:
        assert all(r["judged"] == "False" and r["success_rate"] == "nan" for r in csv.DictReader(fh))
