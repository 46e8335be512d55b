"""Frame probabilities -> clean therblig segments.

Three documented steps, all deterministic:

1. **Viterbi decoding over the therblig grammar and the hand's state.** The labels maximise
   ``Σ_i log p_i(y_i) − Σ_{i : y_i ≠ y_{i−1}} (λ + γ · [y_{i−1} → y_i not in the grammar])`` — an HMM
   whose transitions keep the current therblig with log-odds ``λ = switch_cost`` (default 4 nats ≈
   the evidence of 2–4 confident frames) against a change, and charge ``γ = grammar_cost`` (default
   20 nats) more for a change the grammar does not know. The grammar is the set of transitions seen
   in the training labels (stored with the checkpoint; e.g. Grasp is followed by Transport Loaded or
   Use, never by Transport Empty); without one, every change is allowed. The cost is finite, so
   overwhelming evidence can still produce an unseen transition in a new task. A switch must be
   supported by evidence over several frames, so isolated flicker frames disappear.
   The decoder also carries a minimum duration per segment: an explicit-duration HMM, so the grammar
   cannot be dodged through one-frame segments. ``min_frames`` is one number (:data:`MIN_FRAMES`, 4
   frames = 0.4 s at 10 Hz, the shortest therblig the generator's annotator produces) or one per
   therblig; :func:`clean_labels` uses :data:`MIN_FRAMES_BY_THERBLIG` (three quarters of the shortest
   segment of each therblig in the training labels), so a 0.4-s Release or Grasp cannot be slipped in
   where the network has no evidence of one.

   With ``hand=True`` (the default of :func:`clean_labels`) the decoder's state is the pair
   (therblig, hand state), the hand empty or holding, and the rules of
   :mod:`tbbf_planner.segmentation.hand` are hard constraints: a Grasp only with an empty hand
   (holding after it), a Release only when holding (empty after it), Transport Loaded and Use only
   when holding, Transport Empty only when empty; Rest and Delay in either state. The hand is empty at
   the first frame (``initial_hand="empty"``, as in every generated demonstration; None lets the
   recording start in either state). It is still an exact Viterbi with the same costs and minimum
   durations; it only removes the label sequences no one-armed demonstration can have, such as a Grasp
   while the hand holds a tool (a press of the held tool that the network read as a Grasp): the best
   sequence the hand allows is taken instead. A sequence that obeys the rules always exists (Rest and
   Delay fit either state). With the hand the first and last segments keep their minimum too (absorbing
   a short first segment afterwards could start the recording in a hand state it forbids), unless the
   recording is shorter than any such sequence. ``hand=False`` is the grammar-only decoder, whose
   first and last segments may be shorter (a recording may cut them).
   With the wrist force (``force=``, the demonstration's ``(n, 3)`` force in the TCP frame) the
   emissions carry one more piece of evidence: on each frame of a press, a contact episode longer than
   4 frames where the force stands out from its free-motion level
   (:func:`~tbbf_planner.segmentation.hand.press_frames`: a running median, and a threshold of 5 times
   the demonstration's own force noise), every state but Use is charged ``contact_cost`` nats
   (:data:`CONTACT_COST`): a transport presses on nothing, and a Grasp or a Release touches only while
   the fingers close or open. The charge is finite, so the network's evidence over the neighbouring
   frames still counts.
2. **Minimum duration, cut ends.** Any segment still shorter than its minimum is absorbed into the
   neighbour whose class has the higher mean probability over it, provided the absorption does not
   add a hand-state violation (with ``hand=True``); a short segment no neighbour can absorb so stays.
3. **A transport goes somewhere** (``p_WE=``, the TCP's positions ``(n, 3)``). Transport Loaded is the
   therblig that carries the object from one place to another; where the object is worked on at one place
   (several presses, strokes or circles, a tilt then a dip into a container) the generator's script has one
   Use step (``presses``, ``cycles``, ``scoop_force``): two Uses are separate steps only when they act at
   different places (another target, or another offset on the same one). So a Transport Loaded between two
   Uses whose places, the median horizontal TCP position over each Use, lie less than
   :data:`PLACE_CHANGE_MIN` apart is no transport: the three segments are one Use
   (:func:`merge_in_place_uses`; the network reads a Use's own descent or lift, e.g. into and out of a
   sugar bowl, as a transport). The threshold: the nearest places of two consecutive Uses in the task
   library are 8 cm apart (the two areas of a scrubbed plate; 6.7 cm or more between the Uses' median
   hand positions over 40 fresh demonstrations, and 9.7 cm or more in every training task), while the
   hand wanders horizontally by at most 0.5 cm over a Use that stays at one place (a tilt, dip, press or
   flip); 2 cm is four times that wander and under a third of the nearest change of place.
   With the wrist force too, a Release followed (through Transport Empty, Delay or Rest only) by a Grasp
   at the same place (closer than :data:`PLACE_CHANGE_MIN`) with a press between them (or ending on the
   frame before the Release, where the press charge has drawn it into the Use before) is no regrasp
   (:func:`merge_in_place_regrasps`): objects lie apart on the table, so a Grasp where the hand has just
   released takes back the same object, a release and re-grasp in place that no task script has (between
   a Release and the next Grasp the hand moved 12 cm or more in 40 fresh demonstrations of each task that
   has one), and a press is a Use (:func:`~tbbf_planner.segmentation.hand.press_frames` flags no frame
   outside a true Use), which needs a held object. The span from the Release to the Grasp becomes Use: the hand held the object throughout,
   pressing it where it was (the network reads a scoop's press as Release and its lift as Transport Empty).
   The rules only merge, so where they do not apply the labels are the decoder's.

The decoding is deterministic (ties go to the lower state index, staying before switching).
"""

