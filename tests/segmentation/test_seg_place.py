"""A transport goes somewhere: a Transport Loaded between two Uses at one place, and a Release and Grasp at one
place around a press, are part of the Use."""

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.segmentation.hand import hand_violations
from tbbf_planner.segmentation.postprocess import (PLACE_CHANGE_MIN, clean_labels, labels_to_clean_segments,
                                                   merge_in_place_regrasps, merge_in_place_uses)
from tbbf_planner.therbligs import Therblig

R, TE, G, U, TL, RL = (int(t) for t in (Therblig.REST, Therblig.TRANSPORT_EMPTY, Therblig.GRASP, Therblig.USE,
                                        Therblig.TRANSPORT_LOADED, Therblig.RELEASE))


def _labels(script):
    return np.concatenate([np.full(k, c, dtype=np.int64) for c, k in script])


def _path(script, places, seed=0):
    """TCP positions: each segment's frames around its place (x, y, z), 2 mm of horizontal tremor, the
    height moving linearly through the segment (a descent into or a lift out of a container)."""
    rng = np.random.default_rng(seed)
    out = []
    for (_, k), (x, y, z0, z1) in zip(script, places):
        p = np.column_stack([np.full(k, x), np.full(k, y), np.linspace(z0, z1, k)])
        p[:, :2] += rng.normal(0.0, 0.002, (k, 2))
        out.append(p)
    return np.concatenate(out)


#: A scoop read as Use, a 12-frame Transport Loaded (its descent) and Use again, then a real transport to a
#: second container 25 cm away and its Use.
SCOOP = [(R, 20), (TE, 40), (G, 20), (TL, 40), (U, 30), (TL, 12), (U, 40), (TL, 40), (U, 50), (TL, 40),
         (RL, 20), (TE, 40), (R, 20)]
BOWL, MUG = (0.50, 0.10), (0.50, -0.15)
SCOOP_PLACES = [(0.3, 0.0, 0.3, 0.3), (0.4, 0.0, 0.3, 0.1), (0.45, 0.2, 0.1, 0.05), (0.45, 0.2, 0.2, 0.2),
                (*BOWL, 0.2, 0.19), (*BOWL, 0.19, 0.15), (*BOWL, 0.15, 0.2), (0.5, 0.0, 0.25, 0.25),
                (*MUG, 0.22, 0.22), (0.45, 0.2, 0.2, 0.1), (0.45, 0.2, 0.1, 0.1), (0.4, 0.0, 0.1, 0.3),
                (0.3, 0.0, 0.3, 0.3)]


def _uses(lab):
    return [(s.start, s.stop) for s in labels_to_clean_segments(lab) if s.therblig is Therblig.USE]


def test_a_transport_between_two_uses_at_one_place_is_part_of_the_use():
    lab, p = _labels(SCOOP), _path(SCOOP, SCOOP_PLACES)
    out = merge_in_place_uses(lab, p)
    assert _uses(lab) == [(120, 150), (162, 202), (242, 292)]
    assert _uses(out) == [(120, 202), (242, 292)]  # the scoop is one Use; the mug's Use stays apart
    changed = np.flatnonzero(out != lab)
    assert changed.tolist() == list(range(150, 162))  # only the in-place transport's frames


def test_uses_at_different_places_stay_apart():
    script = [(G, 20), (TL, 30), (U, 60), (TL, 20), (U, 60), (TL, 30), (RL, 20)]
    for dx in (PLACE_CHANGE_MIN * 1.5, 0.06, 0.12):  # another place on the same target, e.g. a second cut
        places = [(0.4, 0.0, 0.1, 0.1), (0.4, 0.0, 0.2, 0.2), (0.5, 0.0, 0.1, 0.1), (0.5 + dx / 2, 0.0, 0.15, 0.15),
                  (0.5 + dx, 0.0, 0.1, 0.1), (0.4, 0.0, 0.2, 0.2), (0.4, 0.0, 0.1, 0.1)]
        lab = _labels(script)
        assert merge_in_place_uses(lab, _path(script, places, seed=1)).tolist() == lab.tolist(), dx


def test_a_chain_of_in_place_transports_merges_into_one_use():
    script = [(TL, 20), (U, 30), (TL, 10), (U, 30), (TL, 10), (U, 30), (TL, 20)]
    places = [(0.4, 0.0, 0.2, 0.2)] + [(0.5, 0.1, 0.1, 0.1)] * 5 + [(0.4, 0.0, 0.2, 0.2)]
    out = merge_in_place_uses(_labels(script), _path(script, places, seed=2))
    assert _uses(out) == [(20, 130)]


def test_clean_labels_applies_the_rule_only_with_positions():
    lab, p = _labels(SCOOP), _path(SCOOP, SCOOP_PLACES, seed=3)
    prob = np.full((lab.size, 7), 0.01)
    prob[np.arange(lab.size), lab] = 0.94
    without = clean_labels(prob)
    assert _uses(without) == _uses(lab)  # the decoder keeps a confident 12-frame transport
    assert _uses(clean_labels(prob, p_WE=p)) == [(120, 202), (242, 292)]


