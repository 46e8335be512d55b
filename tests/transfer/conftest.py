"""Shared set-up of the transfer tests that build the solver's NLP themselves."""

from pathlib import Path

import pytest

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"


def _nlp_inputs(problem_file: str):
    """``(families, sp, plan, Q0, masks)`` of a bundled problem as the solve builds them: the grasp
    symmetry chosen, every family, the active set's initial row masks at the warm start."""
    from tbbf_planner.transfer import load_problem
    from tbbf_planner.transfer.active_set import initial_masks
    from tbbf_planner.transfer.constraints import build_families
    from tbbf_planner.transfer.grasp_search import choose_symmetry
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.retarget import build_plan

    prob = load_problem(PROBLEMS / problem_file)
    sp = symbolic_panda()
    plan, Q0, _ = choose_symmetry(prob, sp.kin, build_plan(prob))
    fams = build_families(prob, plan, sp)
    return fams, sp, plan, Q0, initial_masks(fams, Q0, sp)


@pytest.fixture(scope="session")
def nlp_inputs():
    """:func:`_nlp_inputs`, for the fixtures that build an NLP of a bundled problem."""
    return _nlp_inputs


def _captured_problem(case: Path):
    """The transfer problem captured from an end-to-end trial in ``case`` (JSON): the generated
    demonstration (regenerated from its generator spec), the predicted segments, the registered poses and
    the perceived scene (its obstacle boxes)."""
    import dataclasses
    import json

    import numpy as np

    from tbbf_planner.scene import Scene
    from tbbf_planner.therbligs import Segment
    from tbbf_planner.transfer.problem import DemoSpec, _generated, make_problem

    c = json.loads(case.read_text())
    g = c["demo_generate"]
    demo = _generated(g["task"], g["scenario"], g["seed"], g["index"], g["duration"])
    segs = [Segment.from_dict(s) for s in c["segments"]]
    base = make_problem(demo, {}, segments=segs)
    return dataclasses.replace(
        base, demo_spec=DemoSpec(file=None, generate=g), scene=Scene.from_json(json.dumps(c["scene"])),
        X_WO_demo={k: np.array(v) for k, v in c["X_WO_demo"].items()},
        X_WO_new={k: np.array(v) for k, v in c["X_WO_new"].items()}, perceived=True)


@pytest.fixture(scope="session")
def captured_problem():
    """:func:`_captured_problem`, for the tests built on a problem captured from a trial."""
    return _captured_problem


def _captured_start(case: Path):
    """The grasp search's start on the problem captured in ``case`` as ``solve`` makes it:
    ``(problem, sp, kin, budget, plan, Q0, ok)``, the symmetry chosen (:func:`choose_symmetry`) on a 30-ws
    work budget, its search share 0.3, with the IK memo charged to it."""
    from tbbf_planner.transfer.budget import Budget, WorkKin
    from tbbf_planner.transfer.grasp_search import choose_symmetry
    from tbbf_planner.transfer.kinematics import symbolic_panda
    from tbbf_planner.transfer.retarget import build_plan
    from tbbf_planner.transfer.warm_start import IKMemo

    prob = _captured_problem(case)
    sp = symbolic_panda()
    whole = Budget.begin(30.0)
    kin = IKMemo(WorkKin(sp.kin, whole))
    plan, Q0, ok = choose_symmetry(prob, kin, build_plan(prob), sp, whole.until(0.3))
    return prob, sp, kin, whole, plan, Q0, ok


@pytest.fixture(scope="session")
def captured_start():
    """:func:`_captured_start`, for the tests of the grasp search on a captured problem."""
    return _captured_start


@pytest.fixture
def loaded_cpu_clock(monkeypatch):
    """``run_fast(factor)``: this process's CPU clock (``time.process_time`` and the budget's ``"cpu"``
    clock) running ``factor`` times fast from now, which is what a machine under load looks like to a
    CPU-time deadline."""
    import time

    from tbbf_planner.transfer import budget as B

    def run_fast(factor: float) -> None:
        real = time.process_time
        base = real()

        def fast() -> float:
            return base + factor * (real() - base)

        monkeypatch.setattr(time, "process_time", fast)
        monkeypatch.setitem(B.CLOCKS, "cpu", fast)

    return run_fast
