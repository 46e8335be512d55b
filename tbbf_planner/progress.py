"""The command line's progress bars: the console side of the library's ``progress`` callbacks.

Library calls that take a while (:func:`tbbf_planner.sim.simulate.simulate`, the segmentation training,
the benchmarks) take a ``progress(done, total)`` callback and never touch the console. The verbs of the
CLI turn one into a rich bar with :func:`progress_bar`; it yields None (no callback, nothing drawn)
when the output is not a terminal, or when the verb was asked for quiet or JSON output.

Light at load time: rich is imported only when a bar is drawn.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["progress_bar", "bars_wanted"]

Callback = Callable[[float, float], None]


def bars_wanted(*, quiet: bool = False, json: bool = False, stream=None) -> bool:
    """Whether a verb draws bars: its output ``stream`` (default stdout) is a terminal and neither
    ``quiet`` nor ``json`` output was asked for."""
    stream = sys.stdout if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    return not quiet and not json and bool(isatty and isatty())


@contextmanager
def progress_bar(description: str, *, enabled: bool, unit: str = "", console=None,
                 waiting: str | None = None) -> Iterator[Callback | None]:
    """A rich progress bar for the duration of the ``with`` block.

    Args:
        description: the bar's label once the first ``progress(done, total)`` call arrives.
        enabled: draw it (see :func:`bars_wanted`); False yields None.
        unit: shown after ``done/total`` (e.g. ``"s"`` for simulated seconds, ``"epochs"``).
        console: the ``rich.console.Console`` to draw on (default: a new one on stdout).
        waiting: the label (with a spinner) shown until the first call, for work before the measured part.

    Yields:
        ``progress(done, total)`` to hand to the library call, or None when not ``enabled``.
    """
    if not enabled:
        yield None
        return
    from rich.progress import BarColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    digits = 1 if unit == "s" else 0
    columns = (SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[shown]}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=False) as prog:
        task = prog.add_task(waiting or description, total=None, shown="")

        def update(done: float, total: float) -> None:
            shown = f"{done:.{digits}f}/{total:.{digits}f}" + (f" {unit}" if unit else "")
            prog.update(task, description=description, completed=float(done), total=float(total), shown=shown)

        yield update
