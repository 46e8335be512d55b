"""A run owns its output folder: lock, manifest first, earlier files moved aside, verdict last."""

import json
import multiprocessing as mp
import os
import signal
import time

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.run_folder import MANIFEST, RunFolder, read_status


def test_an_earlier_runs_files_are_moved_aside_and_the_verdict_is_last(tmp_path):
    (tmp_path / "summary.json").write_text('{"success": true}')
    (tmp_path / "trajectory.npz").write_bytes(b"old")
    (tmp_path / "notes.txt").write_text("mine")  # not an artefact name: never touched
    with RunFolder(tmp_path, command="solve") as run:
        assert read_status(tmp_path)["status"] == "running"
        assert not (tmp_path / "summary.json").exists()  # nothing stale beside the new run
        run.finish("infeasible")
    assert json.loads((tmp_path / "previous" / "summary.json").read_text()) == {"success": True}
    assert (tmp_path / "previous" / "trajectory.npz").read_bytes() == b"old"
    assert (tmp_path / "notes.txt").read_text() == "mine"
    assert read_status(tmp_path)["status"] == "infeasible"


def test_interrupt_and_error_are_recorded(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with RunFolder(tmp_path / "a", command="solve"):
            raise KeyboardInterrupt
    assert read_status(tmp_path / "a")["status"] == "interrupted"
    with pytest.raises(RuntimeError):
        with RunFolder(tmp_path / "b", command="solve"):
            raise RuntimeError("boom")
    st = read_status(tmp_path / "b")
    assert st["status"] == "error" and "boom" in st["error"]


def _hold(folder, ready):
    with RunFolder(folder, command="solve"):
        ready.set()
        time.sleep(30)


def test_a_second_run_into_a_busy_folder_is_refused_and_a_dead_run_reads_interrupted(tmp_path):
    ctx = mp.get_context("fork")
    ready = ctx.Event()
    proc = ctx.Process(target=_hold, args=(tmp_path, ready))
    proc.start()
    try:
        assert ready.wait(20)
        with pytest.raises(ValidationError, match="another run"):
            with RunFolder(tmp_path, command="solve"):
                pass
        assert read_status(tmp_path)["status"] == "running"
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # a run that dies without a word
        proc.join()
    assert json.loads((tmp_path / MANIFEST).read_text())["status"] == "running"
    assert read_status(tmp_path)["status"] == "interrupted"


def test_an_output_that_is_a_file_is_a_named_error(tmp_path):
    f = tmp_path / "x"
    f.write_text("")
    with pytest.raises(ValidationError, match="folder"):
        with RunFolder(f, command="solve"):
            pass
