"""Property: no artefact of a run claims success while an independent check of its timed trajectory
against the problem's limits fails.

Over a few generated problems (the coarse paper-stamping problem with the stamp at seeded random
places) and deliberately corrupted runs:

* ``honest``: the pipeline as it is;
* ``tight_limits``: the plan made under the datasheet, the problem's ``limits.file`` then at 0.3 of its
  joint speeds (the retimer must keep to the file);
* ``fast_retimer``: a retimer that reports "ok" but hands over its trajectory run 2.5x faster (speeds
  2.5x, accelerations 6.25x what it verified).

The simulation is replaced by a report of SUCCESS (the run's other judges all say yes), so the limits
are the only thing between a run and a verdict of success. The independent check is this file's own:
the saved ``trajectory.npz`` resampled at 1 kHz against the limits file the problem names
(:func:`tbbf_planner.export.check_limits`, ``PandaLimits.load``). ``summary.json`` and ``manifest.json``
must not say success when it finds a violation; ``timing.json`` must not say "ok"/"limits_slowed"
when the trajectory it describes (every variant but ``fast_retimer``, whose forged file is the
corruption) breaks the limits. About 25 s of CPU: two solves of a coarse problem, six retimings, no simulation.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("casadi")
pytest.importorskip("pinocchio")

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"
SPEEDUP = 2.5


def _problem_files(tmp: Path, n: int = 2) -> list[Path]:
    raw = yaml.safe_load((PROBLEMS / "paper_stamping_sim_coarse.yaml").read_text())
    rng = np.random.default_rng(20261217)
    out = []
    for k in range(n):
        x, y, yaw = raw["new_poses"]["stamp"]
        dx, dy, dyaw = rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), rng.uniform(-0.2, 0.2)
        doc = {**raw, "new_poses": {"stamp": [round(x + dx, 4), round(y + dy, 4), round(yaw + dyaw, 4)]}}
        f = tmp / f"p{k}.yaml"
        f.write_text(yaml.safe_dump(doc, sort_keys=False))
        out.append(f)
    return out


def _tight_limits(tmp: Path, speed: float) -> Path:
    from tbbf_planner.robot.limits import LIMITS_YAML

    d = yaml.safe_load(Path(LIMITS_YAML).read_text())
    d["joints"]["velocity_max"] = [speed * v for v in d["joints"]["velocity_max"]]
    f = tmp / "tight_limits.yaml"
    f.write_text(yaml.safe_dump(d))
    return f


def _faster(traj, k: float):
    """``traj`` run ``k`` times faster: times / k, speeds x k, accelerations x k^2."""
    events = tuple(dataclasses.replace(e, at=e.at / k) for e in traj.events)
    return dataclasses.replace(traj, t=traj.t / k, dq=traj.dq * k, ddq=traj.ddq * k * k, events=events)


def _independent_violations(out: Path, problem_file: Path) -> list[dict] | None:
    """What OUT/trajectory.npz breaks of the problem file's limits (None: no trajectory was written)."""
    from tbbf_planner.export import check_limits, resample
    from tbbf_planner.robot import PandaLimits
    from tbbf_planner.trajectory import TimedTrajectory

    f = out / "trajectory.npz"
    if not f.is_file():
        return None
    lim_file = (yaml.safe_load(problem_file.read_text()).get("limits") or {}).get("file")
    limits = PandaLimits.load(lim_file) if lim_file else PandaLimits.load()
    return check_limits(resample(TimedTrajectory.load(f), 1000.0), limits)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(variant, problem file, OUT/) of every run, the simulation replaced by a SUCCESS report."""
    import tbbf_planner.pipeline as pipeline
    import tbbf_planner.transfer as transfer
    from tbbf_planner.sim.report import SimReport, SimStatus

    tmp = tmp_path_factory.mktemp("verdicts")
    mp = pytest.MonkeyPatch()
    mp.setattr(pipeline, "simulate_stage", lambda traj, **kw: (SimReport(SimStatus.SUCCESS), None))
    real_solve, solved = transfer.solve, {}

    def solve_once(problem, **kw):  # one solve per layout: the variants differ after the transfer
        key = json.dumps({k: np.asarray(v).tolist() for k, v in problem.X_WO_new.items()}, sort_keys=True)
        if key not in solved:
            solved[key] = real_solve(problem, **kw)
        return solved[key]

    mp.setattr(transfer, "solve", solve_once)
    tight = _tight_limits(tmp, 0.3)
    real_retime = pipeline.retime_stage
    out = []
    try:
        for i, src in enumerate(_problem_files(tmp)):
            raw = yaml.safe_load(src.read_text())
            tight_src = tmp / f"p{i}_tight.yaml"
            tight_src.write_text(yaml.safe_dump({**raw, "limits": {"file": str(tight)}}, sort_keys=False))
            for variant, f in (("honest", src), ("tight_limits", tight_src), ("fast_retimer", src)):
                if variant == "fast_retimer":
                    mp.setattr(pipeline, "retime_stage", lambda path, **kw: (lambda tm: dataclasses.replace(
                        tm, trajectory=_faster(tm.trajectory, SPEEDUP)) if tm.trajectory is not None else tm)(
                        real_retime(path, **kw)))
                else:
                    mp.setattr(pipeline, "retime_stage", real_retime)
                o = tmp / f"out_{i}_{variant}"
                pipeline.run_problem(f, o, plots=False, diagnose=False)
                out.append((variant, f, o))
    finally:
        mp.undo()
    return out


def test_no_artefact_claims_success_over_the_limits(runs):
    checked = {"violating": 0, "clean": 0}
    for variant, src, out in runs:
        summary = json.loads((out / "summary.json").read_text())
        manifest = json.loads((out / "manifest.json").read_text())
        viol = _independent_violations(out, src)
        if not viol:
            checked["clean"] += viol is not None
            continue
        checked["violating"] += 1
        where = f"{variant} ({out.name}): the independent check finds {viol[0]}"
        assert summary["success"] is False and summary["verdict"] != "success", where
        assert manifest["status"] != "success", where
        if variant != "fast_retimer":
            timing = json.loads((out / "timing.json").read_text())
            assert timing["status"] not in ("ok", "limits_slowed"), where
    # the property was exercised both ways: corrupted runs the check catches, and runs it passes
    assert checked["violating"] >= 2 and checked["clean"] >= 1, checked


def test_the_corruptions_are_caught_by_the_pipeline_too(runs):
    """The fast retimer's runs break the limits (the corruption is real) and say so: verdict
    ``limits_violated``, never success; the honest and tight-limit runs that solved keep to their file."""
    for variant, src, out in runs:
        summary = json.loads((out / "summary.json").read_text())
        if summary["transfer"] != "solved":
            continue
        viol = _independent_violations(out, src)
        if variant == "fast_retimer":
            assert viol, f"{out.name}: a 2.5x faster trajectory within the limits"
            assert summary["verdict"] == "limits_violated" and summary["limit_violations"], summary
        elif summary["timing"] in ("ok", "limits_slowed"):
            assert viol == [], (out.name, viol[:2])
            assert summary["success"] is True, summary
