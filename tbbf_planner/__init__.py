"""tbbf_planner: a therblig-based, optimisation-based trajectory transfer planner.

From ONE demonstration of a long-horizon manipulation task (a 7-DoF Panda's states at 10 Hz plus a
scene image) and a new scene, the planner segments the demonstration into therbligs, registers the
task objects in the new scene, retargets each segment as constraints of a trajectory optimisation,
time-parameterises the result and checks it in simulation.

Notation, used throughout:

* SI units (m, rad, s, N, N·m); a unit suffix only where a value is not SI (``bbox_px``, ``angle_deg``).
* Poses in monogram notation: ``X_AB`` is the pose of frame B in frame A as a 4×4 homogeneous array;
  ``p_AB`` a position, ``R_AB`` a rotation. Frames: W world (= B, the robot base, on the table top,
  z up), E the TCP between the fingers, O an object (bottom-face centre), C the camera (OpenCV axes).
* Jacobians have rows ``[v; w]`` (linear first); wrenches are ``[force; torque]``.
* Therbligs: R, TE, D, G, U, TL, RL (:class:`Therblig`); segments are half-open ``[start, stop)``.
* The 26 state features: :data:`STATE_FEATURES`.

Heavy dependencies (pydrake, pinocchio, torch, OpenCV) load only when a part that needs them is used.
"""

from __future__ import annotations

from tbbf_planner._lazy import lazy_exports


__version__ = "0.1.0"

_EXPORTS = {
    "Therblig": "tbbf_planner.therbligs",
    "Segment": "tbbf_planner.therbligs",
    "labels_to_segments": "tbbf_planner.therbligs",
    "segments_to_labels": "tbbf_planner.therbligs",
    "Demonstration": "tbbf_planner.demo",
    "STATE_FEATURES": "tbbf_planner.demo",
    "TbbfError": "tbbf_planner.errors",
    "ValidationError": "tbbf_planner.errors",
    "TASKS": "tbbf_planner.data.tasks",
    "get_task": "tbbf_planner.data.tasks",
    "GeneratorConfig": "tbbf_planner.data.generator",
    "generate_demonstration": "tbbf_planner.data.generator",
    "generate_dataset": "tbbf_planner.data.generator",
    "Scene": "tbbf_planner.scene",
    "ObjectSpec": "tbbf_planner.scene",
    "sample_layout": "tbbf_planner.data.layouts",
    "render": "tbbf_planner.data.render",
    "PandaKinematics": "tbbf_planner.robot",
    "PandaLimits": "tbbf_planner.robot",
    "build_panda_plant": "tbbf_planner.robot",
    "plot_demonstration": "tbbf_planner.plotting",
    "JointPath": "tbbf_planner.trajectory",
    "TimedTrajectory": "tbbf_planner.trajectory",
    "GripperEvent": "tbbf_planner.trajectory",
    "TransferProblem": "tbbf_planner.transfer",
    "load_problem": "tbbf_planner.stages",
    "prepare_problem": "tbbf_planner.stages",
    "run_from_images": "tbbf_planner.run_images",
    "make_problem": "tbbf_planner.transfer",
    "solve": "tbbf_planner.transfer",
    "TransferResult": "tbbf_planner.transfer",
    "TransferStatus": "tbbf_planner.transfer",
    "TimingConfig": "tbbf_planner.timing",
    "TimingResult": "tbbf_planner.timing",
    "TimingStatus": "tbbf_planner.timing",
    "retime": "tbbf_planner.timing",
    "simulate": "tbbf_planner.sim",
    "SuccessCriteria": "tbbf_planner.sim",
    "SimReport": "tbbf_planner.sim",
    "SimStatus": "tbbf_planner.sim.report",
    "run_problem": "tbbf_planner.pipeline",
    "PipelineResult": "tbbf_planner.pipeline",
    "Handoff": "tbbf_planner.handoff",
    "export_trajectory": "tbbf_planner.export",
    "segment": "tbbf_planner.segmentation.inference",
    "Segmentation": "tbbf_planner.segmentation.inference",
    "SegmentationStatus": "tbbf_planner.segmentation.inference",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
