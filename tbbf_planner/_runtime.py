"""Process-level settings the command-line entry points apply before any work.

glibc's malloc keeps at most 7 freed chunks per size class in its per-thread cache (tcache) by default.
Drake's SAP solver builds its contact problem anew every step, one heap object per contact polygon, so a
contact-rich simulation spends a third of its time in malloc / free falling through to the shared bins
(``perf``, plate scrubbing, Drake 1.51: ``_int_malloc``, ``unlink_chunk``, ``malloc_consolidate``). A cache
of 1024 chunks per class makes that run 10-20 % faster (peak memory 266 against 264 MB). The count is read from
``GLIBC_TUNABLES`` when the process starts, so :func:`tune_allocator` re-executes the program once with
it set. Library users who want the same: start Python with
``GLIBC_TUNABLES=glibc.malloc.tcache_count=1024``. ``TBBF_TUNE_MALLOC=0`` turns it off.
"""

from __future__ import annotations

import logging
import math
import os
import platform
import signal
import sys
from collections.abc import Callable

log = logging.getLogger(__name__)

TCACHE_COUNT = 1024
_MARK = "TBBF_MALLOC_TUNED"


def allocator_env(environ: dict | None = None) -> dict | None:
    """The environment to re-execute with, or None where nothing is to be done.

    Nothing on a system other than Linux with glibc, where the user turned it off
    (``TBBF_TUNE_MALLOC=0``), where this process is already the re-executed one, or where the user's own
    ``GLIBC_TUNABLES`` sets the tcache count.
    """
    env = dict(os.environ if environ is None else environ)
    if sys.platform != "linux" or platform.libc_ver()[0] != "glibc":
        return None
    if env.get("TBBF_TUNE_MALLOC", "1") == "0" or env.get(_MARK):
        return None
    tun = env.get("GLIBC_TUNABLES", "")
    if "glibc.malloc.tcache_count" in tun:
        return None
    env["GLIBC_TUNABLES"] = ":".join(filter(None, [tun, f"glibc.malloc.tcache_count={TCACHE_COUNT}"]))
    env[_MARK] = "1"
    return env


def tune_allocator() -> None:
    """Re-execute this program with :func:`allocator_env` (returns where nothing is to be done).

    Call it first thing in a program's ``main`` when it was started from the command line, never from
    library code: the process is replaced.
    """
    env = allocator_env()
    argv = list(getattr(sys, "orig_argv", []) or [])
    if env is None or len(argv) < 2 or not sys.executable:
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        os.execve(sys.executable, [sys.executable, *argv[1:]], env)
    except OSError as exc:  # not fatal: the program runs with the default allocator settings
        log.debug("could not re-execute with GLIBC_TUNABLES: %s", exc)


def trial_preexec(seconds: float) -> Callable[[], None]:
    """A ``preexec_fn`` capping the child's CPU time (SIGXCPU at ``seconds``, SIGKILL 10 s later) and, on
    Linux, tying its life to its parent's (``PR_SET_PDEATHSIG``: SIGKILL when the parent dies): a trial
    process never outlives the worker that waits for it, such as a Ray task cancelled with ``force=True``,
    whose worker process is killed without running any cleanup."""
    def limit() -> None:
        import resource

        soft = max(1, math.ceil(seconds))
        resource.setrlimit(resource.RLIMIT_CPU, (soft, soft + 10))
        _die_with_parent()

    return limit


def _die_with_parent() -> None:
    """``prctl(PR_SET_PDEATHSIG, SIGKILL)`` in this (just forked) process, where the C library has it."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # no prctl: the interrupt handler still kills the trials it knows
        pass
