"""The evaluation harness: trials on FRESH demonstrations and layouts, each run through the real pipeline.

A :class:`Trial` is (task, scenario, seed). From those three alone it derives its own generator seed for
the demonstration (a new human-like demonstration every trial), its own seed for the new layout and its
own seed for the lighting of the new scene's image, so any trial is reproduced from its row of
``trials.csv``. An :class:`EvaluationConfig` says where the planner's inputs come from:

- ``segments``: ``oracle`` (the generator's ground-truth labels) or ``predict`` (by ``segmenter``: ``mgsf``
  the shipped MGSF, ``bert`` the BERT-like Transformer of :data:`tbbf_planner.baselines.BERT_CHECKPOINT`,
  or a checkpoint's path; the method ``bert`` always predicts with the BERT-like one);
- ``poses``: ``oracle`` (the new layout's true object poses) or ``registered`` (the new layout rendered
  as an RGB-D image under the trial's lighting, the demonstration registered against it, the problem
  built on the perceived scene and the simulation judged in the true one:
  :mod:`tbbf_planner.evaluation.registered`; a failed registration is a failed trial of stage
  ``registration``);
- ``bindings``: ``rule`` (predicted segments bound to objects by the binding rule, the context matching)
  or ``oracle`` (each bound to the object of the true segment it overlaps most);
- ``layouts``: ``planner`` (layouts the planner's own reachability check accepts,
  :func:`~tbbf_planner.evaluation.suite.new_layout_poses`) or ``geometric`` (the arm's reach and
  non-overlap alone, :data:`~tbbf_planner.data.layouts.GEOMETRIC_WORKSPACE`); a layout the planner then
  reports as blocked is a failure, counted in its own column.

Each trial runs in its own process (``python -m tbbf_planner.evaluation.harness TRIAL_DIR``) into its own
folder ``OUT/trials/KEY/`` (``trial.json``: the seeds, the modes and the lighting; ``problem.yaml``; the
pipeline's run folder ``run/``), under a CPU-time cap and a wall-clock cap: a trial past either is
stopped and counted as a ``timeout`` of the stage it was in. Its row is cached in ``OUT/trials/KEY.json``,
so a rerun resumes, and appended to ``OUT/trials.jsonl`` as it finishes; ``shard = (i, n)`` runs the i-th of
every n uncached trials, so n processes can share one ``OUT``; ``workers`` trials run at once, or every
trial is a Ray task (:mod:`tbbf_planner.evaluation.pool`). ``method`` names the planner a trial runs:
``tbbf`` (this one) or a baseline of :mod:`tbbf_planner.baselines`, on the same problem.

A failed trial is attributed to the first stage that failed (:data:`STAGES`): the demonstration, the
layout, the segmentation, the transfer (a blocked layout included, with the objects it blocks), the
timing (including the independent 1 kHz limit check) or the simulation (with the criteria that failed).
The attribution to a module by oracle substitution (a failed trial re-run with one module's output
replaced by the ground truth) is :mod:`tbbf_planner.evaluation.attribution`; the evidence it reports
(segmentation frame accuracy, keyframe boundary errors, wrong bindings) is recorded in every trial's row.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.evaluation.segmenters import SEGMENTERS, segmenter_checkpoint
from tbbf_planner.data.render_drake import DEFAULT_RENDERER, RENDERERS
from tbbf_planner.perception.geometry import DEFAULT_GEOMETRY, check_geometry

__all__ = ["SEGMENT_MODES", "POSE_MODES", "LAYOUT_MODES", "STAGES", "EvaluationConfig", "Trial", "plan_trials",
           "run_trial", "run_trial_isolated", "run_evaluation", "attribute", "boundary_errors",
           "binding_errors", "method_names", "BINDING_MODES", "stop_live_trials"]

log = logging.getLogger(__name__)

SEGMENT_MODES = ("oracle", "predict")
POSE_MODES = ("oracle", "registered")
LAYOUT_MODES = ("planner", "geometric")
#: how predicted segments are bound to objects: the binding rule (context matching), or each segment
#: given the object of the true segment it overlaps most (an oracle for the attribution)
BINDING_MODES = ("rule", "oracle")
#: the stages of a trial in pipeline order; a failure is attributed to the first that failed
STAGES = ("demonstration", "layout", "segmentation", "registration", "transfer", "timing", "simulation")

#: s: a trial's simulation stops (a SIM_ERROR, a failed trial) after max(SIM_WALL_MIN, SIM_WALL_PER_S x the
#: trajectory's duration) of wall-clock time; the runs that succeed take 0.3-1.2 s per simulated second
SIM_WALL_MIN, SIM_WALL_PER_S = 300.0, 5.0

_SCENARIOS = ("sim", "com")
_CONFIG_FILE = "evaluation.json"


@dataclass(frozen=True)
class EvaluationConfig:
    """Where a trial's inputs come from and how it is run (the same for every trial of one ``OUT``).

    ``cpu_cap_s`` caps the CPU time of one trial's process (the kernel stops it past it: a limit that other
    jobs on a shared machine do not shorten), ``cap_s`` its wall-clock time (a guard against a process that
    waits without computing); ``max_iter`` (None: the back-end's default) is passed to the transfer's
    solver. ``segmenter`` (``mgsf``, ``bert`` or a checkpoint's path, kept absolute) predicts the segments
    of ``segments = predict``; the method ``bert`` sets it to ``bert`` (and plans on the labels only with
    ``segments = oracle``, the attribution's substitution)."""

    segments: str = "oracle"
    poses: str = "oracle"
    layouts: str = "geometric"
    simulate: bool = True
    cap_s: float = 3600.0
    cpu_cap_s: float = 900.0
    max_iter: int | None = None
    method: str = "tbbf"
    bindings: str = "rule"
    segmenter: str = "mgsf"
    geometry: str = DEFAULT_GEOMETRY
    renderer: str = DEFAULT_RENDERER

    def __post_init__(self) -> None:
        _check_method(self.method)
        check_geometry(self.geometry)
        if self.method == "bert" and self.segmenter not in SEGMENTERS:
            raise ValidationError(f"segmenter = {self.segmenter!r} with method 'bert'", field="--segmenter",
                                  expected="'bert' (the method's own segmenter)")
        if self.method == "bert":  # its segments are the BERT-like segmenter's
            object.__setattr__(self, "segmenter", "bert")
        elif segmenter_checkpoint(self.segmenter) is not None and self.segmenter != "bert":
            object.__setattr__(self, "segmenter", str(Path(self.segmenter).resolve()))
        if self.bindings not in BINDING_MODES:
            raise ValidationError(f"bindings = {self.bindings!r}", field="--bindings",
                                  expected=" or ".join(BINDING_MODES))
        for name, modes in (("segments", SEGMENT_MODES), ("poses", POSE_MODES), ("layouts", LAYOUT_MODES),
                            ("renderer", RENDERERS)):
            if getattr(self, name) not in modes:
                raise ValidationError(f"{name} = {getattr(self, name)!r}", field=f"--{name}",
                                      expected=" or ".join(modes))
        for name, opt in (("cap_s", "--cap"), ("cpu_cap_s", "--cpu-cap")):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValidationError(f"{name} = {v!r}", field=opt, expected="a cap > 0 s")
        if self.max_iter is not None and (isinstance(self.max_iter, bool) or int(self.max_iter) < 1):
            raise ValidationError(f"max_iter = {self.max_iter!r}", field="--max-iter", expected="None or >= 1")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> EvaluationConfig:
        """This configuration with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EvaluationConfig:
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d})


def method_names() -> tuple[str, ...]:
    """The methods a trial can run: ``tbbf`` (this planner) and those of :data:`tbbf_planner.baselines.METHODS`
    where that package is importable."""
    try:
        from tbbf_planner.baselines import METHODS
    except ImportError:
        return ("tbbf",)
    return ("tbbf", *(m for m in METHODS if m != "tbbf"))


def _check_method(method: Any) -> None:
    names = method_names()
    known = len(names) > 1  # without the baselines package any identifier passes here and fails in its trial
    if not isinstance(method, str) or not method.isidentifier() or (known and method not in names):
        raise ValidationError(f"method = {method!r}", field="--methods", expected=" or ".join(names)
                              if known else "'tbbf' or a method of tbbf_planner.baselines")


def _task_index(task: str) -> int:
    from tbbf_planner.data.tasks import TASKS

    if task not in TASKS:
        raise ValidationError(f"unknown task {task!r}", field="--tasks", expected=f"one of {', '.join(TASKS)}")
    return list(TASKS).index(task)


def _derived_seed(seed: int, task: str, scenario: str, stream: int) -> int:
    """A 32-bit seed for one of a trial's random streams (1 demonstration, 2 layout, 3 lighting)."""
    ss = np.random.SeedSequence([int(seed), _task_index(task), _SCENARIOS.index(scenario), stream, 0x7B1A])
    return int(ss.generate_state(1)[0])


@dataclass(frozen=True)
class Trial:
    """One trial: ``task`` in ``scenario`` with trial seed ``seed``.

    ``demo_seed`` and ``layout_seed`` are derived from (task, scenario, seed) unless given (the seed-0
    continuity benchmark fixes the demonstration's seed to 0 and the layout's to 1000 + layout index)."""

    task: str
    scenario: str
    seed: int
    demo_seed: int | None = None
    layout_seed: int | None = None

    def __post_init__(self) -> None:
        if self.scenario not in _SCENARIOS:
            raise ValidationError(f"scenario {self.scenario!r}", field="--scenarios", expected="'sim' or 'com'")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValidationError(f"seed {self.seed!r}", field="--seeds", expected="a whole number >= 0")
        _task_index(self.task)

    @property
    def key(self) -> str:
        """The trial's name in ``OUT/trials/`` (unique per task, scenario and seed)."""
        return f"{self.task}_{self.scenario}_{int(self.seed):06d}"

    @property
    def demonstration_seed(self) -> int:
        return int(self.demo_seed) if self.demo_seed is not None else _derived_seed(self.seed, self.task,
                                                                                    self.scenario, 1)

    @property
    def layout_seed_used(self) -> int:
        return int(self.layout_seed) if self.layout_seed is not None else _derived_seed(self.seed, self.task,
                                                                                       self.scenario, 2)

    @property
    def lighting_seed(self) -> int:
        return _derived_seed(self.seed, self.task, self.scenario, 3)

    def lighting(self):
        """The lighting of the new scene's image (used where the poses are registered from it)."""
        from tbbf_planner.data.render import Lighting

        return Lighting.random(np.random.default_rng(self.lighting_seed))

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.task, "scenario": self.scenario, "seed": int(self.seed),
                "demo_seed": self.demonstration_seed, "layout_seed": self.layout_seed_used,
                "lighting_seed": self.lighting_seed}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Trial:
        return cls(d["task"], d["scenario"], int(d["seed"]), d.get("demo_seed"), d.get("layout_seed"))


def plan_trials(tasks: Sequence[str], scenarios: Sequence[str], seeds: Sequence[int]) -> list[Trial]:
    """Every (task, scenario, seed), seed by seed (the order shards split and trials run in: an
    evaluation stopped early has its first seeds in every task and scenario)."""
    if not tasks or not scenarios or not seeds:
        raise ValidationError(f"{len(tasks)} tasks, {len(scenarios)} scenarios, {len(seeds)} seeds",
                              field="--tasks/--scenarios/--seeds", expected="at least one of each")
    return [Trial(t, s, int(k)) for k in seeds for t in tasks for s in scenarios]


# ----------------------------------------------------------------------------- one trial
def _blank_row(trial: Trial, config: EvaluationConfig) -> dict[str, Any]:
    nan = float("nan")
    return {**trial.to_dict(), "method": config.method, "segments": config.segments, "poses": config.poses,
            "layouts": config.layouts, "bindings": config.bindings, "renderer": config.renderer,
            "success": False, "verdict": "", "failed_stage": "", "failure": "", "blocked": False, "blocked_by": "",
            "transfer": "skipped", "timing": "skipped", "simulation": "skipped", "failed_criteria": "",
            "limit_violations": "", "segment_frame_accuracy": nan,
            "seg_boundary_err_mean": nan, "seg_boundary_err_max": nan, "wrong_bindings": nan,
            "wrong_binding_list": "", "n_segments": 0, "solve_s": nan,
            "retime_s": nan, "sim_wall_s": nan, "sim_cpu_s": nan, "duration_s": nan, "demo_duration_s": nan,
            "sim_rtf": nan, "sim_rtf_cpu": nan, "wall_s": nan, "cpu_s": nan}


def _mark(folder: Path, stage: str) -> None:
    """Note the stage a trial is in (read if its process is killed or crashes)."""
    (folder / "stage").write_text(stage)


def _segments(demo, config: EvaluationConfig, row: dict):
    """The segments the planner gets: None for the labels (oracle), or the predicted ones (predict: the
    segmenter of :func:`segmenter_checkpoint`), with
    the frame accuracy of the prediction against the labels, its keyframe boundary errors and its wrong
    bindings (:func:`binding_errors`); with ``bindings = oracle`` the predicted segments come bound to the
    true objects (the binding rule then leaves them)."""
    if config.segments == "oracle":
        row["n_segments"] = len(demo.segments)
        return None
    from tbbf_planner.stages import mgsf_segmenter
    from tbbf_planner.therbligs import segments_to_labels

    segs = mgsf_segmenter(demo, segmenter_checkpoint(config.segmenter, config.method))
    if demo.labels is not None:
        pred = segments_to_labels(segs, demo.n_frames)
        row["segment_frame_accuracy"] = float(np.mean(pred == np.asarray(demo.labels)))
        row.update(boundary_errors(demo.segments, segs))
        truth = true_objects(demo.segments, segs)
        row.update(binding_errors(demo, segs, truth))
        if config.bindings == "oracle":
            segs = tuple(dataclasses.replace(s, obj=o) if o is not None else s for s, o in zip(segs, truth))
    row["n_segments"] = len(segs)
    return segs


def true_objects(truth, predicted) -> list[str | None]:
    """Per predicted segment, the object of the true segment it overlaps most (None where that acts on none)."""
    out = []
    for p in predicted:
        best = max(truth, key=lambda t: min(t.stop, p.stop) - max(t.start, p.start), default=None)
        overlap = 0 if best is None else min(best.stop, p.stop) - max(best.start, p.start)
        out.append(best.obj if overlap > 0 else None)
    return out


def binding_errors(demo, predicted, truth_objects) -> dict[str, Any]:
    """The binding rule's objects for the predicted segments against ``truth_objects`` (the segments with a
    true object): how many it binds wrongly, and which (``index:therblig:bound->true``)."""
    from tbbf_planner.transfer.binding import bind_objects

    try:
        bound = bind_objects([dataclasses.replace(s, obj=None) for s in predicted], demo)
    except Exception as exc:  # noqa: BLE001 - evidence only: the trial's own binding reports its failure
        log.warning("binding evidence not computed: %s", exc)
        return {}
    return wrong_bindings(bound, truth_objects)


def wrong_bindings(bound, truth_objects) -> dict[str, Any]:
    """How many of the ``bound`` segments name another object than ``truth_objects`` (where that is set),
    and which (``index:therblig:bound->true``)."""
    wrong = [f"{i}:{s.therblig.code}:{s.obj}->{t}" for i, (s, t) in enumerate(zip(bound, truth_objects))
             if t is not None and s.obj != t]
    return {"wrong_bindings": len(wrong), "wrong_binding_list": ";".join(wrong)}


def boundary_errors(truth, predicted) -> dict[str, float]:
    """Frames from each true segment boundary (a keyframe: where one therblig hands over to the next) to
    the nearest predicted boundary between the same two therbligs (mean and max over the true boundaries;
    a boundary with no such predicted one counts as the demonstration's length)."""
    def bounds(segs):
        segs = list(segs)
        return [(a.therblig, b.therblig, b.start) for a, b in zip(segs, segs[1:])]

    true_b, pred_b = bounds(truth), bounds(predicted)
    horizon = max((s.stop for s in truth), default=0)
    errs = [min((abs(f - g) for pa, pb, g in pred_b if (pa, pb) == (ta, tb)), default=horizon)
            for ta, tb, f in true_b]
    if not errs:
        return {"seg_boundary_err_mean": math.nan, "seg_boundary_err_max": math.nan}
    return {"seg_boundary_err_mean": float(np.mean(errs)), "seg_boundary_err_max": float(max(errs))}


def run_trial(trial: Trial, config: EvaluationConfig, folder: str | Path, *, sim_wall_limit: bool = True
              ) -> dict[str, Any]:
    """Run one trial in this process into ``folder``; its row (see :func:`attribute` for the failure
    columns). Bad input to a stage is a failed trial of that stage, not an exception.

    ``sim_wall_limit``: stop the simulation after max(SIM_WALL_MIN, SIM_WALL_PER_S x its duration) of
    wall-clock time (a SIM_ERROR), the guard of a run without a CPU cap; the trial process of
    :func:`run_trial_isolated` runs under its CPU cap instead, so a loaded machine does not fail it."""
    from tbbf_planner.errors import TbbfError

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    row = _blank_row(trial, config)
    t0, c0 = time.perf_counter(), time.process_time()
    stage = "demonstration"
    try:
        res = _run_stages(trial, config, folder, row, sim_wall_limit)
    except TbbfError as exc:  # a stage refused its input: that stage failed
        stage = (folder / "stage").read_text() if (folder / "stage").is_file() else stage
        row.update(failed_stage=stage, verdict=f"{stage}_failed", failure=str(exc))
    else:
        if res is not None:
            _fill_pipeline(row, res)
    row["wall_s"], row["cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    row.update(attribute(row))
    return row


def _run_stages(trial: Trial, config: EvaluationConfig, folder: Path, row: dict, sim_wall_limit: bool):
    """Demonstration -> layout -> segments -> problem -> :func:`~tbbf_planner.pipeline.run_problem`."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.evaluation.suite import new_layout_poses
    from tbbf_planner.io import write_json
    from tbbf_planner.pipeline import run_problem
    from tbbf_planner.sim.simulate import SimConfig
    from tbbf_planner.transfer import make_problem

    write_json(folder / "trial.json", {**trial.to_dict(), "config": config.to_dict(),
                                       "lighting": dataclasses.asdict(trial.lighting())})
    _mark(folder, "demonstration")
    demo = generate_demonstration(trial.task, trial.scenario, trial.demonstration_seed, index=0,
                                  config=GeneratorConfig(renderer=config.renderer))  # its image by the trial's renderer
    row["demo_duration_s"] = float(demo.duration)
    _mark(folder, "layout")
    poses = new_layout_poses(demo, trial.layout_seed_used, layouts=config.layouts)
    write_json(folder / "new_poses.json", poses)
    _mark(folder, "segmentation")
    segs = _segments(demo, config, row)
    true_scene = None
    if config.poses == "registered":  # plan on the perceived scene, judge in the true one
        from tbbf_planner.evaluation.registered import register_trial

        _mark(folder, "registration")
        demo, poses, true_scene, segs = register_trial(trial, demo, poses, folder, row, segs,
                                                       geometry=config.geometry, renderer=config.renderer)
    _mark(folder, "transfer")
    if segs is None:  # the demonstration's labels and bindings, as a problem file's from_demo
        problem = make_problem(demo, poses)
    else:  # bound to objects by the rule a predicted segmentation gets
        problem = make_problem(demo, poses, segments="predict", segmenter=lambda _d, _m: segs)
    if true_scene is not None:  # its problem.yaml would name the perceived obstacles: registration.json has them
        problem = dataclasses.replace(problem, perceived=True, true_scene=true_scene)
    try:
        from tbbf_planner.transfer.problem import save_problem

        if true_scene is None:
            save_problem(problem, folder / "problem.yaml", overwrite=True)
    except Exception as exc:  # noqa: BLE001 - the problem file is a convenience copy; the trial goes on
        log.warning("trial %s: problem.yaml not written: %s", trial.key, exc)
    opts = {"max_iter": int(config.max_iter)} if config.max_iter is not None else {}
    sim_cfg = SimConfig(max_wall_time=max(SIM_WALL_MIN, SIM_WALL_PER_S * demo.duration) if sim_wall_limit else None)
    return _plan(config, problem, folder / "run", run_problem, plots=False, simulate=config.simulate,
                 sim_config=sim_cfg, **opts)


def _plan(config: EvaluationConfig, problem, run_dir: Path, run_problem, *, plots: bool, simulate: bool, sim_config,
          **opts):
    """The trial's planning: this planner (``run_problem``) or, for another ``config.method``,
    :func:`tbbf_planner.baselines.run_method` on the same problem (the same :class:`PipelineResult`; for
    ``bert`` the planner on the problem :func:`_segments` built from the BERT-like segmenter's segments)."""
    if config.method == "tbbf":
        return run_problem(problem, run_dir, plots=plots, simulate=simulate, sim_config=sim_config, **opts)
    from tbbf_planner.baselines import run_method

    return run_method(config.method, problem, run_dir, simulate=simulate, sim_config=sim_config,
                      **(opts if config.method == "bert" else {}))  # the planner's own solver options


def _fill_pipeline(row: dict, res) -> None:
    """The pipeline's statuses, times and evidence into ``row``."""
    d = res.to_dict()
    row.update(success=bool(res.success), verdict=d["verdict"], transfer=d["transfer"], timing=d["timing"],
               simulation=d["simulation"])
    row["solve_s"] = float(res.times.get("transfer", math.nan))
    row["retime_s"] = float(res.times.get("timing", math.nan))
    row["sim_wall_s"] = float(res.times.get("simulation", math.nan))
    if res.timing is not None:
        row["duration_s"] = float(res.timing.duration)
    if res.sim is not None:
        row["failed_criteria"] = ";".join(c.name for c in res.sim.failed())
        row["sim_cpu_s"] = float(res.sim.metrics.get("cpu_time", math.nan))
        if row["sim_wall_s"] > 0:
            row["sim_rtf"] = row["duration_s"] / row["sim_wall_s"]
        if row["sim_cpu_s"] > 0:  # simulated s per CPU s: what other jobs' turns on the cores do not change
            row["sim_rtf_cpu"] = row["duration_s"] / row["sim_cpu_s"]
        if d["simulation"] == "sim_error":
            row["failure"] = "; ".join(str(x) for x in getattr(res.sim, "diagnosis", []) or [])[:300]
    if res.limit_violations:
        row["limit_violations"] = ";".join(sorted({f"{v.get('family')} joint {v.get('joint')}"
                                                   for v in res.limit_violations}))
    blocking = getattr(res.transfer, "blocking", None) or {}
    blocked = blocking.get("blocked_objects", []) if d["transfer"] != "solved" else []
    row["blocked"] = bool(blocked)
    row["blocked_by"] = ";".join(f"{b['object']}:{b['against']}" for b in blocked)
    if d["transfer"] != "solved" and res.transfer is not None:
        row["failure"] = str(getattr(res.transfer, "message", ""))[:300]


def attribute(row: dict[str, Any]) -> dict[str, str]:
    """The failure columns of a trial's row: ``failed_stage`` (the first stage of :data:`STAGES` that failed,
    or ``""`` for a success or a trial that planned but was not simulated) and ``failure`` (why).

    A stage that refused its input or ran out of time has already set both; otherwise they are read off
    the pipeline's statuses. The attribution by oracle substitution
    (:func:`~tbbf_planner.evaluation.attribution.attribute_failures`) names the module whose ground truth
    rescues the trial beside them, and keeps this stage where none does."""
    if row.get("failed_stage"):
        return {"failed_stage": row["failed_stage"], "failure": row.get("failure", "")}
    if row["success"]:
        return {"failed_stage": "", "failure": ""}
    if row["transfer"] != "solved":
        why = f"blocked: {row['blocked_by']}" if row.get("blocked") else row["transfer"]
        detail = row.get("failure", "")
        return {"failed_stage": "transfer",
                "failure": detail if detail.startswith(why) else f"{why}; {detail}".strip("; ")}
    if row["timing"] not in ("ok", "limits_slowed"):
        return {"failed_stage": "timing", "failure": f"timing {row['timing']}"}
    if row.get("limit_violations"):
        return {"failed_stage": "timing", "failure": f"limits violated: {row['limit_violations']}"}
    if row["simulation"] == "skipped":
        return {"failed_stage": "", "failure": ""}
    why = row["failed_criteria"] or row.get("failure", "")
    return {"failed_stage": "simulation", "failure": f"{row['simulation']}: {why}".rstrip(": ")}


# ----------------------------------------------------------------------------- isolation and the cap
def _stage_reached(folder: Path) -> str:
    """The stage a killed or crashed trial was in, from what its folder holds."""
    run = folder / "run"
    if (run / "trajectory.npz").is_file():
        return "simulation"
    if (run / "joint_path.npz").is_file():
        return "timing"
    return (folder / "stage").read_text() if (folder / "stage").is_file() else "demonstration"


def run_trial_isolated(trial: Trial, config: EvaluationConfig, folder: str | Path) -> dict[str, Any]:
    """:func:`run_trial` in a process of its own, stopped after ``config.cpu_cap_s`` of CPU time (by the
    kernel: ``RLIMIT_CPU``) or ``config.cap_s`` of wall-clock time: a ``timeout`` of the stage it was in;
    a crashed process is an ``error`` of its stage. Its output goes to ``folder/trial.log``."""
    from tbbf_planner._runtime import allocator_env, trial_preexec
    from tbbf_planner.io import write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for stale in ("row.json", "stage"):
        (folder / stale).unlink(missing_ok=True)
    write_json(folder / "request.json", {"trial": trial.to_dict(), "config": config.to_dict()})
    env = allocator_env() or dict(os.environ)
    t0 = time.perf_counter()
    with open(folder / "trial.log", "wb") as logf:
        proc = subprocess.Popen([sys.executable, "-m", "tbbf_planner.evaluation.harness", str(folder)],
                                stdout=logf, stderr=subprocess.STDOUT, env=env,
                                preexec_fn=trial_preexec(config.cpu_cap_s))
        with _LIVE_LOCK:
            _LIVE.add(proc)
        try:
            rc = proc.wait(timeout=config.cap_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            rc = None
        except BaseException:  # interrupted: the trial's process does not outlive the evaluation
            proc.kill()
            proc.wait()
            raise
        finally:
            with _LIVE_LOCK:
                _LIVE.discard(proc)
    if rc == 0 and (folder / "row.json").is_file():
        return json.loads((folder / "row.json").read_text())
    row = _blank_row(trial, config)
    stage = _stage_reached(folder)
    caps = {None: f"the {config.cap_s:g} s wall-clock cap", -signal.SIGXCPU: f"the {config.cpu_cap_s:g} s CPU cap",
            -signal.SIGKILL: f"SIGKILL (the {config.cpu_cap_s:g} s CPU cap's hard limit, or out of memory)"}
    if rc in caps:
        row.update(verdict="timeout", failed_stage=stage, failure=f"timeout: stopped by {caps[rc]} in {stage}")
    else:
        tail = (folder / "trial.log").read_text(errors="replace").strip().splitlines()[-1:] or [""]
        row.update(verdict="error", failed_stage=stage, failure=f"error (exit {rc}) in {stage}: {tail[0][:300]}")
    row["wall_s"] = time.perf_counter() - t0
    return row


#: the trial processes this process runs now (several with a pool), killed when the evaluation is interrupted
_LIVE: set[subprocess.Popen] = set()
_LIVE_LOCK = threading.Lock()


def stop_live_trials() -> int:
    """Kill every trial process this process has running (an interrupted evaluation: the pool's other
    threads then return at once, and their rows are not cached); returns how many were killed."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for p in procs:
        if p.poll() is None:
            p.kill()
    return len(procs)


def _worker_main(folder: str) -> int:
    """The trial process: the request in ``folder/request.json`` -> ``folder/row.json``."""
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from tbbf_planner.io import write_json

    req = json.loads((Path(folder) / "request.json").read_text())
    row = run_trial(Trial.from_dict(req["trial"]), EvaluationConfig.from_dict(req["config"]), folder,
                    sim_wall_limit=False)
    write_json(Path(folder) / "row.json", row)
    return 0


# ----------------------------------------------------------------------------- many trials
def _check_config(out: Path, config: EvaluationConfig) -> None:
    """One ``OUT`` holds one configuration: a rerun with other modes is refused, naming the difference."""
    from tbbf_planner.io import write_json

    f = out / _CONFIG_FILE
    if f.is_file():
        old = json.loads(f.read_text())
        defaults = {"method": "tbbf", "bindings": "rule", "segmenter": "mgsf",  # of folders written before these
                    "geometry": "recorded", "renderer": "raycast"}
        diff = [k for k in ("method", "segments", "poses", "layouts", "bindings", "simulate", "max_iter", "segmenter",
                            "geometry", "renderer")
                if old.get(k, defaults.get(k)) != getattr(config, k)]
        if diff:
            ran = ", ".join(f"{k}={old.get(k)!r}" for k in diff)
            raise ValidationError(f"the evaluation in this folder ran with {ran}", file=f, field=diff[0],
                                  expected="the same modes to resume it, or another -o folder")
    write_json(f, config.to_dict())


Progress = Callable[[int, int, dict | None], None]


def run_evaluation(trials: Sequence[Trial], config: EvaluationConfig, out: str | Path, *,
                   shard: tuple[int, int] = (0, 1), progress: Progress | None = None,
                   runner: Callable[[Trial, EvaluationConfig, Path], dict] | None = None, workers: int = 1,
                   ray: bool | str = False) -> list[dict]:
    """Run (or read from ``OUT/trials/KEY.json``) every trial; with ``shard = (i, n)`` run only the i-th of
    every n trials (processes on one ``out`` split the work; each reads the others' cached rows). Returns
    the cached rows of all ``trials`` that have one, in order.

    ``workers`` trials run at once (:func:`~tbbf_planner.evaluation.pool.run_local`), or, with ``ray``
    (True: a Ray instance on this machine; a string: that cluster's address), every trial is a Ray task
    (:func:`~tbbf_planner.evaluation.pool.run_ray`). Each finished trial's row is cached and appended to
    ``OUT/trials.jsonl`` as it arrives. ``progress(done, total, row)`` is called once before the first
    trial (row None) and after each trial of this shard; ``runner`` (default :func:`run_trial_isolated`)
    runs one trial into its folder."""
    from tbbf_planner.evaluation.pool import JsonlSink, run_local, run_ray
    from tbbf_planner.io import atomic_write_bytes

    i, n = shard
    if not (isinstance(i, int) and isinstance(n, int) and 0 <= i < n):
        raise ValidationError(f"shard {shard!r}", field="--shard", expected="i/n with 0 <= i < n")
    keys = [t.key for t in trials]
    if len(set(keys)) != len(keys):
        raise ValidationError("trials repeat", field="--seeds", expected="each (task, scenario, seed) once")
    out = Path(out)
    (out / "trials").mkdir(parents=True, exist_ok=True)
    _check_config(out, config)
    runner = runner or run_trial_isolated
    mine = [k for k, t in enumerate(trials) if k % n == i and not (out / "trials" / f"{t.key}.json").is_file()]
    total = len(mine)
    if progress:
        progress(0, total, None)
    jobs = [(k, (trials[k], config, out / "trials" / trials[k].key)) for k in mine]
    stream = (run_ray(jobs, runner, address=ray if isinstance(ray, str) else None) if ray
              else run_local(jobs, runner, workers=workers, on_abort=stop_live_trials))
    sink = JsonlSink(out / "trials.jsonl")
    for done, (k, row) in enumerate(stream, 1):
        atomic_write_bytes(out / "trials" / f"{trials[k].key}.json", json.dumps(row).encode())
        sink.append(row)
        if progress:
            progress(done, total, row)
    return [json.loads(f.read_text()) for f in (out / "trials" / f"{t.key}.json" for t in trials) if f.is_file()]


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1]))
