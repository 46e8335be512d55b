"""Running many trials at once: a local pool of N workers, or Ray tasks, with rows streamed as they finish.

Each trial already runs in a capped process of its own (:func:`~tbbf_planner.evaluation.harness.run_trial_isolated`),
so the local pool's workers are threads that each start one trial process and wait for it: N workers keep
N trial processes busy. With Ray (``ray.init()`` on this machine, or ``ray.init(address)`` on a cluster)
every trial is one Ray task that runs the same runner on a Ray worker; results are collected with
``ray.wait`` in the order they finish. Ray is an optional dependency (the ``ray`` extra), imported only
when asked for.

:class:`JsonlSink` appends one JSON row per line to ``trials.jsonl`` with a single ``write`` of the whole
line on a file opened for appending, so a reader (or a killed evaluation) never sees half a row.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from tbbf_planner.errors import ValidationError

__all__ = ["JsonlSink", "run_local", "run_ray", "read_jsonl", "ray_available"]

log = logging.getLogger(__name__)

#: one job: (index, the runner's positional arguments); the runner returns a row
Job = tuple[int, tuple]


class JsonlSink:
    """Appends rows to a JSON-lines file, one whole line per ``os.write`` (thread-safe)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()

    def append(self, row: dict[str, Any]) -> None:
        line = (json.dumps(_jsonable(row), allow_nan=True) + "\n").encode()
        with self._lock:
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, line)
            finally:
                os.close(fd)


def _jsonable(row: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in row.items():
        if hasattr(v, "item") and callable(v.item):  # numpy scalars
            v = v.item()
        out[k] = v
    return out


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``trials.jsonl``; a last line cut short by a killed writer is skipped (logged)."""
    rows = []
    p = Path(path)
    if not p.is_file():
        return rows
    for n, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("%s line %d is not a whole JSON row; skipped", p, n)
    return rows


def _check_workers(workers: int) -> int:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValidationError(f"workers = {workers!r}", field="--workers", expected="a whole number >= 1")
    return workers


def run_local(jobs: Sequence[Job], runner: Callable[..., dict], *, workers: int = 1,
              on_abort: Callable[[], Any] | None = None) -> Iterator[tuple[int, dict]]:
    """Run ``runner(*args)`` for every job on ``workers`` threads; yields ``(index, row)`` as each finishes.

    With one worker the jobs run in order in this thread. An exception in a runner, an interruption
    (Ctrl-C) or the caller's leaving the loop is raised here (the evaluation stops; rows already yielded
    are kept by the caller) after the jobs not yet started are cancelled and ``on_abort()`` has stopped
    the running ones (so the pool does not wait for them)."""
    _check_workers(workers)
    if workers == 1:
        for idx, args in jobs:
            yield idx, runner(*args)
        return
    pending_jobs = iter(jobs)
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="tbbf-trial") as ex:
        running = {}

        def submit_next() -> bool:
            try:
                idx, args = next(pending_jobs)
            except StopIteration:
                return False
            running[ex.submit(runner, *args)] = idx
            return True

        for _ in range(workers):  # submit lazily: an interrupted evaluation leaves no queue behind
            if not submit_next():
                break
        try:
            while running:
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in finished:
                    idx = running.pop(fut)
                    yield idx, fut.result()
                    submit_next()
        except BaseException:
            for fut in running:
                fut.cancel()
            if on_abort is not None:
                on_abort()
            raise


def ray_available() -> bool:
    """Whether ``import ray`` works here."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def run_ray(jobs: Sequence[Job], runner: Callable[..., dict], *, address: str | None = None,
            max_in_flight: int | None = None, num_cpus: float = 1.0) -> Iterator[tuple[int, dict]]:
    """Run every job as a Ray task (``runner`` shipped to the workers by Ray's serialiser); yields
    ``(index, row)`` in the order tasks finish.

    ``address`` None starts (or joins) a Ray instance on this machine (``ray.init()``), else connects to
    that cluster (``ray.init(address=...)``). A Ray instance this call started is shut down at the end.
    ``max_in_flight`` (default: the cluster's CPUs) bounds the tasks submitted at once, so an
    interrupted evaluation leaves few tasks behind; ``num_cpus`` is each task's CPU request."""
    try:
        import ray
    except ImportError as exc:
        raise ValidationError("--ray needs Ray, which is not installed", field="--ray",
                              expected="pip install 'tbbf_planner[ray]' (or run without --ray)") from exc
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, log_to_driver=False, include_dashboard=False,
                 **({"num_cpus": os.cpu_count() or 1} if address is None else {}))
    try:
        remote = ray.remote(num_cpus=num_cpus, max_retries=0)(runner)
        cap = max_in_flight or max(1, int(ray.cluster_resources().get("CPU", 1) // max(num_cpus, 1e-9)))
        todo: Iterable[Job] = iter(jobs)
        refs: dict[Any, int] = {}

        def submit(n: int) -> None:
            for _ in range(n):
                try:
                    idx, args = next(todo)
                except StopIteration:
                    return
                refs[remote.remote(*args)] = idx

        submit(cap)
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    idx = refs.pop(ref)
                    yield idx, ray.get(ref)
                submit(cap - len(refs))
        finally:
            for ref in refs:
                ray.cancel(ref, force=True)
    finally:
        if started:
            ray.shutdown()

