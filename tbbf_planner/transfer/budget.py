"""The budget of one transfer: how much of it is left, counted in deterministic work or on a clock.

The default budget (``clock="work"``) counts WORK, not time: every consumer charges what it did in
work-seconds (ws), a cost model of the CPU seconds that work takes (calibrated below), so the same problem gets
the same share of work — hence the same iterations, the same plan and the same verdict — however loaded
the machine is. What is charged (:class:`Ledger`, by kind):

* ``"ipopt"``: one IPOPT solve, :func:`ipopt_work` — the NLP's build plus its iterations, each weighted by
  the problem's size (knots and constraint rows); a solve is given ``max_iter`` from what is left
  (:meth:`Budget.iterations`), never a CPU-time limit of the budget's;
* ``"fatrop"``: one Fatrop solve, the same model times :data:`FATROP_FACTOR`;
* ``"drake"``: one Drake solve, :func:`drake_work` — per constraint evaluation (deterministic: SNOPT's and
  IPOPT's evaluations follow from the program alone);
* ``"ik"``: the inverse kinematics the grasp search and the warm starts compute (:class:`WorkKin`), per
  call and Gauss-Newton iteration;
* ``"candidate"``: one candidate scored by the grasp search (a warm start of a plan turned another way),
  :func:`candidate_work`, per knot; ``"check"``: one grasp of an object checked along its contact runs
  (:func:`check_work`);
* ``"presolve_ik"``, ``"presolve_plan"``, ``"presolve_gaps"``: the presolve's
  (:mod:`~tbbf_planner.transfer.presolve`) inverse kinematics (:func:`presolve_ik_work`), the plans it
  builds for other grasps (:func:`presolve_plan_work`, per knot) and its checks of the wrist's gaps
  (:func:`presolve_gap_work`, per knot checked), within its own share of :data:`PRESOLVE_WS`
  (:meth:`Budget.within`).

Calibration (2-core AMD EPYC, shared and heavily loaded — load average 5-13 —, CPU only, single-threaded
solves with ``OMP_NUM_THREADS=1``, fresh 60-s problems of :mod:`~tbbf_planner.transfer.fresh_bench`): the
IPOPT constants are a least-squares fit of the CPU seconds of 23 lifted-formulation solves (seeds
2004-2013; 130-180 knots, 1700-4000 rows: 12-27 ms per iteration, 0.10-0.25 s per build; median relative
error of the fit 21 % per solve), the inverse kinematics' of the 36 000 IK calls of the same problems, a
candidate's and a grasp check's of the search's work besides its inverse kinematics on four cluttered
problems (0.33-0.43 ms per knot; 39-48 ms per check). :data:`OVERHEAD` is the median over those ten
problems of their whole CPU time over the CPU time of the pieces charged (what nobody charges: the
presolve, reports, the active set's checks, knot refinement's gaps, plan building). Checked on 20 fresh
problems (seeds 2004-2013 and 3101-3110, two of those used for the candidates' constant), the work charged
over the CPU time used was 0.91 in the median (0.66-1.17), so the default 30 ws buys about what 30 CPU s
bought on that machine under that load; on an unloaded machine, where the same work takes fewer CPU
seconds, it buys less than 30 CPU s do (by the load's inflation of CPU time, 1.3-2x; not measured: no
unloaded machine was at hand). Under load, charged work runs slower in seconds but no differently.

The presolve's constants were measured on the same machine under load like the above (load average 6-7):
24 presolves (the ten fresh 60-s problems of seeds 2004 and 3103, and the blocked and the free foam-block
layouts of the presolve's tests, twice) and 119 plans built for other grasps (those presolves' and 36 more
of six fresh problems, with and without a turn of the grasp about the fingers' axis). A plan's cost is a
least-squares fit per knot, per knot and scene object (its obstacle boxes) and per knot of a rolled grasp
(the held segment's rotations re-derived; median relative error 28 %); a gap check's 0.39 ms + 0.23 ms per
knot checked (179 checks); the IK calls (338) fitted 0.13 ms + 0.10 ms per iteration, near enough to
:class:`WorkKin`'s constants, which are kept. :data:`PRESOLVE_OVERHEAD` is the median of a presolve's whole
CPU time over its pieces' model (1.03; 0.81-1.94, the large ratios on presolves of 20-40 ms; 1.14 over all
their CPU time together). Those presolves took 20 ms to 2.4 CPU s (the longest, foam block flipping com
3103, checks 18 grasps of a block at its Grasp and 18 at its Use), so :data:`PRESOLVE_WS` is about the 2 CPU
s the presolve was given on a clock under that load (less on an idle machine, as above). The presolve's
work is not in :data:`OVERHEAD`'s fit (it was uncharged then, about 1 % of those problems' CPU time).

``clock="cpu"`` (this process's CPU time) or ``"wall"`` keeps the old clock budget (what is charged is still
recorded). A work budget keeps a far clock net: once this process's CPU time since the start exceeds
:data:`NET_FACTOR` times the budget plus :data:`NET_SLACK_S`, the budget counts as spent (logged), so a
pathological problem still ends; the solvers' own CPU-time limits are set to what is left of the net.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field

from tbbf_planner.errors import ValidationError

__all__ = ["BUDGET_CLOCKS", "CLOCKS", "PRESOLVE_WS", "Budget", "Ledger", "WorkKin", "candidate_work", "check_work",
           "drake_iteration_work", "drake_work", "ipopt_work", "presolve_gap_work", "presolve_ik_work",
           "presolve_plan_work"]

log = logging.getLogger(__name__)

#: the clocks a clock budget can count on: ``"cpu"``, this process's CPU time (:func:`time.process_time`),
#: ``"wall"``, the wall-clock time (:func:`time.perf_counter`)
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
#: what a budget can count: deterministic work (the default) or one of :data:`CLOCKS`
BUDGET_CLOCKS = ("work", "cpu", "wall")

#: ws per inverse-kinematics call and per Gauss-Newton iteration, and per pose of a tracked sequence
#: (:class:`WorkKin`; before :data:`OVERHEAD`)
IK_CALL_WS, IK_ITER_WS, IK_TRACK_FRAME_WS = 7.4e-5, 8.1e-5, 1.6e-4
#: the uncharged work's factor (see the module's calibration)
OVERHEAD = 1.25
#: ws per IPOPT iteration: per knot and per constraint row of the NLP (before :data:`OVERHEAD`)
IPOPT_ITER_PER_KNOT, IPOPT_ITER_PER_ROW = 1.19e-5, 5.45e-6
#: ws of building one IPOPT NLP: per knot and per constraint row (before :data:`OVERHEAD`)
IPOPT_BUILD_PER_KNOT, IPOPT_BUILD_PER_ROW = 4.5e-4, 2.6e-5
#: Fatrop's cost per solve over IPOPT's model of the same NLP (its staged build and CasADi's AD Hessian;
#: measured on the moved stamp and plate scrubbing: 3.05 and 1.63 CPU s per solve, 3.6 and 2.0 ws charged)
FATROP_FACTOR = 2.5
#: ws per constraint evaluation (one knot's rows of one family) of a Drake solve, its program's build
#: included (measured: SNOPT on the moved plate scrubbing, 927 evaluations in 0.79 s), and per knot of one
#: major iteration (the iteration caps: an estimate, about 0.15 s per major iteration at 150 knots; before
#: :data:`OVERHEAD`)
DRAKE_EVAL_WS, DRAKE_ITER_PER_KNOT = 8.5e-4, 1e-3
#: ws per knot of one candidate the grasp search scores, and of one check of an object's grasp (the
#: inverse kinematics along its contact runs; before :data:`OVERHEAD`)
CANDIDATE_PER_KNOT, CHECK_WS = 3.7e-4, 0.043
#: ws of a plan the presolve builds for another grasp: per knot, per knot and object of the scene, and per
#: knot of a grasp turned about the fingers' axis (before :data:`PRESOLVE_OVERHEAD`)
PRESOLVE_PLAN_PER_KNOT, PRESOLVE_PLAN_PER_KNOT_OBJECT, PRESOLVE_PLAN_PER_ROLLED_KNOT = 4.4e-5, 1.15e-5, 1.08e-4
#: ws of the presolve's check of the wrist's gaps: per call and per knot checked (before :data:`PRESOLVE_OVERHEAD`)
PRESOLVE_GAP_CALL_WS, PRESOLVE_GAP_PER_KNOT = 3.9e-4, 2.3e-4
#: the presolve's uncharged work's factor (its whole CPU time over its charged pieces', see the module)
PRESOLVE_OVERHEAD = 1.05
#: ws, the presolve's share of a work budget (s of a clock budget's clock): its checks stop, with no verdict,
#: when it is spent
PRESOLVE_WS = 2.0
#: the least iterations a solver is given (a budget spent still gets one short solve, so that a result exists)
MIN_SOLVER_ITERS = 3
#: the safety net of a work budget: CPU seconds since its start, this times its ws plus NET_SLACK_S
NET_FACTOR, NET_SLACK_S = 4.0, 30.0


def ipopt_iteration_work(n_knots: int, n_rows: int) -> float:
    """ws of one IPOPT iteration on an NLP of ``n_knots`` knots and ``n_rows`` constraint rows."""
    return OVERHEAD * (IPOPT_ITER_PER_KNOT * n_knots + IPOPT_ITER_PER_ROW * n_rows)


def ipopt_build_work(n_knots: int, n_rows: int) -> float:
    """ws of building an IPOPT NLP of ``n_knots`` knots and ``n_rows`` constraint rows."""
    return OVERHEAD * (IPOPT_BUILD_PER_KNOT * n_knots + IPOPT_BUILD_PER_ROW * n_rows)


def ipopt_work(n_knots: int, n_rows: int, iterations: int) -> float:
    """ws of one IPOPT solve: its build and ``iterations`` iterations."""
    return ipopt_build_work(n_knots, n_rows) + max(int(iterations), 0) * ipopt_iteration_work(n_knots, n_rows)


def drake_work(evaluations: int) -> float:
    """ws of one Drake solve that evaluated its constraints ``evaluations`` times."""
    return OVERHEAD * DRAKE_EVAL_WS * max(int(evaluations), 0)


def drake_iteration_work(n_knots: int) -> float:
    """ws of one major iteration of a Drake solve of ``n_knots`` knots (its iteration caps)."""
    return OVERHEAD * DRAKE_ITER_PER_KNOT * n_knots


def candidate_work(n_knots: int) -> float:
    """ws of one grasp-search candidate's warm start on a plan of ``n_knots`` knots."""
    return OVERHEAD * CANDIDATE_PER_KNOT * max(int(n_knots), 1)