from __future__ import annotations

import numpy as np

from tbbf_planner.errors import ValidationError
from tbbf_planner.segmentation.hand import after, allowed_in, hand_violations, initial_states, press_frames
from tbbf_planner.therbligs import NUM_THERBLIGS, Segment, Therblig

__all__ = ["grammar_from_labels", "viterbi_smooth", "enforce_min_duration", "contact_weighted", "merge_in_place_uses",
           "merge_in_place_regrasps", "clean_labels", "labels_to_clean_segments"]

SWITCH_COST = 4.0
GRAMMAR_COST = 20.0
MIN_FRAMES = 4
#: Per-therblig minimum durations, frames at 10 Hz (R, TE, D, G, U, TL, RL): three quarters of the shortest
#: segment of each therblig between the first and the last of the 312 training demonstrations the shipped
#: checkpoint was trained on (generator version 6: TE 24, D 4, G 14, U 30, TL 13, RL 14 frames; Rest occurs
#: only at the ends), rounded down and no less than :data:`MIN_FRAMES`: room for a performer a quarter faster
#: than any training demonstration.
MIN_FRAMES_BY_THERBLIG = (4, 18, 4, 10, 22, 9, 10)
#: The decoder's default: the hand's state is part of it (module docstring).
HAND = True
INITIAL_HAND = "empty"
#: Nats charged to every state but Use on a frame of a press (module docstring).
CONTACT_COST = 8.0
#: Metres: two Uses joined by a Transport Loaded whose places lie closer than this are one Use (module
#: docstring).
PLACE_CHANGE_MIN = 0.02


def grammar_from_labels(label_seqs) -> np.ndarray:
    """``(7, 7)`` bool matrix of the transitions ``i -> j`` (i ≠ j) that occur in the label sequences."""
    allowed = np.zeros((NUM_THERBLIGS, NUM_THERBLIGS), dtype=bool)
    for lab in label_seqs:
        lab = np.asarray(lab)
        ch = np.flatnonzero(np.diff(lab))
        allowed[lab[ch], lab[ch + 1]] = True
    return allowed


def _state_space(cost: np.ndarray, hand: bool, initial_hand: str | None):
    """The decoder's states: ``(therblig of each state (S,), switch cost between states (S, S), whether a
    state may start the recording (S,))``. Without the hand a state is a therblig; with it, a
    (therblig, hand state) pair the hand allows, entered only from a state whose segment leaves that
    hand state."""
    k = cost.shape[0]
    if not hand:
        return np.arange(k), cost, np.ones(k, dtype=bool)
    states = [(c, h) for c in range(k) for h in (0, 1) if allowed_in(c, h)]
    first = initial_states(initial_hand)
    th = np.array([c for c, _ in states])
    scost = np.full((len(states), len(states)), np.inf)
    for a, (c, h) in enumerate(states):
        for b, (c2, h2) in enumerate(states):
            if c2 != c and h2 == after(c, h):
                scost[a, b] = cost[c, c2]
    return th, scost, np.array([h in first for _, h in states])


