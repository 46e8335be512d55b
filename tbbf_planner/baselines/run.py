"""``run_method``: one method on one transfer problem, through the same downstream stages as the planner.

For ``"tbbf"`` it is :func:`tbbf_planner.pipeline.run_problem` (its ``result.json`` then gets
``"method": "tbbf"``). ``"bert"`` is the same planner on the segments of the BERT-like segmenter
(:func:`bert_segmenter`, bound to objects by the binding rule): a problem file's ``segments: predict`` is
run with that checkpoint instead of the one it names. For a baseline, the baseline plans the
joint path, which gets the same hand-off record as the planner's (:func:`tbbf_planner.pipeline.make_handoff`),
and then the planner's own stages run on it, each reading the previous stage's saved file: the retiming
(:func:`~tbbf_planner.pipeline.retime_stage`), the independent 1 kHz limit check, the constraint report
on the timed trajectory (:func:`~tbbf_planner.pipeline.timed_report`) and the simulation in the new scene
with the task's criteria (:func:`~tbbf_planner.pipeline.simulate_stage`). The run folder holds
``joint_path.npz``, ``result.json`` (which method planned, its status and message), ``scene_new.json``,
``timing.json``, ``trajectory.npz``, ``report_timed.json``, ``sim_report.json`` and ``summary.json``.

A baseline that cannot follow its poses is a failed transfer (``infeasible``, the segments named in
``result.json``'s ``blocking``), not an exception.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tbbf_planner.errors import ValidationError

if TYPE_CHECKING:
    from tbbf_planner.pipeline import PipelineResult
    from tbbf_planner.transfer.problem import TransferProblem

__all__ = ["bert_segmenter", "plan_baseline", "run_method"]


def bert_segmenter(demo, _checkpoint=None):
    """The ``bert`` method's segmenter as a :data:`tbbf_planner.transfer.problem.Segmenter`: ``demo``'s
    therbligs by the checkpoint :data:`tbbf_planner.baselines.BERT_CHECKPOINT` (whatever checkpoint the
    problem names), objects unset.

    Raises:
        ModelError: the checkpoint is missing. ValidationError: the segmenter failed (field ``segments``).
    """
    from tbbf_planner.baselines import BERT_CHECKPOINT
    from tbbf_planner.errors import ModelError
    from tbbf_planner.stages import mgsf_segmenter

    if not BERT_CHECKPOINT.is_file():
        raise ModelError("the BERT-like segmenter's checkpoint is missing (trained by the command in "
                         "models/segmentation/README.md)", file=BERT_CHECKPOINT)
    return mgsf_segmenter(demo, BERT_CHECKPOINT)


def plan_baseline(method: str, problem: TransferProblem):
    """The :class:`~tbbf_planner.baselines.common.BaselineOutcome` of baseline ``method`` on ``problem``."""
    if method == "paper":
        from tbbf_planner.baselines.paper import plan_paper as fn
    elif method == "sm":
        from tbbf_planner.baselines.sm import plan_sm as fn
    elif method == "dmp":
        from tbbf_planner.baselines.dmp import plan_dmp as fn
    elif method.startswith("bc_"):
        from tbbf_planner.baselines.bc import plan_bc

        return plan_bc(problem, method)
    else:
        from tbbf_planner.baselines import BASELINES

        raise ValidationError(f"unknown baseline {method!r}", field="method", expected=f"one of {list(BASELINES)}")
    return fn(problem)


def run_method(method: str, problem, out_dir: str | Path, *, simulate: bool = True, sim_config=None,
               html: bool = False, plots: bool = False, **solver_options: Any) -> PipelineResult:
    """Run ``method`` (:data:`tbbf_planner.baselines.METHODS`) on ``problem`` into ``out_dir``.

    Args:
        method: ``"tbbf"`` (the planner, :func:`~tbbf_planner.pipeline.run_problem`), ``"bert"`` (the
            planner on the BERT-like segmenter's segments), ``"paper"``, ``"sm"`` or ``"dmp"``.
        problem: a :class:`~tbbf_planner.transfer.TransferProblem` or the path of its YAML file. For
            ``"bert"`` a file must say ``segments: predict`` (its demonstration is segmented by
            :func:`bert_segmenter`); a problem built in code is planned on the segments it holds, so build
            it with ``make_problem(demo, poses, segments="predict", segmenter=bert_segmenter)``.
        out_dir: the run folder (:class:`~tbbf_planner.run_folder.RunFolder`).
        simulate: run the simulation check. sim_config: its :class:`~tbbf_planner.sim.simulate.SimConfig`.
        html: also write ``replay.html``.
        plots: (``tbbf`` only) write the PNG plots.
        solver_options: (``tbbf`` only) passed to the planner's back-end.

    Raises:
        ValidationError: an unknown method, or a bad problem / output folder.
        ModelError: the method's optional dependency is missing (``dmp``: movement_primitives).
    """
    from tbbf_planner.baselines import METHODS

    if method not in METHODS:
        raise ValidationError(f"unknown method {method!r}", field="method", expected=f"one of {list(METHODS)}")
    from tbbf_planner import pipeline

    if method == "bert" and isinstance(problem, (str, Path)):
        problem = _bert_problem(Path(problem))
    if method in ("tbbf", "bert"):
        res = pipeline.run_problem(problem, out_dir, simulate=simulate, sim_config=sim_config, html=html,
                                   plots=plots, **solver_options)
        _name_method(Path(out_dir) / "result.json", method)
        return res
    if solver_options:
        raise ValidationError(f"options {sorted(solver_options)} are the planner's", field="options",
                              expected=f"no solver options for the {method!r} baseline")
    from tbbf_planner.run_folder import RunFolder
    from tbbf_planner.stages import prepare_problem

    out, src = pipeline._output_folder(problem, out_dir)
    inputs = {"problem": str(src) if src else None, "method": method, "simulate": simulate}
    with RunFolder(out, command=f"baseline {method}", inputs=inputs) as run:
        if src is not None:
            problem = prepare_problem(src, out)
        res = _run_baseline(method, problem, src, out, simulate=simulate, sim_config=sim_config, html=html)
        run.finish(res.verdict, summary={**res.to_dict(), "method": method})
    return res


def _bert_problem(src: Path) -> TransferProblem:
    """The problem file ``src`` (``segments: predict``) built on :func:`bert_segmenter`'s segments."""
    from tbbf_planner.transfer.problem import load_problem, read_problem_spec, segments_spec

    spec = read_problem_spec(src)
    if segments_spec(spec.raw.get("segments"), spec.file, spec.base).kind != "predict":
        raise ValidationError(f"segments: {spec.raw.get('segments', 'from_demo')!r}", file=src, field="segments",
                              expected="'predict': the bert method plans on the BERT-like segmenter's segments")
    return load_problem(src, segmenter=bert_segmenter)


def _name_method(result_file: Path, method: str) -> None:
    """Add ``"method"`` to the planner's ``result.json`` (where it wrote one), as a baseline's has it."""
    import json

    from tbbf_planner.io import write_json

    if result_file.is_file():
        d = json.loads(result_file.read_text())
        if isinstance(d, dict):
            write_json(result_file, {"method": method, **d})


def _run_baseline(method: str, problem: TransferProblem, src: Path | None, out: Path, *, simulate: bool,
                  sim_config, html: bool) -> PipelineResult:
    """Plan with the baseline, then the planner's downstream stages, each from the saved file."""
    from tbbf_planner.io import atomic_write_bytes, write_json
    from tbbf_planner.pipeline import PipelineResult, _with_handoff, downstream_stages, make_handoff, new_scene_of
    from tbbf_planner.transfer.solve import TransferResult, TransferStatus

    t0 = time.perf_counter()
    bo = plan_baseline(method, problem)
    times = {"transfer": time.perf_counter() - t0}
    status = TransferStatus.SOLVED if bo.ok else TransferStatus.INFEASIBLE
    scene = new_scene_of(problem)
    if bo.path is not None:
        _with_handoff(bo.path, make_handoff(problem, bo.path, scene), transfer_status=status.value).save(
            out / "joint_path.npz", overwrite=True)
    blocking = {"segments": [{"index": f["index"], "therblig": f["therblig"], "object": f["object"]}
                             for f in bo.failed_segments], "ik_failures": bo.failed_segments}
    tr = TransferResult(status, bo.path, None, {**bo.stats, "backend": method, "total_time_s": times["transfer"]},
                        bo.message, blocking if bo.failed_segments else {})
    write_json(out / "result.json", {"method": method, **tr.to_dict(), "problem": str(src) if src else None})
    atomic_write_bytes(out / "scene_new.json", scene.to_json().encode())
    if problem.true_scene is not None:
        atomic_write_bytes(out / "scene_true.json", problem.true_scene.to_json().encode())
    res = PipelineResult(status, transfer=tr, out_dir=out, times=times)
    if bo.ok:
        downstream_stages(problem, out, res, simulate=simulate, sim_config=sim_config, html=html, scene=scene)
    write_json(out / "summary.json", {**res.to_dict(), "method": method})
    return res
