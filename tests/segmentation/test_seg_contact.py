"""A press is a Use: the wrist force's contact and press frames, and the decoder's charge on the other states."""

import numpy as np
import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.segmentation.hand import contact_frames, press_frames
from tbbf_planner.segmentation.postprocess import CONTACT_COST, clean_labels, contact_weighted, labels_to_clean_segments
from tbbf_planner.therbligs import Therblig

R, TE, G, U, TL, RL = (int(t) for t in (Therblig.REST, Therblig.TRANSPORT_EMPTY, Therblig.GRASP, Therblig.USE,
                                        Therblig.TRANSPORT_LOADED, Therblig.RELEASE))
#: A one-Use script: (therblig, frames); the Use (frames 120-210) presses on frames PRESS.
SCRIPT = [(R, 20), (TE, 40), (G, 20), (TL, 40), (U, 90), (TL, 40), (RL, 20), (TE, 40), (R, 20)]
PRESS = slice(195, 203)


def _force(seed=0, press=3.0):
    """A wrist force: a 1-N payload from the Grasp to the Release, a slow drift, 0.15-N noise and a press."""
    rng = np.random.default_rng(seed)
    n = sum(k for _, k in SCRIPT)
    f = rng.normal(0.0, 0.15, (n, 3))
    f += np.linspace(0.0, 0.5, n)[:, None] * np.array([1.0, -0.5, 0.3])  # drift
    f[70:260, 2] += 1.0  # the payload's weight (the grasp closes at 70, the release opens at 260)
    f[PRESS, 2] -= press
    return f


def test_contact_frames_are_the_press_not_the_weight_or_the_drift():
    for seed in range(5):
        c = contact_frames(_force(seed))
        assert c[PRESS].sum() >= 7, seed
        outside = np.ones(c.size, bool)
        outside[PRESS.start - 1:PRESS.stop + 1] = False
        assert c[outside].sum() == 0, (seed, np.flatnonzero(c & outside))


def test_a_grasp_transient_is_contact_but_no_press():
    f = _force(3, press=0.0)
    f[70:72, 2] += 2.5  # the fingers closing: two frames
    c, p = contact_frames(f), press_frames(f)
    assert c[70:72].all() and not p.any()
    assert press_frames(_force(3))[PRESS].sum() >= 7


def test_contact_frames_none_without_a_press():
    assert contact_frames(_force(1, press=0.0)).sum() == 0
    assert contact_frames(np.zeros((50, 3))).sum() == 0
    assert contact_frames(np.zeros((0, 3))).shape == (0,)


def test_contact_frames_bad_input_is_named():
    with pytest.raises(ValidationError, match="force"):
        contact_frames(np.zeros((10, 2)))
    bad = np.zeros((10, 3))
    bad[4, 1] = np.nan
    with pytest.raises(ValidationError) as e:
        contact_frames(bad)
    assert e.value.frame == 4


def _prob(lean=0.6):
    """Frame probabilities following SCRIPT, except that the Use's last 30 frames (the press among them) lean
    towards Transport Loaded with probability ``lean``: the network's reading that split the scoop."""
    rows = []
    for th, k in SCRIPT:
        p = np.full((k, 7), 0.02)
        p[:, th] = 0.88
        rows.append(p)
    p = np.concatenate(rows)
    p[180:210] = 0.02
    p[180:210, TL], p[180:210, U] = lean, 0.88 - lean
    return p / p.sum(1, keepdims=True)


def _uses(lab):
    return [(s.start, s.stop) for s in labels_to_clean_segments(lab) if s.therblig is Therblig.USE]


def test_a_press_read_as_transport_stays_in_the_use():
    p, f = _prob(), _force(0)
    without = clean_labels(p)
    assert len(_uses(without)) == 1 and _uses(without)[0][1] <= PRESS.start  # the press fell into the TL
    with_force = clean_labels(p, force=f)
    (start, stop), = _uses(with_force)
    assert start <= 140 and stop >= PRESS.stop  # the press is inside the Use
    assert clean_labels(p, force=_force(0, press=0.0)).tolist() == without.tolist()  # no contact: no change


def test_contact_weighted_charges_all_but_use_on_press_frames():
    p, f = _prob(), _force(2)
    w = contact_weighted(p, f)
    c = press_frames(f)
    assert c.any()
    assert np.array_equal(w[~c], p[~c])
    other = [i for i in range(7) if i != U]
    assert np.allclose(w[c][:, other], p[c][:, other] * np.exp(-CONTACT_COST))
    assert np.array_equal(w[c][:, U], p[c][:, U])
    with pytest.raises(ValidationError, match="frames"):
        contact_weighted(p, f[:-1])