def viterbi_smooth(prob: np.ndarray, switch_cost: float = SWITCH_COST, allowed: np.ndarray | None = None,
                   grammar_cost: float = GRAMMAR_COST, min_frames: int = 1, *, hand: bool = False,
                   initial_hand: str | None = INITIAL_HAND) -> np.ndarray:
    """Most probable label path ``(n,)`` under the switching cost, the grammar, a minimum duration and
    (``hand=True``) the hand-state rules, the hand starting in ``initial_hand``.

    The minimum duration (``min_frames``: one number of frames, or one per therblig) is part of the
    decoder (an explicit-duration HMM: each state is a chain of sub-states that must be traversed before
    it can be left), so the decoder cannot satisfy the grammar by passing through one-frame segments.
    Without the hand the first and the last segment may be shorter (the recording may cut them); with it
    they keep their minimum too unless the recording is too short for that (module docstring).
    """
    logp = np.log(np.clip(np.asarray(prob, dtype=np.float64), 1e-9, 1.0))
    n, k = logp.shape
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    cost = np.full((k, k), float(switch_cost))
    if allowed is not None:
        cost += np.where(np.asarray(allowed, dtype=bool), 0.0, float(grammar_cost))
    np.fill_diagonal(cost, np.inf)  # re-entering the same therblig is not a switch
    th, scost, start = _state_space(cost, hand, initial_hand)
    dur = _durations(min_frames)[th]
    path = None if not hand else _decode(logp[:, th], -scost, start, dur, cut_ends=False)
    if path is None:  # grammar only, or a recording too short for whole end segments
        path = _decode(logp[:, th], -scost, start, dur, cut_ends=True)
    return th[path]


def _durations(min_frames) -> np.ndarray:
    """Minimum frames per therblig ``(7,)`` int from one number or one per therblig (each at least 1)."""
    d = np.asarray(min_frames)
    if d.ndim == 0:
        d = np.full(NUM_THERBLIGS, d)
    if d.shape != (NUM_THERBLIGS,) or not np.all(np.isfinite(d.astype(np.float64))):
        raise ValidationError(f"min_frames has shape {d.shape}", field="min_frames",
                              expected=f"a number of frames, or one per therblig ({NUM_THERBLIGS})")
    return np.maximum(np.rint(d).astype(np.int64), 1)


def _decode(logp: np.ndarray, neg: np.ndarray, start: np.ndarray, dur: np.ndarray, *,
            cut_ends: bool = True) -> np.ndarray | None:
    """Exact explicit-duration Viterbi: state path ``(n,)`` from log-emissions ``(n, S)``, log-transition
    weights ``neg (S, S)`` (−inf: forbidden; the diagonal is −inf), the states a path may start in ``(S,)``,
    and each state's minimum number of frames per segment ``dur (S,)``; with ``cut_ends`` not for the first
    and the last segment, which the recording may cut. None when no path is allowed.

    Each state is a chain of sub-states ``0..M-1`` (``M = max(dur)``); a segment of state c enters its chain
    at ``M - dur[c]`` and may only be left from ``M - 1``, where it can also stay."""
    n, k = logp.shape
    ar = np.arange(k)
    M = int(dur.max())
    first = M - dur  # the sub-state a segment of each state enters at
    short = first == M - 1  # one-frame minimum: entering competes with staying at the last sub-state
    # score[c, d]: best log-weight of a path ending in state c at sub-state d
    score = np.full((k, M), -np.inf)
    if cut_ends:  # the first segment may be cut: no minimum
        score[:, M - 1] = np.where(start, logp[0], -np.inf)
    else:
        score[ar, first] = np.where(start, logp[0], -np.inf)
    enter = np.empty((n, k), dtype=np.int64)  # best predecessor state when entering c at frame i
    came = np.empty((n, k), dtype=np.int8)  # at the last sub-state: 0 stayed, 1 advanced from M-2, 2 entered
    long_idx = np.flatnonzero(~short)
    long_first = first[long_idx]
    none = np.full(k, -np.inf)
    for i in range(1, n):
        last = score[:, M - 1]
        cand = last[:, None] + neg  # (from, to)
        arg = cand.argmax(0)
        entry = cand[arg, ar]
        new = np.empty_like(score)
        new[:, 0] = -np.inf
        if M > 1:
            new[:, 1:M - 1] = score[:, 0:M - 2]
            new[long_idx, long_first] = entry[long_idx]
            adv = score[:, M - 2]
        else:
            adv = none
        ent = np.where(short, entry, -np.inf)
        best = np.maximum(np.maximum(last, adv), ent)
        stay, advanced = last >= best, adv >= best
        came[i] = np.where(stay, 0, np.where(advanced, 1, 2))  # ties: stay, then advance
        new[:, M - 1] = best
        enter[i] = arg
        score = new
        score += logp[i][:, None]
    if not cut_ends:  # the last segment must be whole too
        score[:, :M - 1] = -np.inf
    if not np.isfinite(score.max()):
        return None
    c, d = (int(v) for v in np.unravel_index(int(np.argmax(score)), score.shape))  # the last segment may be cut
    path = np.empty(n, dtype=np.int64)
    path[-1] = c
    for i in range(n - 1, 0, -1):
        if d == M - 1:
            how = came[i, c]
            if how == 1:
                d = M - 2
            elif how == 2:
                c = int(enter[i, c])
        elif d == first[c]:
            c, d = int(enter[i, c]), M - 1
        else:
            d -= 1
        path[i - 1] = c
    return path


