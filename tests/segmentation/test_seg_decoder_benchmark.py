"""The decoder comparison runs the shipped network once and scores each decoder per task and group."""

import numpy as np

from tbbf_planner.segmentation.decoder_benchmark import COLUMNS, DECODERS, compare, draw, use_errors, write
from tbbf_planner.segmentation.metrics import boundary_errors


def test_boundary_errors():
    y = np.array([0] * 5 + [1] * 5 + [3] * 5)
    assert boundary_errors(y, y) == [0, 0]
    assert boundary_errors(y, np.array([0] * 7 + [1] * 8)) == [2, 15]  # TE->G missed: the length


def test_use_errors_split_merged_and_count():
    U, TL = 4, 5
    truth = np.array([TL] * 10 + [U] * 30 + [TL] * 10 + [U] * 30 + [TL] * 10)
    assert use_errors(truth, truth) == (0, 0, False)
    split = truth.copy()
    split[20:28] = TL  # the first Use split in two
    assert use_errors(truth, split) == (1, 0, True)
    merged = truth.copy()
    merged[40:50] = U  # the two Uses merged into one
    assert use_errors(truth, merged) == (0, 1, True)
    short = truth.copy()
    short[20:40] = TL  # a Use cut short keeps its count
    assert use_errors(truth, short) == (0, 0, False)


def test_compare_and_write(tmp_path):
    demos = draw(["paper_stamping", "cup_pouring"], ["sim"], 7000, 1)
    rows = compare(demos)
    groups = {(r["group"], r["decoder"]) for r in rows}
    assert {(g, d) for g in ("paper_stamping", "cup_pouring", "training", "novel", "all") for d in DECODERS} == groups
    for r in rows:
        assert 0 <= r["frame_acc"] <= 100 and abs(r["frame_acc"] - r["recall_w"]) < 1e-6
        if DECODERS[r["decoder"]].get("hand", True):
            assert r["hand_violations"] == 0 and r["hand_demos"] == 0
    md = write(rows, tmp_path, "# t").read_text()
    assert all(c in md for c in COLUMNS) and "| paper_stamping | 1 |" in md
    assert (tmp_path / "decoders.csv").read_text().startswith("group,decoder,frame_acc")
