"""Decoder comparison on fresh demonstrations: one checkpoint, each decoding, every task.

    python -m tbbf_planner.segmentation.decoder_benchmark --seed 7000 --n 10 --out OUT

draws ``--n`` new demonstrations per task and scenario from the generator (``seed`` = ``--seed``,
``index`` 0..n-1; the image is not rendered, it does not change the states or the labels), runs the network
once per demonstration and decodes its frame probabilities with each decoder of :data:`DECODERS`:
``grammar`` (the grammar-constrained Viterbi without the hand, one minimum of 4 frames), ``+hand`` (with
the hand's state), ``+dur`` (with the minimum per therblig), ``grammar+hand+dur`` (both) and
``grammar+hand+dur+contact`` (also charging every state but Use on the frames where the wrist force
shows a press) and ``grammar+hand+dur+contact+place`` (also a Transport Loaded between two Uses at one
place made part of the Use, :func:`~tbbf_planner.segmentation.postprocess.merge_in_place_uses`: what
:func:`~tbbf_planner.segmentation.inference.segment` decodes with). Per task and decoder
it reports frame accuracy (= weighted recall, the paper's "recall"), the segmental edit score and F1@50,
the boundary error (frames, :func:`~tbbf_planner.segmentation.metrics.boundary_errors`: the mean over all
true boundaries, a missed one counting as the demonstration's length; the mean over the boundaries found;
the number missed) and the hand-state violations (:mod:`tbbf_planner.segmentation.hand`): the number of forbidden segments and of
demonstrations with at least one; and the Use steps (:func:`use_errors`): a true Use overlapped by two or
more predicted Uses (split), a predicted Use overlapping two or more true Uses (merged), and the
demonstrations whose number of predicted Uses differs from the truth's. Writes ``OUT/decoders.csv`` (one row per task × decoder, plus the
rows ``training``, ``novel`` and ``all``) and ``OUT/decoders.md``.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from tbbf_planner.segmentation.postprocess import MIN_FRAMES, MIN_FRAMES_BY_THERBLIG

logger = logging.getLogger(__name__)

#: name -> keyword arguments of :func:`~tbbf_planner.segmentation.postprocess.clean_labels`.
DECODERS: dict[str, dict] = {
    "grammar": {"hand": False, "min_frames": MIN_FRAMES},
    "grammar+hand": {"hand": True, "min_frames": MIN_FRAMES},
    "grammar+dur": {"hand": False, "min_frames": MIN_FRAMES_BY_THERBLIG},
    "grammar+hand+dur": {"hand": True, "min_frames": MIN_FRAMES_BY_THERBLIG},
    "grammar+hand+dur+contact": {"hand": True, "min_frames": MIN_FRAMES_BY_THERBLIG, "contact": True},
    "grammar+hand+dur+contact+place": {"hand": True, "min_frames": MIN_FRAMES_BY_THERBLIG, "contact": True,
                                       "place": True},
}
COLUMNS = ("frame_acc", "recall_w", "edit", "f1_50", "boundary_err", "boundary_err_found", "boundary_missed",
           "hand_violations", "hand_demos", "use_split", "use_merged", "use_count_wrong")


def draw(tasks, scenarios, seed: int, n: int) -> list[tuple[str, str, int, object]]:
    """``(task, scenario, index, demonstration)`` for ``n`` fresh demonstrations per task and scenario; a draw
    the generator cannot perform (:class:`~tbbf_planner.data.performer.GenerationError`) is logged and left
    out."""
    from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
    from tbbf_planner.data.performer import GenerationError
    from tbbf_planner.robot import PandaKinematics

    kin, cfg = PandaKinematics(), GeneratorConfig(render_image=False)
    out = []
    for t in tasks:
        for s in scenarios:
            for i in range(n):
                try:
                    out.append((t, s, i, generate_demonstration(t, s, seed, index=i, config=cfg, kin=kin)))
                except GenerationError as exc:
                    logger.warning("%s %s seed %d index %d left out: %s", t, s, seed, i, exc)
    return out


#: Frames of overlap for a predicted Use to count as covering a true one (:func:`use_errors`).
USE_OVERLAP = 4


def use_errors(truth, pred, overlap: int = USE_OVERLAP) -> tuple[int, int, bool]:
    """``(split, merged, count_wrong)`` of the Use steps of ``pred`` against ``truth`` (labels ``(n,)``): the
    true Uses that two or more predicted Uses overlap by ``overlap`` frames or more, the predicted Uses that
    overlap two or more true Uses so, and whether the numbers of Uses differ."""
    from tbbf_planner.segmentation.postprocess import labels_to_clean_segments
    from tbbf_planner.therbligs import Therblig

    def uses(lab):
        return [(s.start, s.stop) for s in labels_to_clean_segments(lab) if s.therblig is Therblig.USE]

    tu, pu = uses(truth), uses(pred)

    def over(a, b):
        return min(a[1], b[1]) - max(a[0], b[0]) >= overlap

    split = sum(sum(over(t, p) for p in pu) >= 2 for t in tu)
    merged = sum(sum(over(t, p) for t in tu) >= 2 for p in pu)
    return split, merged, len(tu) != len(pu)


def _scores(ys, probs, preds, tasks) -> dict[str, float]:
    from tbbf_planner.segmentation.hand import hand_violations
    from tbbf_planner.segmentation.metrics import boundary_errors, evaluate

    s = evaluate(ys, probs, preds, tasks)
    acc = 100 * float(np.mean(np.concatenate([a == b for a, b in zip(ys, preds)])))
    errs = [(e, e >= y.size) for y, p in zip(ys, preds) for e in boundary_errors(y, p)]
    found = [e for e, miss in errs if not miss]
    uses = np.array([use_errors(y, p) for y, p in zip(ys, preds)], dtype=np.int64).reshape(-1, 3)
    return {"frame_acc": acc, "recall_w": s.recall_w, "edit": s.edit, "f1_50": s.f1_50,
            "boundary_err": s.boundary_err, "boundary_err_found": float(np.mean(found)) if found else float("nan"),
            "boundary_missed": sum(miss for _, miss in errs), "hand_violations": s.hand_violations,
            "hand_demos": sum(bool(hand_violations(p)) for p in preds), "use_split": int(uses[:, 0].sum()),
            "use_merged": int(uses[:, 1].sum()), "use_count_wrong": int(uses[:, 2].sum()), "n_demos": len(ys)}


def compare(demos, model=None) -> list[dict]:
    """One row per (task or group, decoder) for ``demos`` from :func:`draw` (``model``: the default)."""
    from tbbf_planner.data.tasks import NOVEL_TASKS
    from tbbf_planner.demo import FORCE_E, P_WE
    from tbbf_planner.segmentation.data import item_from_demo
    from tbbf_planner.segmentation.inference import load_default_model
    from tbbf_planner.segmentation.postprocess import clean_labels

    model = model or load_default_model()
    items = [item_from_demo(d) for *_, d in demos]
    probs = model.predict_proba_batch([it.x for it in items])
    groups = {t: [j for j, (tt, *_) in enumerate(demos) if tt == t] for t in dict.fromkeys(t for t, *_ in demos)}
    groups["training"] = [j for j, (t, *_) in enumerate(demos) if t not in NOVEL_TASKS]
    groups["novel"] = [j for j, (t, *_) in enumerate(demos) if t in NOVEL_TASKS]
    groups["all"] = list(range(len(demos)))
    rows = []
    for name, kw in DECODERS.items():
        t0 = time.perf_counter()
        kw = dict(kw)
        contact, place = kw.pop("contact", False), kw.pop("place", False)
        preds = [clean_labels(p, model.grammar, **kw, force=d.states[:, FORCE_E] if contact else None,
                              p_WE=d.states[:, P_WE] if place else None)
                 for p, (*_, d) in zip(probs, demos)]
        ms = 1e3 * (time.perf_counter() - t0) / max(len(preds), 1)
        for g, idx in groups.items():
            if idx:
                sc = _scores([items[j].y for j in idx], [probs[j] for j in idx], [preds[j] for j in idx],
                             [items[j].task for j in idx])
                rows.append({"group": g, "decoder": name, **sc, "decode_ms": ms})
    return rows


def write(rows: list[dict], out: Path, header: str) -> Path:
    """``OUT/decoders.csv`` and ``OUT/decoders.md`` from :func:`compare`'s rows."""
    import csv
    import io

    from tbbf_planner.io import atomic_write_bytes

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(out / "decoders.csv", buf.getvalue().encode())
    names = list(DECODERS)
    lines = [header, "", "| task | demos | " + " | ".join(f"{c} ({'/'.join(names)})" for c in COLUMNS) + " |",
             "|---|---|" + "---|" * len(COLUMNS)]
    for g in dict.fromkeys(r["group"] for r in rows):
        rs = {r["decoder"]: r for r in rows if r["group"] == g}
        cells = [" / ".join(f"{rs[d][c]:.2f}" if isinstance(rs[d][c], float) else str(rs[d][c]) for d in names)
                 for c in COLUMNS]
        lines.append(f"| {g} | {rs[names[0]]['n_demos']} | " + " | ".join(cells) + " |")
    md = out / "decoders.md"
    atomic_write_bytes(md, ("\n".join(lines) + "\n").encode())
    return md


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, default=7000, help="generator seed of the fresh demonstrations")
    p.add_argument("--n", type=int, default=10, help="demonstrations per task and scenario")
    p.add_argument("--scenarios", default="sim,com")
    p.add_argument("--tasks", default=None, help="comma-separated (default: all eleven)")
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    import torch

    from tbbf_planner.data.tasks import TASKS
    from tbbf_planner.machine import describe_machine
    from tbbf_planner.segmentation.inference import DEFAULT_CHECKPOINT

    torch.set_num_threads(args.threads)
    tasks = args.tasks.split(",") if args.tasks else list(TASKS)
    scen = args.scenarios.split(",")
    t0 = time.perf_counter()
    demos = draw(tasks, scen, args.seed, args.n)
    logger.info("drew %d demonstrations in %.0f s", len(demos), time.perf_counter() - t0)
    rows = compare(demos)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    header = (f"# Decoders on fresh demonstrations\n\nCheckpoint {DEFAULT_CHECKPOINT.name}; generator seed {args.seed}, "
              f"indices 0..{args.n - 1}, scenarios {', '.join(scen)}, nominal masses. Each cell: "
              f"{' / '.join(DECODERS)}. frame_acc = recall_w (%, equal by definition); edit, f1_50 (%); boundary_err "
              f"(frames, mean, a missed boundary counts 600), boundary_err_found (frames, mean over the found ones), "
              f"boundary_missed (count); "
              f"hand_violations (forbidden segments); hand_demos (demonstrations with one or more); "
              f"use_split, use_merged (true Uses split by / predicted Uses merging two or more), use_count_wrong "
              f"(demonstrations with a wrong number of Uses).\n\n"
              f"Machine: {describe_machine(f'torch {torch.__version__}, {args.threads} thread')}.")
    md = write(rows, out, header)
    logger.info("wrote %s", md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