def enforce_min_duration(labels: np.ndarray, prob: np.ndarray, min_frames: int = MIN_FRAMES, *,
                         hand: bool = False, initial_hand: str | None = INITIAL_HAND) -> np.ndarray:
    """Absorb segments shorter than ``min_frames`` into their more probable neighbour; with ``hand`` only
    where that adds no hand-state violation (a short segment that cannot be absorbed stays)."""
    lab = np.asarray(labels, dtype=np.int64).copy()
    need = _durations(min_frames)
    if lab.size == 0 or need.max() <= 1:
        return lab
    n_bad = len(hand_violations(lab, initial_hand)) if hand else 0
    kept: set[int] = set()  # starts of short segments no neighbour may absorb
    while True:
        change = np.flatnonzero(np.diff(lab)) + 1
        starts = np.concatenate([[0], change])
        stops = np.concatenate([change, [lab.size]])
        if len(starts) == 1:
            return lab
        lengths = stops - starts
        short = np.flatnonzero((lengths < need[lab[starts]]) & ~np.isin(starts, list(kept)))
        if short.size == 0:
            return lab
        j = int(short[np.argmin(lengths[short])])
        s, e = starts[j], stops[j]
        cands = []
        if j > 0:
            cands.append(lab[s - 1])
        if j < len(starts) - 1:
            cands.append(lab[e])
        for c in sorted(cands, key=lambda c: -float(prob[s:e, c].mean())):  # stable: the left one on a tie
            trial = lab.copy()
            trial[s:e] = c
            if not hand or len(hand_violations(trial, initial_hand)) <= n_bad:
                lab = trial
                break
        else:
            kept.add(int(s))


def contact_weighted(prob: np.ndarray, force, contact_cost: float = CONTACT_COST) -> np.ndarray:
    """``prob`` ``(n, 7)`` with every state's probability but Use's scaled by ``exp(-contact_cost)`` on the
    frames where the wrist ``force`` ``(n, 3)`` shows a press (module docstring); rows are not renormalised
    (the decoder compares states within a frame)."""
    p = np.asarray(prob, dtype=np.float64)
    contact = press_frames(force)
    if contact.shape[0] != p.shape[0]:
        raise ValidationError(f"force has {contact.shape[0]} frames, the probabilities {p.shape[0]}", field="force",
                              expected="one wrist force per frame")
    out = p.copy()
    out[np.ix_(contact, [int(t) for t in Therblig if t is not Therblig.USE])] *= np.exp(-float(contact_cost))
    return out


def merge_in_place_uses(labels: np.ndarray, p_WE, min_move: float = PLACE_CHANGE_MIN) -> np.ndarray:
    """``labels`` ``(n,)`` with every Transport Loaded between two Uses whose places (median horizontal TCP
    position over each Use, from ``p_WE`` ``(n, 3)``) lie less than ``min_move`` m apart relabelled Use, left
    to right, a merged Use's place taken over its new extent (module docstring)."""
    lab = np.asarray(labels, dtype=np.int64).copy()
    p = _positions(p_WE, lab.shape[0])
    use, tl = int(Therblig.USE), int(Therblig.TRANSPORT_LOADED)
    k = 1
    while True:
        segs = labels_to_clean_segments(lab)
        if k >= len(segs) - 1:
            return lab
        a, b, c = segs[k - 1], segs[k], segs[k + 1]
        if int(a.therblig) == use and int(b.therblig) == tl and int(c.therblig) == use:
            place_a = np.median(p[a.start:a.stop, :2], axis=0)
            place_c = np.median(p[c.start:c.stop, :2], axis=0)
            if float(np.linalg.norm(place_a - place_c)) < float(min_move):
                lab[b.start:b.stop] = use
                continue  # the merged Use against the next segments, from the same index
        k += 1


