"""The input checks accept everything the project generates itself: every task's demonstrations (both
scenarios, several seeds, nominal and randomised payload masses) and the scenes they were recorded in."""

import numpy as np
import pytest

from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
from tbbf_planner.data.tasks import TASKS
from tbbf_planner.demo import Demonstration
from tbbf_planner.robot import PandaKinematics
from tbbf_planner.scene import Scene

#: config name -> (config, seeds); randomised masses change only the wrench (the motion is the same)
CONFIGS = {"nominal": (GeneratorConfig(render_image=False), (0, 1)),
           "payload": (GeneratorConfig(render_image=False, payload_mass_range=(0.02, 1.5)), (2,))}


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


@pytest.mark.parametrize("task", list(TASKS))
def test_generated_demonstrations_pass_every_check(task, kin):
    for scenario in ("sim", "com"):
        for name, (cfg, seeds) in CONFIGS.items():
            for seed in seeds:
                d = generate_demonstration(task, scenario, seed, config=cfg, kin=kin)
                where = (task, scenario, seed, name)
                d.validate()
                d.check_consistency(kin)
                assert abs(d.rate_hz - 10.0) < 1e-9, where
                assert Scene.from_dict(d.scene).layout_problems() == [], where


def test_a_saved_demonstration_loads_unchanged(tmp_path, kin):
    d = generate_demonstration("paper_stamping", "com", 3, config=CONFIGS["payload"][0], kin=kin)
    e = Demonstration.load(d.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(e.states, d.states)
    np.testing.assert_array_equal(e.labels, d.labels)
    assert e.meta == d.meta
