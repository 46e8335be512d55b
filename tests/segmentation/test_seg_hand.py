"""The hand-state rules hold on the generator's ground truth, and the decoder that carries the hand's state is
exact, keeps the minimum durations and never returns a sequence the hand forbids."""

import itertools

import numpy as np
import pytest

from tbbf_planner.data.tasks import TASKS
from tbbf_planner.errors import ValidationError
from tbbf_planner.segmentation.hand import EMPTY, HOLDING, after, allowed_in, hand_violations
from tbbf_planner.segmentation.postprocess import (MIN_FRAMES_BY_THERBLIG, clean_labels, enforce_min_duration,
                                                   grammar_from_labels, labels_to_clean_segments, viterbi_smooth)
from tbbf_planner.therbligs import Therblig

R, TE, D, G, U, TL, RL = (int(t) for t in Therblig)


def _labels(*runs):
    return np.concatenate([np.full(n, c) for c, n in runs])


@pytest.mark.parametrize("task", list(TASKS))
def test_every_task_script_obeys_the_rules(task):
    """Each task's script, with every choice of its optional steps, starting with an empty hand."""
    steps = TASKS[task].steps
    optional = [i for i, s in enumerate(steps) if s.optional > 0]
    for skip in itertools.product((False, True), repeat=len(optional)):
        gone = {i for i, k in zip(optional, skip) if k}
        lab = np.array([int(s.therblig) for i, s in enumerate(steps) if i not in gone])
        assert hand_violations(lab) == [], (task, gone)


def test_generated_ground_truth_obeys_the_rules():
    """Three generated demonstrations (a training task with two optional Delays, two novel tasks)."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.robot import PandaKinematics

    kin, cfg = PandaKinematics(), GeneratorConfig(render_image=False)
    for j, task in enumerate(("tool_pick_and_place", "foam_block_flipping", "paper_stamping")):
        demo = generate_demonstration(task, ("sim", "com")[j % 2], 7900, index=j, config=cfg, kin=kin)
        assert hand_violations(demo.labels) == [], task
        # the per-therblig minimum durations are no longer than any segment inside a demonstration
        segs = labels_to_clean_segments(demo.labels)[1:-1]
        assert all(s.length >= MIN_FRAMES_BY_THERBLIG[int(s.therblig)] for s in segs), task


def test_the_table():
    assert allowed_in(G, EMPTY) and not allowed_in(G, HOLDING) and after(G, EMPTY) == HOLDING
    assert allowed_in(RL, HOLDING) and not allowed_in(RL, EMPTY) and after(RL, HOLDING) == EMPTY
    assert not allowed_in(TL, EMPTY) and not allowed_in(U, EMPTY) and not allowed_in(TE, HOLDING)
    assert all(allowed_in(c, h) and after(c, h) == h for c in (R, D) for h in (EMPTY, HOLDING))


def test_violations_are_found_once_each():
    ok = _labels((R, 5), (TE, 5), (G, 5), (TL, 5), (U, 5), (TL, 5), (RL, 5), (TE, 5), (R, 5))
    assert hand_violations(ok) == []
    grasp_while_holding = _labels((R, 5), (TE, 5), (G, 5), (TL, 5), (G, 5), (TL, 5), (RL, 5), (TE, 5))
    v = hand_violations(grasp_while_holding)
    assert [(x.therblig, x.frame, x.hand) for x in v] == [(Therblig.GRASP, 20, "holding")]
    assert str(v[0]) == "G at frame 20 with the hand holding"
    loaded_when_empty = _labels((R, 5), (TL, 5), (RL, 5), (TE, 5))
    assert [x.therblig for x in hand_violations(loaded_when_empty)] == [Therblig.TRANSPORT_LOADED]
    # a recording that starts mid-carry: forbidden with an empty start, fine when the start is unknown
    assert hand_violations(loaded_when_empty, initial_hand=None) == []
    assert len(hand_violations(loaded_when_empty, initial_hand="holding")) == 0
    with pytest.raises(ValidationError):
        hand_violations(ok, initial_hand="full")
    with pytest.raises(ValidationError):
        hand_violations(np.array([0, 9]))


def _brute_force(logp, cost, dur, hand):
    """The best score over every label sequence of ``n`` frames (interior segments at least ``dur`` frames;
    with ``hand``, every segment, and none the hand forbids, the hand empty at the start), enumerated."""
    n = logp.shape[0]
    seqs = np.array(list(itertools.product(range(7), repeat=n)))
    change = seqs[:, 1:] != seqs[:, :-1]
    score = logp[np.arange(n), seqs].sum(1)
    score += np.where(change, -np.where(change, cost[seqs[:, :-1], seqs[:, 1:]], 0.0), 0.0).sum(1)
    ok = np.ones(len(seqs), dtype=bool)
    start = np.zeros(len(seqs), dtype=int)
    state = np.full(len(seqs), EMPTY)
    need = np.array([{TE: EMPTY, G: EMPTY, TL: HOLDING, U: HOLDING, RL: HOLDING}.get(c, -1) for c in range(7)])
    effect = np.array([{G: HOLDING, RL: EMPTY}.get(c, -1) for c in range(7)])
    for i in range(n):
        new = np.ones(len(seqs), dtype=bool) if i == 0 else change[:, i - 1]
        if i > 0:  # a segment ended at i-1: interior ones keep their minimum
            ended = new & ((start > 0) | hand)
            ok &= ~ended | (i - start >= dur[seqs[:, i - 1]])
            start = np.where(new, i, start)
        c = seqs[:, i]
        if hand:
            ok &= ~new | (need[c] < 0) | (need[c] == state)
            state = np.where(new & (effect[c] >= 0), effect[c], state)
    if hand:  # the last segment keeps its minimum too
        ok &= n - start >= dur[seqs[:, -1]]
    return score[ok].max()


def _score(logp, cost, lab):
    runs = labels_to_clean_segments(lab)
    return logp[np.arange(len(lab)), lab].sum() + sum(-cost[a.therblig, b.therblig] for a, b in zip(runs, runs[1:]))


def test_decoder_is_exact_against_brute_force(rng):
    grammar = rng.random((7, 7)) < 0.5
    cost = 1.0 + np.where(grammar, 0.0, 3.0)
    for dur in (np.full(7, 2), np.array([1, 3, 1, 2, 3, 2, 2])):
        for hand in (False, True):
            for _ in range(2):
                p = rng.dirichlet(np.ones(7) * 0.5, size=6)
                logp = np.log(np.clip(p, 1e-9, 1.0))
                lab = viterbi_smooth(p, 1.0, grammar, 3.0, min_frames=dur, hand=hand)
                runs = labels_to_clean_segments(lab)
                assert all(s.length >= dur[int(s.therblig)] for s in (runs if hand else runs[1:-1]))
                assert not (hand and hand_violations(lab))
                assert _score(logp, cost, lab) == pytest.approx(_brute_force(logp, cost, dur, hand), abs=1e-9)


def test_decoded_labels_never_break_the_rules(rng):
    for _ in range(10):
        p = rng.dirichlet(np.ones(7) * 0.3, size=int(rng.integers(1, 200)))
        for initial in ("empty", None):
            out = clean_labels(p, initial_hand=initial)
            assert hand_violations(out, initial_hand=initial) == []
            segs = labels_to_clean_segments(out)
            assert min(s.length for s in segs) >= 4 or len(segs) == 1


def _press_probs():
    """A held tool's press that the network reads as a Grasp (the stamp on its ink pad)."""
    lab = _labels((R, 20), (TE, 30), (G, 20), (TL, 25), (G, 20), (TL, 25), (RL, 20), (TE, 30), (R, 20))
    p = np.full((lab.size, 7), 0.002)
    p[np.arange(lab.size), lab] = 0.97
    p[95:115, G], p[95:115, U] = 0.88, 0.1  # the "Grasp" at 95..115 is the press, a Use
    return lab, p / p.sum(1, keepdims=True)


