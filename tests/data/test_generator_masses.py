"""GeneratorConfig.payload_mass_range: the masses of grasped objects vary between demonstrations."""

import numpy as np
import pytest

from tbbf_planner.data.generator import GENERATOR_VERSION, GeneratorConfig, generate_demonstration
from tbbf_planner.data.tasks import get_task
from tbbf_planner.errors import ValidationError
from tbbf_planner.robot import PandaKinematics

TASK = "tool_pick_and_place"


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def _masses(d):
    return {o.spec.name: o.spec.mass for o in d.scene_obj().objects}


def test_grasped_masses_are_randomised_on_request_and_the_motion_is_not(kin):
    assert GeneratorConfig().payload_mass_range is None and GENERATOR_VERSION >= 2  # default: the task's own
    cfg = GeneratorConfig(render_image=False, payload_mass_range=(0.02, 1.5))
    nominal = {o["name"]: o["mass"] for o in get_task(TASK).objects}
    grasped = set(get_task(TASK).grasps)
    seen = []
    for i in range(4):
        d = generate_demonstration(TASK, "sim", 5, index=i, kin=kin, config=cfg)
        m = _masses(d)
        for name, mass in m.items():
            if name in grasped:
                assert 0.02 <= mass <= 1.5
            else:
                assert mass == nominal[name]  # trays, surfaces, containers keep theirs
        seen.append([m[g] for g in sorted(grasped)])
        assert d.meta["config"]["payload_mass_range"] == [0.02, 1.5]
        assert d.meta["generator_version"] == GENERATOR_VERSION
    seen = np.array(seen)
    assert np.unique(seen).size == seen.size  # a new draw per object and demonstration

    # same demonstration with the nominal masses: identical motion and labels, only the wrench differs
    d = generate_demonstration(TASK, "sim", 5, index=0, kin=kin, config=cfg)
    e = generate_demonstration(TASK, "sim", 5, index=0, kin=kin, config=GeneratorConfig(render_image=False))
    assert _masses(e) == nominal
    np.testing.assert_array_equal(d.states[:, :20], e.states[:, :20])
    np.testing.assert_array_equal(d.labels, e.labels)
    assert not np.allclose(d.states[:, 20:], e.states[:, 20:])
    # the felt weight follows the drawn mass: median |f| while carrying the screwdriver ~ m g
    for demo in (d, e):
        seg = [s for s in demo.meta["segments"] if s["therblig"] == "TL"][0]
        f = np.linalg.norm(demo.states[seg["start"] + 3:seg["stop"] - 3, 20:23], axis=1)
        m = _masses(demo)["screwdriver"]
        assert abs(np.median(f) - m * 9.81) < 0.8 + 0.15 * m * 9.81


def test_bad_range_is_a_named_error(kin):
    with pytest.raises(ValidationError, match="payload_mass_range"):
        generate_demonstration(TASK, "sim", 0, kin=kin, config=GeneratorConfig(render_image=False,
                                                                             payload_mass_range=(0.5, 0.1)))
