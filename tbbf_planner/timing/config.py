"""The retiming's knobs (:class:`TimingConfig`) and result (:class:`TimingResult`, :class:`TimingStatus`)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from tbbf_planner.errors import ValidationError
from tbbf_planner.trajectory import TimedTrajectory

__all__ = ["TimingConfig", "TimingStatus", "TimingResult"]


class TimingStatus(enum.StrEnum):
    OK = "ok"
    LIMITS_SLOWED = "limits_slowed"  # a demonstration-timed piece had to be slowed to respect the limits
    FAILED = "failed"


@dataclass(frozen=True)
class TimingConfig:
    """Knobs of the retiming (fractions apply to the datasheet limits of ``models/panda/limits.yaml``)."""

    velocity_fraction: float = 0.9
    acceleration_fraction: float = 0.9
    jerk_fraction: float = 0.9
    torque_fraction: float = 0.9
    approach_speed_fraction: float = 0.4  # Grasp/Release approaches move slower than transports
    use_speed_scale: float = 1.0
    gripper_dwell: float = 0.8  # s: the Franka Hand's 40 mm finger stroke at 0.05 m/s
    approach_path_tolerance: float = 0.005  # m, Ruckig straight-line deviation allowed in Grasp/Release
    # rad: a Grasp/Release is Ruckig's line only where it passes every knot of the piece this close
    knot_tolerance: float = 1e-6
    gridpoints: int = 120
    verify_rate_hz: float = 1000.0
    output_rate_hz: float = 200.0
    tolerance: float = 0.01  # 1 % over a limit counts as a violation
    slowdown_warning: float = 3.0  # a piece slowed more than this by the verification is named in the message
    boundary_window: int = 3  # knots a segment boundary may move to reach a rest point
    contact_filter_s: float = 0.05  # s, low-pass of the Use contact wrench feed-forward
    contact_force_min: float = 1.0  # N, below this the Use feed-forward is zero (no contact)
    cross_check_drake: bool = True
    # TOPPRA's path parameter over the knots: see ToppraRetimer.path_knots
    path_parameter: str = "blend"
    # TOPPRA's grid also holds every knot and interval midpoint (see ToppraRetimer.grid)
    grid_at_knots: bool = True
    # m: where the chord between two knots of a TOPPRA piece brings the TCP below ``dip_height`` (base
    # frame z, the table top at 0), the cubic may take the TCP at most ``dip_tolerance`` lower than the
    # chord's lowest point (ToppraRetimer.within_limits): lower, a held object is pressed into the table
    dip_tolerance: float = 0.001
    dip_height: float = 0.2

    def __post_init__(self) -> None:
        for name in ("velocity_fraction", "acceleration_fraction", "jerk_fraction", "torque_fraction",
                     "approach_speed_fraction", "use_speed_scale"):
            v = getattr(self, name)
            if not 0.0 < v <= (10.0 if name == "use_speed_scale" else 1.0):
                raise ValidationError(f"{name} = {v}", field=name, expected="in (0, 1] (use_speed_scale in (0, 10])")
        if not self.knot_tolerance > 0.0:
            raise ValidationError(f"knot_tolerance = {self.knot_tolerance}", field="knot_tolerance",
                                  expected="> 0 (rad)")
        if not self.slowdown_warning >= 1.0:
            raise ValidationError(f"slowdown_warning = {self.slowdown_warning}", field="slowdown_warning",
                                  expected=">= 1 (a slow-down factor)")
        if not (self.dip_tolerance > 0.0 and self.dip_height == self.dip_height):
            raise ValidationError(f"dip_tolerance = {self.dip_tolerance}, dip_height = {self.dip_height}",
                                  field="dip_tolerance", expected="dip_tolerance > 0 (m), dip_height a number (m)")
        if self.path_parameter not in ("demo_time", "chord", "blend"):
            raise ValidationError(f"path_parameter = {self.path_parameter!r}", field="path_parameter",
                                  expected="'demo_time', 'chord' or 'blend'")


@dataclass
class TimingResult:
    """Status, the timed trajectory, and the verification table (per segment and limit family).

    Attributes:
        status: OK, LIMITS_SLOWED (a Use or Delay piece was slowed below its demonstration pace) or FAILED.
        trajectory: the timed trajectory (None where a piece could not be planned).
        verification: one row per piece and limit family: ``segment``, ``therblig``, ``family``,
            ``max_ratio`` (largest use of the datasheet limit at 1 kHz) and ``satisfied``.
        pieces: one row per piece: ``segment``, ``therblig``, ``method``, ``start_s``, ``duration_s``,
            ``slowdown``, ``drake_toppra_s``, ``demo_span_s``, ``note``.
        duration: s, the trajectory's length.
        drake_toppra_duration, toppra_duration: s, the transports' total by Drake's Toppra and by this
            planner's TOPPRA (before the verification's slow-down); None where there are none.
        solve_time: s of wall-clock time.
        message: the notes (slowed pieces, violated limits, the failure), ``"; "``-joined.
    """

    status: TimingStatus
    trajectory: TimedTrajectory | None
    verification: list[dict[str, Any]] = field(default_factory=list)
    pieces: list[dict[str, Any]] = field(default_factory=list)
    duration: float = 0.0
    drake_toppra_duration: float | None = None
    toppra_duration: float | None = None
    solve_time: float = 0.0
    message: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status.value, "duration_s": self.duration, "toppra_duration_s": self.toppra_duration,
                "drake_toppra_duration_s": self.drake_toppra_duration, "solve_time_s": self.solve_time,
                "pieces": self.pieces, "verification": self.verification, "message": self.message}