def check_work() -> float:
    """ws of one check of an object's grasp by the grasp search (its contact runs' inverse kinematics)."""
    return OVERHEAD * CHECK_WS


def presolve_ik_work(iterations: int) -> float:
    """ws of one inverse-kinematics call of the presolve that took ``iterations`` Gauss-Newton iterations."""
    return PRESOLVE_OVERHEAD * (IK_CALL_WS + IK_ITER_WS * max(int(iterations), 0))


def presolve_plan_work(n_knots: int, n_objects: int, rolled: bool) -> float:
    """ws of one plan of ``n_knots`` knots the presolve builds (another grasp's retargeting) in a scene of
    ``n_objects`` objects, with a grasp turned about the fingers' axis where ``rolled``."""
    per_knot = PRESOLVE_PLAN_PER_KNOT + PRESOLVE_PLAN_PER_KNOT_OBJECT * max(int(n_objects), 0)
    if rolled:
        per_knot += PRESOLVE_PLAN_PER_ROLLED_KNOT
    return PRESOLVE_OVERHEAD * per_knot * max(int(n_knots), 1)


def presolve_gap_work(n_knots: int) -> float:
    """ws of one check of the wrist's gaps at ``n_knots`` knots by the presolve."""
    return PRESOLVE_OVERHEAD * (PRESOLVE_GAP_CALL_WS + PRESOLVE_GAP_PER_KNOT * max(int(n_knots), 0))


