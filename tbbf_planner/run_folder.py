"""A run owns its output folder: a lock, a manifest written first, an earlier run's files moved aside, the
verdict written last.

:class:`RunFolder` is a context manager::

    with RunFolder(out, command="solve", inputs={"problem": str(src)}) as run:
        ...                      # write artefacts into run.path
        run.finish("success")    # the verdict

- It takes an exclusive lock (``.tbbf.lock``, ``fcntl.flock``): a second run into the same folder at the
  same time is a named error, not a mix of both runs' files.
- ``manifest.json`` says ``"running"`` before anything else is written; on leaving the block it says the
  verdict given to :meth:`RunFolder.finish`, ``"interrupted"`` after Ctrl-C, ``"error"`` (with the
  message) after an exception. A folder whose manifest says ``"running"`` while no process holds its lock
  was left by a run that died: :func:`read_status` reports it as ``"interrupted"``.
- The files an earlier run left (every artefact name of :data:`ARTEFACTS`) are moved into ``previous/``
  (replacing an older ``previous/``), so nothing computed is lost and nothing stale sits beside the new
  verdict. Files of other names are never touched.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from tbbf_planner.errors import ValidationError
from tbbf_planner.io import write_json

__all__ = ["ARTEFACTS", "MANIFEST", "RunFolder", "read_status"]

MANIFEST = "manifest.json"
LOCK = ".tbbf.lock"
PREVIOUS = "previous"
#: the names a run writes into its folder (see :mod:`tbbf_planner.pipeline`)
ARTEFACTS = ("manifest.json", "joint_path.npz", "report.json", "result.json", "trajectory.npz", "timing.json",
             "report_timed.json", "sim_report.json", "scene_new.json", "summary.json", "trajectory.png", "sim.png",
             "tcp_paths.png", "replay.html", "segments.json", "bindings.json", "tbbf.log", "registration.json",
             "overlay.png", "scene_true.json")


class RunFolder:
    """The output folder of one run (see the module docstring)."""

    def __init__(self, path: str | Path, *, command: str, inputs: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.command = command
        self.inputs = dict(inputs or {})
        self._lock_fd: int | None = None
        self._verdict: str | None = None
        self._details: dict[str, Any] = {}
        self._started = 0.0

    # ------------------------------------------------------------------ context
    def __enter__(self) -> RunFolder:
        if self.path.exists() and not self.path.is_dir():
            raise ValidationError("the output must be a folder, not a file", file=self.path, field="-o",
                                  expected="a folder")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise ValidationError(f"cannot write there ({exc.strerror})", file=self.path, field="-o",
                                  expected="a writable folder") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ValidationError("another run is writing to this folder", file=self.path, field="-o",
                                  expected="a folder no other tbbf run is using") from None
        self._lock_fd = fd
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._move_aside()
        self._started = time.time()
        self._write("running")
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is KeyboardInterrupt:
                self._write("interrupted")
            elif exc_type is not None:
                self._details.setdefault("error", f"{exc_type.__name__}: {exc}")
                self._write("error")
            else:
                self._write(self._verdict or "done")
        finally:
            if self._lock_fd is not None:
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
                os.close(self._lock_fd)
                self._lock_fd = None
        return False

    def finish(self, verdict: str, **details: Any) -> None:
        """The run's verdict (e.g. ``"success"``, ``"failed"``, ``"infeasible"``), written on leaving."""
        self._verdict = verdict
        self._details.update(details)

    # ------------------------------------------------------------------ internals
    def _move_aside(self) -> None:
        left = [n for n in ARTEFACTS if (self.path / n).exists()]
        if not left:
            return
        prev = self.path / PREVIOUS
        if prev.is_dir():
            shutil.rmtree(prev)
        prev.mkdir()
        for n in left:
            os.replace(self.path / n, prev / n)

    def _write(self, status: str) -> None:
        d = {"format": "tbbf-run", "version": 1, "status": status, "command": self.command, "inputs": self.inputs,
             "pid": os.getpid(), "started": self._started, "updated": time.time(), **self._details}
        write_json(self.path / MANIFEST, d)


def read_status(folder: str | Path) -> dict[str, Any] | None:
    """The manifest of a run folder (None if it has none); a ``"running"`` manifest whose run holds no lock
    any more reads ``"interrupted"``."""
    folder = Path(folder)
    f = folder / MANIFEST
    if not f.is_file():
        return None
    try:
        d = json.loads(f.read_text())
    except (OSError, ValueError):
        return {"status": "unreadable"}
    if d.get("status") == "running" and (folder / LOCK).exists():
        try:
            fd = os.open(folder / LOCK, os.O_RDWR)
        except OSError:
            return d
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return d  # the run is alive
        else:
            fcntl.flock(fd, fcntl.LOCK_UN)
            d["status"] = "interrupted"
        finally:
            os.close(fd)
    return d
