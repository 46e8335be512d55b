"""What the hand holds: the hand-state rules of the therbligs, and checks of label sequences against them.

A one-armed demonstration's hand is either **empty** or **holding** one object. The therbligs' meaning
(DESIGN.md's vocabulary) fixes which of them can happen in which state and how they change it:

=========================  ==================  ===============
therblig                   hand before it      hand after it
=========================  ==================  ===============
Transport Empty (TE)       empty               empty
Grasp (G)                  empty               holding
Transport Loaded (TL)      holding             holding
Use (U)                    holding             holding
Release (RL)               holding             empty
Rest (R), Delay (D)        either              unchanged
=========================  ==================  ===============

Rest and Delay carry no rule: a hand may wait with or without an object. (In the generator's eleven task
scripts both occur only with an empty hand; that is how the scripts are written, not what the words
mean, so the decoder does not rely on it.) Every ground-truth label sequence of the generator obeys the
table with the hand empty at the first frame (``tests/segmentation/test_seg_hand.py`` checks every task
script with each choice of its optional steps, and generated demonstrations).

:func:`hand_violations` replays a label sequence through the table and lists each segment that the hand
state forbids (a Grasp while holding, a Transport Loaded with an empty hand, ...). After a forbidden
segment the replay goes on as if it had happened (a Grasp leaves the hand holding, a Release empty, a
Transport Loaded holding), so one mistake is counted once. The decoder (:mod:`tbbf_planner.segmentation.postprocess`) uses the same
table to exclude such sequences.

**A press is a Use.** Transport Empty and Transport Loaded move the hand (and what it holds) through
free space, Rest and Delay wait, and a Grasp or a Release touches only for the moment the fingers
close or open; a contact force held at the wrist is a Use pressing its object. :func:`contact_frames`
finds the frames whose wrist force stands out from the force's free-motion level: that level is a
running median of the force (:data:`CONTACT_HALF_WINDOW` frames either side, wide enough that a press
of up to that many frames does not move it, and a median keeps the step of a payload's weight taken up
at a Grasp or put down at a Release where it is), so the held payload's weight and the sensor's slow
drift drop out; a frame is in contact when its deviation from that level exceeds
:data:`CONTACT_SIGMAS` times the demonstration's own force noise (a robust standard deviation, 1.4826 x
the median absolute deviation over all frames and axes). No threshold is per task.
:func:`press_frames` keeps the contact episodes longer than :data:`PRESS_MIN_FRAMES` (a touch that
outlasts the shortest therblig is a step of its own, not the end of a Grasp or Release); the decoder
charges every state but Use on them (:data:`~tbbf_planner.segmentation.postprocess.CONTACT_COST`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.therbligs import NUM_THERBLIGS, Therblig

__all__ = ["EMPTY", "HOLDING", "HAND_STATES", "REQUIRES", "EFFECT", "allowed_in", "after", "initial_states",
           "HandViolation", "hand_violations", "contact_frames", "press_frames"]

EMPTY, HOLDING = 0, 1
#: The hand states' names, indexed by :data:`EMPTY` / :data:`HOLDING`.
HAND_STATES: tuple[str, str] = ("empty", "holding")

#: The hand state a therblig needs (absent: either).
REQUIRES: dict[Therblig, int] = {
    Therblig.TRANSPORT_EMPTY: EMPTY,
    Therblig.GRASP: EMPTY,
    Therblig.TRANSPORT_LOADED: HOLDING,
    Therblig.USE: HOLDING,
    Therblig.RELEASE: HOLDING,
}
#: The hand state a therblig leaves (absent: unchanged).
EFFECT: dict[Therblig, int] = {Therblig.GRASP: HOLDING, Therblig.RELEASE: EMPTY}
#: A contact episode of more than this many frames is a press (4 frames: the shortest therblig the
#: generator's annotator produces, ``postprocess.MIN_FRAMES``).
PRESS_MIN_FRAMES = 4
#: Half-width (frames) of the running median giving the wrist force's free-motion level: 1 s at 10 Hz,
#: longer than a press the generator's tasks hold (under 1 s), shorter than the sensor's drift.
CONTACT_HALF_WINDOW = 10
#: A frame is in contact when its force deviates from the free-motion level by more than this many times
#: the demonstration's force noise (per axis; the deviation's norm of pure noise exceeds 5 sigma on about
#: one frame in 60 000).
CONTACT_SIGMAS = 5.0
#: Floor of the noise estimate, N: a noiseless force (a synthetic test signal) still has a threshold.
CONTACT_NOISE_FLOOR = 1e-3


def allowed_in(therblig: int, hand: int) -> bool:
    """Whether ``therblig`` can happen while the hand is in state ``hand``."""
    need = REQUIRES.get(Therblig(int(therblig)))
    return need is None or need == hand


def after(therblig: int, hand: int) -> int:
    """The hand state after a segment of ``therblig`` that began in state ``hand``: its effect, else the state
    it needs (a forbidden segment is taken at its word: a Transport Loaded leaves the hand holding), else
    ``hand``."""
    th = Therblig(int(therblig))
    return EFFECT.get(th, REQUIRES.get(th, hand))


def initial_states(initial_hand: str | None) -> tuple[int, ...]:
    """The hand states a recording may start in: ``"empty"``, ``"holding"`` or None (either)."""
    if initial_hand is None:
        return (EMPTY, HOLDING)
    if initial_hand not in HAND_STATES:
        raise ValidationError(f"unknown hand state {initial_hand!r}", field="initial_hand",
                              expected="'empty', 'holding' or None (either)")
    return (HAND_STATES.index(initial_hand),)


@dataclass(frozen=True)
class HandViolation:
    """A segment the hand state forbids: its therblig, first frame and the hand state it began in."""

    therblig: Therblig
    frame: int
    hand: str

    def __str__(self) -> str:
        return f"{self.therblig.code} at frame {self.frame} with the hand {self.hand}"


def hand_violations(labels, initial_hand: str | None = "empty") -> list[HandViolation]:
    """The segments of per-frame ``labels`` ``(n,)`` that the hand-state table forbids, in order.

    With ``initial_hand=None`` the recording may start in either state: the start that gives fewer
    violations is taken (the empty hand on a tie).
    """
    lab = np.asarray(labels)
    if lab.ndim != 1 or (lab.size and (lab.min() < 0 or lab.max() >= NUM_THERBLIGS)):
        raise ValidationError("labels are not therblig codes", field="labels",
                              expected=f"a 1-D array of integers in [0, {NUM_THERBLIGS})")
    if lab.size == 0:
        return []
    starts = np.concatenate([[0], np.flatnonzero(np.diff(lab)) + 1])
    best: list[HandViolation] | None = None
    for h0 in initial_states(initial_hand):
        hand, found = h0, []
        for s in starts:
            th = int(lab[s])
            if not allowed_in(th, hand):
                found.append(HandViolation(Therblig(th), int(s), HAND_STATES[hand]))
            hand = after(th, hand)
        if best is None or len(found) < len(best):
            best = found
    return best


def contact_frames(force, half_window: int = CONTACT_HALF_WINDOW, sigmas: float = CONTACT_SIGMAS) -> np.ndarray:
    """``(n,)`` bool: the frames where the wrist ``force`` ``(n, 3)`` (N) deviates from its free-motion
    level by more than ``sigmas`` times its noise (module docstring)."""
    from scipy.ndimage import median_filter

    f = np.asarray(force, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValidationError(f"force has shape {f.shape}", field="force", expected="a (n, 3) wrist force, N")
    if not np.all(np.isfinite(f)):
        raise ValidationError("the wrist force is not finite", field="force",
                              frame=int(np.flatnonzero(~np.isfinite(f).all(axis=1))[0]), expected="finite values, N")
    if f.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    d = f - median_filter(f, size=(2 * int(half_window) + 1, 1), mode="nearest")
    noise = max(1.4826 * float(np.median(np.abs(d))), CONTACT_NOISE_FLOOR)
    return np.linalg.norm(d, axis=1) > float(sigmas) * noise


def press_frames(force, min_frames: int = PRESS_MIN_FRAMES) -> np.ndarray:
    """``(n,)`` bool: the frames of the contact episodes (:func:`contact_frames`) longer than ``min_frames``."""
    c = contact_frames(force)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], c.astype(np.int8), [0]])))
    out = np.zeros_like(c)
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a > int(min_frames):
            out[a:b] = True
    return out
