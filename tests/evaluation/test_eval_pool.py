"""Many trials at once: the local pool (2 workers on fake trials through the ``runner`` seam), rows streamed to
``trials.jsonl`` as trials finish, an interrupted evaluation resumed, and the Ray path on a local Ray instance
(skipped where Ray is not installed)."""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation import harness
from tbbf_planner.evaluation.harness import EvaluationConfig, Trial, attribute, plan_trials, run_evaluation
from tbbf_planner.evaluation.pool import JsonlSink, read_jsonl, ray_available, run_local


def fake_row(trial: Trial, config: EvaluationConfig, *, success: bool) -> dict:
    row = harness._blank_row(trial, config)
    row.update(success=success, verdict="success" if success else "failed", transfer="solved", timing="ok",
               simulation="success" if success else "failed", failed_criteria="" if success else "object_pose")
    row.update(attribute(row))
    return row


class SlowRunner:
    """Sleeps ``delay(seed)`` s per trial and records how many trials ran at the same time."""

    def __init__(self, delay=lambda seed: 0.05):
        self.delay, self.lock, self.now, self.peak, self.calls = delay, threading.Lock(), 0, 0, []

    def __call__(self, trial, config, folder):
        with self.lock:
            self.now += 1
            self.peak = max(self.peak, self.now)
            self.calls.append(trial.key)
        time.sleep(self.delay(trial.seed))
        with self.lock:
            self.now -= 1
        return fake_row(trial, config, success=trial.seed % 3 != 0)


def test_two_workers_run_two_trials_at_once_and_stream_rows_as_they_finish(tmp_path):
    trials = plan_trials(["paper_stamping"], ["sim"], range(6))
    # seed 0 is slow: with two workers the other five finish (and are streamed) before it
    runner = SlowRunner(delay=lambda seed: 0.6 if seed == 0 else 0.05)
    seen = []
    rows = run_evaluation(trials, EvaluationConfig(), tmp_path, runner=runner, workers=2,
                          progress=lambda d, n, r: seen.append((d, n, None if r is None else r["seed"])))
    assert runner.peak == 2 and sorted(runner.calls) == sorted(t.key for t in trials)
    assert [r["seed"] for r in rows] == list(range(6))  # returned in trial order
    assert seen[0] == (0, 6, None) and [d for d, _, _ in seen[1:]] == [1, 2, 3, 4, 5, 6]
    assert seen[-1][2] == 0  # the slow trial arrived last
    streamed = read_jsonl(tmp_path / "trials.jsonl")
    assert [r["seed"] for r in streamed] == [s for _, _, s in seen[1:]]
    assert sum(not r["success"] for r in streamed) == 2  # seeds 0 and 3


def test_one_worker_runs_in_order(tmp_path):
    runner = SlowRunner()
    run_evaluation(plan_trials(["paper_stamping"], ["sim"], range(3)), EvaluationConfig(), tmp_path, runner=runner)
    assert runner.peak == 1 and runner.calls == [f"paper_stamping_sim_{k:06d}" for k in range(3)]


def test_an_interrupted_evaluation_resumes_where_it_stopped(tmp_path):
    trials = plan_trials(["paper_stamping", "board_rolling"], ["sim"], range(3))

    class Interrupt(Exception):
        pass

    def dies_at_the_fourth(trial, config, folder):
        if len(calls) == 3:
            raise Interrupt
        calls.append(trial.key)
        return fake_row(trial, config, success=True)

    calls: list = []
    with pytest.raises(Interrupt):
        run_evaluation(trials, EvaluationConfig(), tmp_path, runner=dies_at_the_fourth)
    assert len(read_jsonl(tmp_path / "trials.jsonl")) == 3 and len(list((tmp_path / "trials").glob("*.json"))) == 3
    first = list(calls)
    runner = SlowRunner(delay=lambda seed: 0.0)
    rows = run_evaluation(trials, EvaluationConfig(), tmp_path, runner=runner, workers=2)
    assert len(rows) == 6 and not set(runner.calls) & set(first) and len(runner.calls) == 3
    streamed = read_jsonl(tmp_path / "trials.jsonl")
    assert sorted(r["seed"] for r in streamed) == sorted(t.seed for t in trials) and len(streamed) == 6