def test_bad_positions_are_named():
    lab = _labels(SCOOP)
    with pytest.raises(ValidationError, match="p_WE"):
        merge_in_place_uses(lab, np.zeros((lab.size - 1, 3)))
    p = _path(SCOOP, SCOOP_PLACES)
    p[155, 0] = np.nan
    with pytest.raises(ValidationError) as e:
        merge_in_place_uses(lab, p)
    assert e.value.frame == 155 and e.value.field == "p_WE"


def test_no_true_use_of_any_task_is_merged():
    """The generator's own labels of every task (one fresh draw each) pass through both rules unchanged:
    consecutive Uses of the task library act at places further apart than the threshold, and so do a
    Release and the next Grasp."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.data.tasks import TASKS
    from tbbf_planner.demo import FORCE_E, P_WE
    from tbbf_planner.robot import PandaKinematics

    kin, cfg = PandaKinematics(), GeneratorConfig(render_image=False)
    for k, task in enumerate(TASKS):
        scenario = ("sim", "com")[k % 2]
        d = generate_demonstration(task, scenario, 8311, index=k, config=cfg, kin=kin)
        y = np.asarray(d.labels, dtype=np.int64)
        assert merge_in_place_uses(y, d.states[:, P_WE]).tolist() == y.tolist(), (task, scenario)
        assert merge_in_place_regrasps(y, d.states[:, P_WE], d.states[:, FORCE_E]).tolist() == y.tolist(), task


#: A scoop the network read as a regrasp: Use (the tilt), Release (the press), Transport Empty (the lift),
#: Grasp, then a real transport to the mug and its Use.
REGRASP = [(R, 20), (TE, 40), (G, 20), (TL, 40), (U, 25), (RL, 25), (TE, 20), (G, 12), (TL, 40), (U, 50),
           (TL, 40), (RL, 20), (TE, 40), (R, 20)]
REGRASP_PLACES = [(0.3, 0.0, 0.3, 0.3), (0.4, 0.0, 0.3, 0.1), (0.45, 0.2, 0.1, 0.05), (0.45, 0.2, 0.2, 0.2),
                  (*BOWL, 0.2, 0.17), (*BOWL, 0.17, 0.15), (*BOWL, 0.15, 0.2), (*BOWL, 0.2, 0.21),
                  (0.5, 0.0, 0.25, 0.25), (*MUG, 0.22, 0.22), (0.45, 0.2, 0.2, 0.1), (0.45, 0.2, 0.1, 0.1),
                  (0.4, 0.0, 0.1, 0.3), (0.3, 0.0, 0.3, 0.3)]
PRESS = slice(150, 158)  # inside the Release read from the press


def _force(n, press=3.0, seed=0):
    """A wrist force: 0.15-N noise, a 0.5-N payload while holding, and a press of ``press`` N on PRESS."""
    rng = np.random.default_rng(seed)
    f = rng.normal(0.0, 0.15, (n, 3))
    f[80:420, 2] += 0.5
    f[PRESS, 2] -= press
    return f


def test_a_release_and_grasp_at_one_place_around_a_press_is_part_of_the_use():
    lab, p = _labels(REGRASP), _path(REGRASP, REGRASP_PLACES, seed=4)
    out = merge_in_place_regrasps(lab, p, _force(lab.size))
    assert _uses(out) == [(120, 202), (242, 292)]
    assert np.flatnonzero(out != lab).tolist() == list(range(145, 202))  # the Release's first to the Grasp's last
    assert not hand_violations(out)


def test_no_press_or_another_place_is_a_regrasp_kept():
    lab, p = _labels(REGRASP), _path(REGRASP, REGRASP_PLACES, seed=5)
    assert merge_in_place_regrasps(lab, p, _force(lab.size, press=0.0)).tolist() == lab.tolist()  # no press
    far = p.copy()
    far[190:202, 0] += 1.5 * PLACE_CHANGE_MIN  # the Grasp takes an object beside the one released
    assert merge_in_place_regrasps(lab, far, _force(lab.size)).tolist() == lab.tolist()


def test_clean_labels_drops_the_in_place_regrasp_with_force_and_positions():
    lab, p = _labels(REGRASP), _path(REGRASP, REGRASP_PLACES, seed=6)
    f = _force(lab.size)
    prob = np.full((lab.size, 7), 0.01)
    prob[np.arange(lab.size), lab] = 0.94
    def codes(out):
        return " ".join(s.therblig.code for s in labels_to_clean_segments(out))

    regrasp = "R TE G TL U RL TE G TL U TL RL TE R"
    assert codes(clean_labels(prob, force=f)) == regrasp  # the press alone cannot outweigh the Release
    assert codes(clean_labels(prob, p_WE=p)) == regrasp  # no force: no press to go by
    out = clean_labels(prob, force=f, p_WE=p)
    assert codes(out) == "R TE G TL U TL U TL RL TE R" and _uses(out) == [(120, 202), (242, 292)]


def test_regrasp_bad_force_is_named():
    lab, p = _labels(REGRASP), _path(REGRASP, REGRASP_PLACES)
    with pytest.raises(ValidationError, match="force"):
        merge_in_place_regrasps(lab, p, _force(lab.size)[:-3])
