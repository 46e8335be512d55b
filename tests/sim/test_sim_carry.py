"""A carried tool against the robot's own base: the planner's collision model and the simulation's geometry
must agree (issue 19: a board-rolling plan that solved and retimed within every limit failed in simulation
while carrying the rolling pin, joint-6 torque 1.8x its limit with no contact in the report).

The configurations are those of that plan (board rolling, ComScenario, fresh trial seed 1: demonstration
seed 3846855729, layout seed 1243427568): the rolling pin grasped on the table at ``Q_CLOSE``, carried back
past the base through ``Q_CLEAR`` (0.11 s before the simulation's contact) to ``Q_BAD``, where its end is
16 mm inside ``panda_link1`` (the column of the base that the arm's sphere model, starting at link 3, does
not hold).

The end-to-end check of that plan (solve, retime, then the kinematic geometry check of the timed
trajectory; about a minute on a 2-core machine) runs only with ``TBBF_CARRY_E2E=1``.
"""

from __future__ import annotations

import os
import types

import numpy as np
import pytest

from tbbf_planner.data.tasks import get_task
from tbbf_planner.scene import ObjectSpec, Scene, SceneObject
from tbbf_planner.therbligs import Segment, Therblig
from tbbf_planner.trajectory import GripperEvent, TimedTrajectory

pytest.importorskip("pydrake")

Q_CLOSE = np.array([0.4668, 0.4515, 0.1303, -2.3582, -0.1535, 2.7928, -0.6444])
#: the carry back to the pin's place (trial times 25.6, 25.9 and 26.08 s)
Q_CARRY = np.array([[-0.416, 0.0582, -0.1414, -2.761, -0.0286, 2.8208, -2.5924],
                    [-0.2493, -0.1963, -0.2187, -2.9978, -0.1492, 2.7411, -2.2859]])
Q_BAD = np.array([-0.0492, -0.3375, -0.113, -3.0297, -0.0898, 2.3938, -1.9631])
PIN_XY_YAW = (0.4037, 0.2877, -0.9849)
BOARD_XY_YAW = (0.3263, -0.2198, -0.2971)


def _scene() -> Scene:
    specs = {o["name"]: ObjectSpec(**o) for o in get_task("board_rolling").objects}
    return Scene(objects=(SceneObject(specs["rolling_pin"], *PIN_XY_YAW),
                          SceneObject(specs["dough_board"], *BOARD_XY_YAW)))


def _carry(q_rows: np.ndarray) -> TimedTrajectory:
    """A Grasp of the pin at ``Q_CLOSE`` (closing at 0.25 s), then a Transport Loaded through ``q_rows``,
    one sample per 0.5 s, at rest at every sample."""
    Q = np.vstack([Q_CLOSE, Q_CLOSE, *q_rows])
    m = Q.shape[0]
    t = 0.5 * np.arange(m)
    seg = np.r_[0, 0, np.ones(m - 2, int)]
    segments = (Segment(Therblig.GRASP, 0, 2, "rolling_pin"), Segment(Therblig.TRANSPORT_LOADED, 2, m, "rolling_pin"))
    z = np.zeros_like(Q)
    return TimedTrajectory(t, Q, z, z.copy(), seg, segments, (GripperEvent(0.25, "close", "rolling_pin"),)).validate()


def _pin_base_contacts(contacts) -> list:
    return [c for c in contacts if {c.mine, c.other} & {"rolling_pin"} and
            ({c.mine, c.other} & {"panda_link0", "panda_link1", "panda_link2"})]


def test_the_geometry_check_finds_the_pin_in_the_base_column():
    from tbbf_planner.sim.carry_check import carry_contacts

    scene = _scene()
    clear = carry_contacts(scene, _carry(Q_CARRY))
    assert _pin_base_contacts(clear) == [], clear
    bad = _pin_base_contacts(carry_contacts(scene, _carry(np.vstack([Q_CARRY, Q_BAD]))))
    assert bad, "the pin at Q_BAD is inside panda_link1 in the simulation's geometry"
    assert all(c.therblig == "TL" and c.t > 1.5 for c in bad), bad
    assert max(c.depth for c in bad) > 0.005, bad


def _planner_clearance(q: np.ndarray) -> float:
    """m, the planner's smallest clearance (table, objects, the robot) of the arm and the pin held as at
    ``Q_CLOSE``, at ``q`` in mid-transport (>= the problem's clearance: clear)."""
    from tbbf_planner.robot import PandaKinematics
    from tbbf_planner.transfer.clearance import sample_clearance
    from tbbf_planner.transfer.kinematics import SymbolicPanda
    from tbbf_planner.transfer.retarget import _held_spheres

    scene = _scene()
    pin = scene.objects[0]
    X_EO = np.linalg.inv(PandaKinematics().fk(Q_CLOSE)) @ pin.X_WO
    view = types.SimpleNamespace(n=1, obstacles=((),), held=(_held_spheres(pin.spec, X_EO),),
                                 held_vs_table=np.array([True]), hand_vs_table=np.array([True]))
    return float(sample_clearance(view, SymbolicPanda(), q[None, :], np.array([0]), 0.01)[0])


def test_the_planner_keeps_a_carried_tool_out_of_the_base_column():
    """The planner's clearance model must see what the simulation's geometry sees at ``Q_BAD``: the held
    pin inside the robot's base (a negative clearance), and the pin clear at the carry before it."""
    assert _planner_clearance(Q_BAD) < 0.0
    assert _planner_clearance(Q_CARRY[0]) > 0.0


#: the problem of that plan (the demonstration is generated from its seed)
PROBLEM = """format: tbbf.transfer_problem
demo:
  generate: {task: board_rolling, scenario: com, seed: 3846855729, index: 0, duration: 60.0}
new_poses:
  rolling_pin: [0.4037, 0.2877, -0.9849]
  dough_board: [0.3263, -0.2198, -0.2971]
  pen_holder: [0.5841, 0.0435, -0.155]
  green_apple: [0.633, -0.1187, -1.3862]
  water_bottle: [0.6323, -0.2768, -2.0101]
backend: {name: casadi, options: {}}
"""


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("TBBF_CARRY_E2E") != "1", reason="solves a transfer (about a minute): "
                    "set TBBF_CARRY_E2E=1")
def test_the_board_rolling_plan_carries_the_pin_clear_of_the_robot(tmp_path):
    from tbbf_planner.handoff import Handoff
    from tbbf_planner.pipeline import run_problem
    from tbbf_planner.sim.carry_check import carry_contacts

    path = tmp_path / "board_rolling_com_seed1.yaml"
    path.write_text(PROBLEM)
    res = run_problem(path, tmp_path / "out", simulate=False, plots=False, diagnose=False)
    assert res.transfer_status == "solved", res.transfer.message
    traj = TimedTrajectory.load(tmp_path / "out" / "trajectory.npz")
    ho = Handoff.of(traj)
    contacts = carry_contacts(ho.judge_scene()[0], traj, limits=ho.panda_limits())
    assert contacts == [], [c.to_dict() for c in contacts]