def test_the_jsonl_sink_writes_whole_lines_and_the_reader_skips_a_cut_one(tmp_path):
    sink = JsonlSink(tmp_path / "t.jsonl")
    threads = [threading.Thread(target=lambda k=k: [sink.append({"k": k, "i": i, "pad": "x" * 5000})
                                                    for i in range(20)]) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    with open(tmp_path / "t.jsonl", "a") as fh:
        fh.write('{"k": 9, "i"')  # a writer killed mid-line
    rows = read_jsonl(tmp_path / "t.jsonl")
    assert len(rows) == 80 and {(r["k"], r["i"]) for r in rows} == {(k, i) for k in range(4) for i in range(20)}


def test_bad_worker_counts_are_named_errors():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValidationError) as exc:
            list(run_local([(0, ())], lambda: {}, workers=bad))
        assert exc.value.field == "--workers"


def test_a_runner_error_stops_the_pool_and_is_raised(tmp_path):
    def boom(trial, config, folder):
        raise RuntimeError(f"trial {trial.key} broke")

    with pytest.raises(RuntimeError, match="broke"):
        run_evaluation(plan_trials(["paper_stamping"], ["sim"], range(4)), EvaluationConfig(), tmp_path,
                       runner=boom, workers=2)


@pytest.mark.skipif(not ray_available(), reason="Ray is not installed (pip install 'tbbf_planner[ray]')")
def test_the_ray_path_runs_the_trials_as_tasks_on_a_local_ray_instance(tmp_path):
    import os

    def ray_runner(trial, config, folder):  # defined here: Ray ships it by value (not importable by name)
        import os

        from tbbf_planner.evaluation import harness

        row = harness._blank_row(trial, config)
        row.update(success=trial.seed != 1, verdict="success" if trial.seed != 1 else "failed", pid=os.getpid())
        return row

    trials = plan_trials(["paper_stamping"], ["sim", "com"], range(2))
    rows = run_evaluation(trials, EvaluationConfig(), tmp_path, runner=ray_runner, ray=True)
    assert [r["seed"] for r in rows] == [t.seed for t in trials]
    assert [r["success"] for r in rows] == [t.seed != 1 for t in trials]
    assert all(r["pid"] != os.getpid() for r in rows)  # ran in Ray's worker processes
    assert len(read_jsonl(tmp_path / "trials.jsonl")) == 4
    cached = json.loads((tmp_path / "trials" / f"{trials[0].key}.json").read_text())
    assert cached["seed"] == 0


def test_an_interrupted_pool_stops_the_trial_processes_still_running(tmp_path):
    """One trial fails at once while the other's process would run a minute: the evaluation stops in
    seconds, the other process is killed, and its row is not cached (a rerun runs it again)."""
    import subprocess

    procs = []

    def runner(trial, config, folder):
        if trial.seed == 0:
            time.sleep(0.5)
            raise KeyboardInterrupt
        proc = subprocess.Popen(["sleep", "60"])
        procs.append(proc)
        with harness._LIVE_LOCK:
            harness._LIVE.add(proc)
        try:
            proc.wait()
        finally:
            with harness._LIVE_LOCK:
                harness._LIVE.discard(proc)
        return fake_row(trial, config, success=True)

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        run_evaluation(plan_trials(["paper_stamping"], ["sim"], range(2)), EvaluationConfig(), tmp_path,
                       runner=runner, workers=2)
    assert time.perf_counter() - t0 < 20 and len(procs) == 1 and procs[0].poll() is not None
    assert not list((tmp_path / "trials").glob("*.json")) and not harness._LIVE


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_trial_process_dies_with_the_worker_that_started_it(tmp_path):
    """A worker killed without cleanup (a Ray task cancelled with force=True) leaves no trial process."""
    import os
    import signal
    import subprocess
    import time

    pid_file = tmp_path / "child.pid"
    parent = (
        "import subprocess, sys\n"
        "from tbbf_planner._runtime import trial_preexec\n"
        "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], preexec_fn=trial_preexec(60))\n"
        f"open({str(pid_file)!r}, 'w').write(str(p.pid))\n"
        "p.wait()\n")
    worker = subprocess.Popen([sys.executable, "-c", parent])
    deadline = time.monotonic() + 30
    while not (pid_file.is_file() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.05)
    child = int(pid_file.read_text())
    os.kill(worker.pid, signal.SIGKILL)
    worker.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            return
        # a zombie reaped by init is gone too; read its state where /proc has it
        stat = Path(f"/proc/{child}/stat")
        if stat.is_file() and stat.read_text().split()[2] == "Z":
            return
        time.sleep(0.05)
    os.kill(child, signal.SIGKILL)
    pytest.fail("the trial process outlived its killed worker")