def merge_in_place_regrasps(labels: np.ndarray, p_WE, force, min_move: float = PLACE_CHANGE_MIN) -> np.ndarray:
    """``labels`` ``(n,)`` with every Release followed (through Transport Empty, Delay or Rest) by a Grasp at
    the same place (median horizontal TCP positions, from ``p_WE`` ``(n, 3)``, closer than ``min_move`` m)
    with a press of the wrist ``force`` ``(n, 3)`` between them (or ending on the frame before the Release)
    relabelled Use, from the Release's first frame to the Grasp's last (module docstring)."""
    lab = np.asarray(labels, dtype=np.int64).copy()
    p = _positions(p_WE, lab.shape[0])
    press = press_frames(force)
    if press.shape[0] != lab.shape[0]:
        raise ValidationError(f"force has {press.shape[0]} frames, the labels {lab.shape[0]}", field="force",
                              expected="one wrist force per frame")
    between = {int(Therblig.TRANSPORT_EMPTY), int(Therblig.DELAY), int(Therblig.REST)}
    segs = labels_to_clean_segments(lab)
    for k, a in enumerate(segs):
        if a.therblig is not Therblig.RELEASE:
            continue
        j = k + 1
        while j < len(segs) and int(segs[j].therblig) in between:
            j += 1
        if j == len(segs) or segs[j].therblig is not Therblig.GRASP:
            continue
        b = segs[j]
        d = np.median(p[a.start:a.stop, :2], axis=0) - np.median(p[b.start:b.stop, :2], axis=0)
        # the press between them, or ending on the frame before the Release (the decoder's charge can have
        # taken it into the Use before)
        if float(np.linalg.norm(d)) < float(min_move) and press[max(a.start - 1, 0):b.stop].any():
            lab[a.start:b.stop] = int(Therblig.USE)
    return lab


def _positions(p_WE, n: int) -> np.ndarray:
    """``p_WE`` as a finite ``(n, 3)`` float array, or a ValidationError naming the field and frame."""
    p = np.asarray(p_WE, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] != n:
        raise ValidationError(f"p_WE has shape {p.shape} for {n} labels", field="p_WE",
                              expected="one TCP position (x, y, z) per frame")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise ValidationError("a TCP position is not finite", field="p_WE", frame=int(np.flatnonzero(bad)[0]),
                              expected="finite positions, m")
    return p


def clean_labels(prob: np.ndarray, allowed: np.ndarray | None = None, switch_cost: float = SWITCH_COST,
                 min_frames=MIN_FRAMES_BY_THERBLIG, *, hand: bool = HAND,
                 initial_hand: str | None = INITIAL_HAND, force=None,
                 contact_cost: float = CONTACT_COST, p_WE=None,
                 place_change_min: float = PLACE_CHANGE_MIN) -> np.ndarray:
    """Clean per-frame labels ``(n,)`` from frame probabilities ``(n, 7)`` (``allowed``: the grammar;
    ``hand``: decode with the hand's state, starting in ``initial_hand``; ``force``: the wrist force
    ``(n, 3)``, whose press frames charge every state but Use ``contact_cost`` nats; ``p_WE``: the TCP's
    positions ``(n, 3)``, with which a Transport Loaded between two Uses at one place (closer than
    ``place_change_min`` m) becomes part of the Use, and with the force too a Release and a Grasp at one
    place around a press; module docstring)."""
    if force is not None:
        prob = contact_weighted(prob, force, contact_cost)
    lab = viterbi_smooth(prob, switch_cost, allowed, min_frames=min_frames, hand=hand, initial_hand=initial_hand)
    lab = enforce_min_duration(lab, prob, min_frames, hand=hand, initial_hand=initial_hand)
    if p_WE is None:
        return lab
    if force is not None:
        lab = merge_in_place_regrasps(lab, p_WE, force, place_change_min)
    return merge_in_place_uses(lab, p_WE, place_change_min)


def labels_to_clean_segments(labels: np.ndarray) -> list[Segment]:
    """Segments of contiguous equal labels (half-open)."""
    lab = np.asarray(labels)
    change = np.flatnonzero(np.diff(lab)) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [lab.size]])
    return [Segment(Therblig(int(lab[s])), int(s), int(e)) for s, e in zip(starts, stops)]
