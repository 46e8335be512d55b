"""The methods of the success table, in the same harness: the planner and the paper's baselines.

Each method plans a joint path for a transfer problem; the same downstream stages (retiming, the 1 kHz
limit check, the simulation in the new scene with the task's criteria) then judge every method alike
(:func:`run_method`). Light: the methods' modules load when used.

* ``tbbf`` — the planner (:func:`tbbf_planner.pipeline.run_problem`).
* ``bert`` — the planner on the segments of a BERT-shaped Transformer encoder instead of MGSF (the
  paper's "LLM (BERT) + TBBF" row): the checkpoint :data:`BERT_CHECKPOINT`, an encoder of BERT's shape
  trained here on the MGSF's training data (no pretrained BERT), its segments bound to objects by the
  same rule (:func:`tbbf_planner.baselines.run.bert_segmenter`).
* ``paper`` — the paper's trajectory generalisation by object transforms, then IK
  (:mod:`tbbf_planner.baselines.paper`).
* ``sm`` — a generic pick / use / place state machine with fixed Use primitives
  (:mod:`tbbf_planner.baselines.sm`).
* ``dmp`` — Cartesian DMPs per segment aimed at the retargeted end poses, then IK
  (:mod:`tbbf_planner.baselines.dmp`; needs movement_primitives).
* ``bc_st1``, ``bc_st100``, ``bc_mt1``, ``bc_mt100`` — behaviour cloning: a shallow CNN policy on the new
  scene's image and the robot state, trained on 1 / 100 demonstrations of the task (ST) or of each novel
  task (MT), rolled out closed loop (:mod:`tbbf_planner.baselines.bc`; checkpoints in ``models/baselines/``).
"""

from __future__ import annotations

from pathlib import Path

from tbbf_planner._lazy import lazy_exports

#: the behaviour-cloning policies (:data:`tbbf_planner.baselines.bc.VARIANTS`)
POLICIES: tuple[str, ...] = ("bc_st1", "bc_st100", "bc_mt1", "bc_mt100")
#: the methods :func:`run_method` runs, in table order
METHODS: tuple[str, ...] = ("tbbf", "bert", "paper", "sm", "dmp", *POLICIES)
#: one line per method
DESCRIPTIONS: dict[str, str] = {
    "tbbf": "TBBF planner: per-therblig constraints, trajectory optimisation (ours)",
    "bert": "TBBF planner on a BERT-shaped Transformer segmenter trained here (LLM (BERT) + TBBF)",
    "paper": "the paper's planner: demonstrated segments mapped by the object transforms, then IK",
    "sm": "state machine (SM + ST): pick, a fixed Use primitive per task, place back; IK through waypoints",
    "dmp": "DMP transfer: a Cartesian DMP per segment aimed at the retargeted end pose, then IK",
    "bc_st1": "behaviour cloning (BC + ST), CNN policy on image and state, 1 demonstration of the task",
    "bc_st100": "behaviour cloning (BC + ST), CNN policy on image and state, 100 demonstrations of the task",
    "bc_mt1": "behaviour cloning (BC + MT), CNN policy on image and state, 1 demonstration of each novel task",
    "bc_mt100": "behaviour cloning (BC + MT), CNN policy on image and state, 100 demonstrations of each novel task",
}
#: the methods that plan with their own planner from the (perceived) object poses; ``bert`` is this planner on
#: other segments, the :data:`POLICIES` plan from the image (both run by :func:`run_method` all the same)
BASELINES: tuple[str, ...] = tuple(m for m in METHODS if m not in ("tbbf", "bert", *POLICIES))
#: the ``bert`` method's segmenter: a Transformer encoder (``TransformerSeg``, model ``Transformer``) trained
#: here on the shipped MGSF's data (``models/segmentation/README.md``)
BERT_CHECKPOINT = Path(__file__).resolve().parents[2] / "models" / "segmentation" / "transformer_bert_like.pt"

_EXPORTS = {"run_method": "run", "plan_baseline": "run", "bert_segmenter": "run", "BaselineOutcome": "common"}

__all__ = sorted(["METHODS", "DESCRIPTIONS", "BASELINES", "POLICIES", "BERT_CHECKPOINT", *_EXPORTS])

__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS)