@dataclass
class Ledger:
    """The work charged so far within one transfer (ws, in all and by kind), shared by its budget and every
    share of it; ``net_hit``: whether the clock net stopped the budget."""

    work: float = 0.0
    by_kind: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    net_hit: bool = False

    def charge(self, kind: str, work: float) -> None:
        w = max(float(work), 0.0)
        self.work += w
        self.by_kind[kind] = self.by_kind.get(kind, 0.0) + w
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def to_dict(self) -> dict:
        return {"work_used_ws": self.work, "work_by_kind_ws": dict(self.by_kind), "work_counts": dict(self.counts),
                "safety_net_hit": self.net_hit}


@dataclass(frozen=True)
class Budget:
    """``seconds`` (ws of work, or s on a clock of :data:`CLOCKS`) counted on ``clock`` (a key of
    :data:`BUDGET_CLOCKS`) from ``start`` (that count's reading); ``end`` may end it earlier (a share of
    the whole, :meth:`until`). ``ledger`` holds the work charged (a work budget reads its count there);
    ``net_end``: the CPU-clock reading at which a work budget counts as spent whatever is charged."""

    seconds: float
    clock: str = "work"
    start: float = 0.0
    end: float = float("inf")
    ledger: Ledger = field(default_factory=Ledger, compare=False)
    net_end: float = float("inf")

    def __post_init__(self) -> None:
        if self.clock not in BUDGET_CLOCKS:
            raise ValidationError(f"got {self.clock!r}", field="time_clock",
                                  expected="one of " + ", ".join(BUDGET_CLOCKS))

    @classmethod
    def begin(cls, seconds: float, clock: str = "work", at: float | None = None) -> Budget:
        """A budget of ``seconds`` starting now, or at ``at`` (a reading of ``clock``, of the CPU clock for a
        work budget: its net's start); a work budget starts with a fresh ledger."""
        s = float(seconds)
        if clock == "work":
            t = time.process_time() if at is None else float(at)
            return cls(s, "work", 0.0, s, Ledger(), t + NET_FACTOR * s + NET_SLACK_S)
        if clock not in CLOCKS:
            raise ValidationError(f"got {clock!r}", field="time_clock", expected="one of " + ", ".join(BUDGET_CLOCKS))
        now = CLOCKS[clock]() if at is None else float(at)
        return cls(s, clock, now, now + s)

    def now(self) -> float:
        return self.ledger.work if self.clock == "work" else CLOCKS[self.clock]()

    def _net_spent(self) -> bool:
        if self.clock != "work" or self.ledger.net_hit:
            return self.ledger.net_hit
        if time.process_time() > self.net_end:
            self.ledger.net_hit = True
            log.warning("the transfer's clock net is hit: %.0f CPU s since the start of a %g-ws budget, "
                        "%.1f ws charged; stopping", NET_FACTOR * self.seconds + NET_SLACK_S, self.seconds,
                        self.ledger.work)
        return self.ledger.net_hit

    def left(self) -> float:
        """What is left (ws or s; negative once spent; 0 once a work budget's clock net is hit)."""
        left = self.end - self.now()
        return min(left, 0.0) if self._net_spent() else left

    def used(self) -> float:
        """What was used since the start (ws or s)."""
        return self.now() - self.start

    def spent(self) -> bool:
        return self.left() <= 0.0

    def charge(self, kind: str, work: float) -> None:
        """Charge ``work`` ws of ``kind`` (on a clock budget only recorded)."""
        self.ledger.charge(kind, work)

    def take(self, kind: str, work: float) -> bool:
        """Whether anything is left; if so, ``work`` ws of ``kind`` is charged (the step is taken)."""
        if self.spent():
            return False
        self.charge(kind, work)
        return True

    def until(self, share: float) -> Budget:
        """The same budget ending at ``share`` of its seconds (never later than it ends)."""
        return dataclasses.replace(self, end=min(self.end, self.start + share * self.seconds))

    def within(self, seconds: float) -> Budget:
        """The same budget ending ``seconds`` (ws, or s of its clock) from now (never later than it ends):
        a share of what is left, charged to the same ledger."""
        return dataclasses.replace(self, end=min(self.end, self.now() + float(seconds)))

    def net_left(self) -> float:
        """CPU s left for a solver's own time limit: what is left of a clock budget, of a work budget's net."""
        if self.clock == "work":
            return self.net_end - time.process_time()
        return self.left()

    def iterations(self, per_iteration: float, fixed: float, cap: int, seconds: float | None = None) -> int:
        """The iterations a solver may take: ``cap``, and on a work budget at most what is left after
        ``fixed`` ws, at ``per_iteration`` ws each (at least :data:`MIN_SOLVER_ITERS`); ``seconds``: a
        further limit of the solve itself (its ``max_cpu_time``, s, read as ws)."""
        if self.clock != "work" or per_iteration <= 0.0:
            return int(cap)
        room = self.left() - fixed
        if seconds is not None:
            room = min(room, float(seconds) - fixed)
        n = math.floor(room / per_iteration) if room > 0.0 else 0
        return int(min(cap, max(n, MIN_SOLVER_ITERS)))

    def to_dict(self) -> dict:
        """The work figures (:meth:`Ledger.to_dict`) and the clock net's CPU seconds of a work budget."""
        out = self.ledger.to_dict()
        if self.clock == "work":
            out["safety_net_cpu_s"] = NET_FACTOR * self.seconds + NET_SLACK_S
        return out


class WorkKin:
    """A :class:`~tbbf_planner.robot.PandaKinematics` whose inverse kinematics charges ``budget`` what it
    computed (kind ``"ik"``: :data:`IK_CALL_WS` per call and :data:`IK_ITER_WS` per Gauss-Newton iteration,
    :data:`IK_TRACK_FRAME_WS` per pose of an ``ik_track``); every other attribute is the wrapped model's.
    Under a memo (:class:`~tbbf_planner.transfer.warm_start.IKMemo`) only the calls computed are charged."""

    def __init__(self, kin, budget: Budget) -> None:
        self.kin = kin
        self.budget = budget

    def __getattr__(self, name: str):
        return getattr(self.kin, name)

    def ik(self, X_WE_target, q_init=None, **kw):
        r = self.kin.ik(X_WE_target, q_init, **kw)
        self.budget.charge("ik", OVERHEAD * (IK_CALL_WS + IK_ITER_WS * max(int(r.iterations), 0)))
        return r

    def ik_track(self, X_WE_seq, q_init=None, **kw):
        r = self.kin.ik_track(X_WE_seq, q_init, **kw)
        self.budget.charge("ik", OVERHEAD * IK_TRACK_FRAME_WS * len(X_WE_seq))
        return r
