"""The time budget of one transfer: how much of it is left, on the clock it is counted on."""

from __future__ import annotations

import time
from dataclasses import dataclass

__all__ = ["CLOCKS", "Budget"]

#: the clocks a budget can count on: ``"cpu"``, this process's CPU time (:func:`time.process_time`:
#: the transfer is single-threaded, so on an unloaded machine it is the wall-clock time, and other jobs on
#: a shared machine do not eat the budget); ``"wall"``, the wall-clock time (:func:`time.perf_counter`)
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


@dataclass(frozen=True)
class Budget:
    """``seconds`` on ``clock`` (a key of :data:`CLOCKS`) from ``start`` (that clock's reading); ``end``
    may end it earlier (a share of the whole, :meth:`until`)."""

    seconds: float
    clock: str = "cpu"
    start: float = 0.0
    end: float = float("inf")

    @classmethod
    def begin(cls, seconds: float, clock: str = "cpu") -> Budget:
        """A budget of ``seconds`` starting now."""
        now = CLOCKS[clock]()
        return cls(float(seconds), clock, now, now + float(seconds))

    def now(self) -> float:
        return CLOCKS[self.clock]()

    def left(self) -> float:
        """Seconds left (negative once spent)."""
        return self.end - self.now()

    def used(self) -> float:
        """Seconds used since the start."""
        return self.now() - self.start

    def spent(self) -> bool:
        return self.left() <= 0.0

    def until(self, share: float) -> Budget:
        """The same budget ending at ``share`` of its seconds (never later than it ends)."""
        return Budget(self.seconds, self.clock, self.start, min(self.end, self.start + share * self.seconds))
