"""A run whose state runs away stops as a simulation error naming the object and the time."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pydrake")
pytest.importorskip("pinocchio")

from tbbf_planner.errors import ValidationError  # noqa: E402
from tbbf_planner.sim import ContactConfig, SimConfig, SimStatus, pick_place_example, simulate  # noqa: E402
from tbbf_planner.sim.divergence import find_divergence, state_indices  # noqa: E402


def _free_box_plant():
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import SpatialInertia

    plant = MultibodyPlant(0.0)
    body = plant.AddRigidBody("paper", SpatialInertia.SolidBoxWithMass(0.005, 0.21, 0.15, 0.002))
    plant.Finalize()
    return plant, body, plant.CreateDefaultContext()


def test_find_divergence_names_a_non_finite_or_runaway_object():
    plant, body, ctx = _free_box_plant()
    none = np.zeros(0, dtype=int)
    assert find_divergence(plant, ctx, {"paper": body}, none, none, 100.0, 1000.0) is None
    v = np.zeros(6)
    v[:3] = [1500.0, 0.0, 0.0]  # rad/s
    plant.SetVelocities(ctx, v)
    msg = find_divergence(plant, ctx, {"paper": body}, none, none, 100.0, 1000.0)
    assert msg and "'paper'" in msg and "1.5e+03 rad/s" in msg
    x = np.r_[plant.GetPositions(ctx), np.zeros(6)]
    x[-1] = np.nan  # through the context: the plant's own setters refuse a non-finite state
    ctx.SetContinuousState(x)
    assert "'paper': non-finite" in find_divergence(plant, ctx, {"paper": body}, none, none, 100.0, 1000.0)


def test_the_indexed_check_gives_the_same_diagnosis():
    """With the precomputed index the quiet case is one vectorised test; every other state falls through
    to the per-object diagnosis: the same answer as without the index, at rest, spinning, fast, non-finite."""
    plant, body, ctx = _free_box_plant()
    none = np.zeros(0, dtype=int)
    bodies = {"paper": body}
    index = state_indices(bodies)
    assert index.shape == (1, 6) and index[0, 0] == body.floating_velocities_start_in_v()
    for v in ([0.0] * 6, [999.0, 0, 0, 0, 0, 0], [1500.0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 99.0, 0],
              [0, 0, 0, 60.0, 0, 80.0 + 1e-9], [0, 0, 0, 0, 0, 101.0]):
        plant.SetVelocities(ctx, np.asarray(v, dtype=float))
        plain = find_divergence(plant, ctx, bodies, none, none, 100.0, 1000.0)
        assert find_divergence(plant, ctx, bodies, none, none, 100.0, 1000.0, index) == plain
        assert (plain is None) == (max(np.linalg.norm(v[:3]), np.linalg.norm(v[3:]) / 0.1) <= 1000.0)
    x = np.r_[plant.GetPositions(ctx), np.zeros(6)]
    x[0] = np.nan
    ctx.SetContinuousState(x)
    assert "non-finite" in find_divergence(plant, ctx, bodies, none, none, 100.0, 1000.0, index)


def test_a_failed_drake_assertion_in_the_step_is_a_runtime_error_with_the_time():
    from tbbf_planner.sim.simulate import _advance

    class _Sim:  # a simulator whose step fails Drake's finiteness check, as pydrake raises it
        def get_context(self):
            return self

        def get_time(self):
            return 14.19

        def AdvanceTo(self, t):
            raise SystemExit("Failure at multibody_plant.h:3021 in SetPositionsAndVelocities(): condition "
                             "'AllFinite(q)' failed.")

    with pytest.raises(RuntimeError, match=r"t = 14\.190 s: Failure at .*AllFinite"):
        _advance(_Sim(), 15.0)


def test_an_object_beyond_the_speed_bound_stops_the_run_with_its_name_and_time():
    """The carried block moves at about 0.3 m/s: with a 0.05-m/s bound the run must stop as a simulation
    error naming it, after the grasp (when it starts moving), never as a success."""
    ex = pick_place_example(move_time=0.6, hold_time=0.6)
    r = simulate(ex.scene, ex.traj, config=SimConfig(settle_time=0.1, max_object_speed=0.05))
    assert r.status is SimStatus.SIM_ERROR
    assert "diverged" in r.diagnosis[0] and "'block'" in r.diagnosis[0]
    t = float(r.diagnosis[0].split("t = ")[1].split(" s")[0])
    close = min(e.at for e in ex.traj.events if e.action == "close")
    assert close < t < float(ex.traj.t[-1])


@pytest.mark.parametrize(("kwargs", "field"), [({"max_object_speed": 0.0}, "max_object_speed"),
                                               ({"max_object_spin": -1.0}, "max_object_spin")])
def test_divergence_bounds_are_validated(kwargs, field):
    with pytest.raises(ValidationError) as e:
        SimConfig(**kwargs)
    assert e.value.field == field


def test_hydroelastic_margin_is_validated():
    assert ContactConfig().hydroelastic_margin == 0.001
    with pytest.raises(ValidationError) as e:
        ContactConfig(hydroelastic_margin=-0.001)
    assert e.value.field == "contact.hydroelastic_margin"
