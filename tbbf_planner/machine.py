"""One line describing the machine a benchmark ran on (for its printed table and markdown)."""

from __future__ import annotations

import os
import platform


def describe_machine(extra: str = "") -> str:
    """CPU model, core count, load average, OS and Python version, plus ``extra`` (e.g. torch threads)."""
    cpu = platform.processor() or platform.machine() or "?"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    text = (f"{cpu}, {os.cpu_count()} cores (load {load:.1f} at the end), {platform.system()} {platform.machine()}, "
            f"Python {platform.python_version()}")
    return f"{text}, {extra}" if extra else text
