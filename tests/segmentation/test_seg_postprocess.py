"""Post-processing removes flicker and keeps well-supported segments."""

import numpy as np

from tbbf_planner.segmentation.postprocess import (clean_labels, enforce_min_duration, labels_to_clean_segments,
                                                   viterbi_smooth)


def _probs(labels, conf=0.8):
    p = np.full((len(labels), 7), (1 - conf) / 6)
    p[np.arange(len(labels)), labels] = conf
    return p


def test_single_frame_flicker_removed():
    lab = np.array([0] * 20 + [1] * 20)
    noisy = lab.copy()
    noisy[[5, 13, 27]] = [3, 1, 0]
    out = clean_labels(_probs(noisy))
    np.testing.assert_array_equal(out, lab)


def test_supported_segments_survive():
    # the grammar-only decoder with one minimum for all: an 8-frame Use between Rest and Transport Empty
    lab = np.array([0] * 15 + [4] * 8 + [1] * 15)
    np.testing.assert_array_equal(clean_labels(_probs(lab, 0.95), hand=False, min_frames=4), lab)
    # the default decoder (hand state, minimum per therblig): a 12-frame Grasp the hand allows
    lab = np.array([0] * 15 + [1] * 20 + [3] * 12 + [5] * 15)
    np.testing.assert_array_equal(clean_labels(_probs(lab, 0.95)), lab)


def test_min_duration_merges_to_more_probable_neighbour():
    lab = np.array([0] * 10 + [2] * 2 + [1] * 10)
    p = _probs(lab)
    p[10:12, 1] = 0.15  # the short segment looks more like its right neighbour
    out = enforce_min_duration(lab, p, min_frames=3)
    np.testing.assert_array_equal(out, [0] * 10 + [1] * 12)


def test_invariants_random(rng):
    for _ in range(20):
        p = rng.dirichlet(np.ones(7), size=120)
        out = clean_labels(p)
        segs = labels_to_clean_segments(out)
        assert out.shape == (120,) and segs[0].start == 0 and segs[-1].stop == 120
        assert min(s.length for s in segs) >= 4 or len(segs) == 1
        assert viterbi_smooth(p, 0.0).tolist() == p.argmax(1).tolist()