def _grammar():
    """The transitions of two training scripts (as a checkpoint stores them)."""
    return grammar_from_labels([[int(s.therblig) for s in TASKS[t].steps]
                                for t in ("tool_pick_and_place", "crossbeam_cutting")])


def test_a_press_read_as_a_grasp_becomes_a_use():
    lab, p = _press_probs()
    old = clean_labels(p, _grammar(), hand=False, min_frames=4)
    assert hand_violations(old) and old[100] == G  # the grammar alone keeps the Grasp while holding
    new = clean_labels(p, _grammar())
    assert hand_violations(new) == []
    assert [s.therblig.code for s in labels_to_clean_segments(new)] == \
        ["R", "TE", "G", "TL", "U", "TL", "RL", "TE", "R"]
    assert (new[95:115] == U).all()


def test_absorbing_a_short_first_segment_keeps_the_hand_right():
    lab = _labels((G, 2), (TL, 12), (RL, 12), (TE, 20), (R, 8))
    p = np.full((lab.size, 7), 0.01)
    p[np.arange(lab.size), lab] = 0.94
    plain = enforce_min_duration(lab, p, MIN_FRAMES_BY_THERBLIG)
    assert plain[0] == TL  # into its only neighbour: a carry from an empty hand
    kept = enforce_min_duration(lab, p, MIN_FRAMES_BY_THERBLIG, hand=True)
    np.testing.assert_array_equal(kept, lab)
    assert hand_violations(kept) == [] and hand_violations(plain) != []


def test_bad_minimum_durations_are_named():
    with pytest.raises(ValidationError, match="min_frames"):
        clean_labels(np.full((5, 7), 1 / 7), min_frames=[4, 4])
