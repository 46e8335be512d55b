"""Training of the behaviour-cloning policies (:mod:`tbbf_planner.baselines.bc`), on CPU, seeded.

``python -m tbbf_planner.baselines.bc_train --tasks T --demos K -o models/baselines/`` trains the
single-task policy ``bc_stK_T.pt`` for each task of ``--tasks`` (``novel``: the five novel tasks);
``--mt`` trains one multi-task policy ``bc_mtK.pt`` on K demonstrations of each task instead.

Data: demonstrations from the project's generator
(:func:`tbbf_planner.data.generator.generate_demonstration`) with generator seed :data:`TRAIN_SEED` and
indices ``1..K`` (scenario ``sim`` unless ``--scenario``), with their rendered scene images (RGB-D). The
evaluation draws every trial's demonstration at index 0 (:mod:`tbbf_planner.evaluation.harness`), so no
training demonstration is an evaluation one, whatever the trial seeds. Each demonstration's policy inputs
are cached in ``--data`` (default ``/work/data/s14/bc``) as ``TASK/SCENARIO_SEED_INDEX.npz``.

Samples: every frame f < n - 1 of every demonstration; input the demonstration's image, its joints
``q[f]`` plus Gaussian noise of :data:`STATE_NOISE` rad (so the policy learns to steer back to the
demonstrated path from a state a little off it), the gripper at f (flipped with probability
:data:`GRIPPER_FLIP`, so that the policy cannot just copy it and must read when to close from the image,
the joints and the phase) and the phase; target ``q[f + 1]`` (normalised) and the gripper at f + 1. Loss:
mean squared error of the normalised target plus :data:`GRIPPER_WEIGHT` x the gripper's binary cross
entropy. Adam (lr 1e-3), ``--steps`` mini-batches of :data:`BATCH_DEMOS` demonstrations x
:data:`BATCH_FRAMES` frames; the image's brightness is jittered by +-20 % per sample (lighting). One torch
thread; the same data and seed give the same weights.

Beside each checkpoint ``NAME.json`` records the data (tasks, seeds, indices, scenario), the command, the
loss (first and last 100 steps), the training time and the machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tbbf_planner.baselines.bc import VARIANTS, gripper_labels, image_features, make_policy, policy_state
from tbbf_planner.errors import ValidationError

__all__ = ["TRAIN_SEED", "DATA_DIR", "demo_arrays", "load_demos", "train_policy", "save_policy", "main"]

log = logging.getLogger(__name__)

#: the generator seed of every training demonstration (indices 1..K; the evaluation uses index 0)
TRAIN_SEED = 2200
DATA_DIR = Path("/work/data/s14/bc")
#: rad, the noise on the joint input during training
STATE_NOISE = 0.1
#: the share of samples whose gripper input is flipped
GRIPPER_FLIP = 0.2
GRIPPER_WEIGHT = 1.0
#: a mini-batch: frames of a few demonstrations (the convolutions run once per image and dominate the cost)
BATCH_DEMOS, BATCH_FRAMES = 4, 64
DEFAULT_STEPS = 2000


def demo_arrays(demo) -> dict[str, np.ndarray]:
    """A demonstration's policy data: ``image (4, H, W)`` float32, ``q (n, 7)``, ``closed (n,)`` bool."""
    if demo.image is None:
        raise ValidationError("the demonstration has no scene image", file=demo.source, field="image",
                              expected="a generated demonstration with its rendered image")
    return {"image": image_features(demo.image, demo.depth), "q": np.asarray(demo.q, float),
            "closed": gripper_labels(demo)}


def load_demos(task: str, k: int, *, scenario: str = "sim", seed: int = TRAIN_SEED,
               data_dir: str | Path | None = DATA_DIR, kin=None) -> list[dict[str, np.ndarray]]:
    """The policy data of the first ``k`` demonstrations of ``task`` at indices 1, 2, ... that the generator
    makes (an index it rejects, no feasible layout in its tries, is skipped), each with its ``index``;
    generated, or read from ``data_dir``'s cache (None: no cache)."""
    from tbbf_planner.data.generator import GenerationError, generate_demonstration

    out, index = [], 0
    while len(out) < int(k):
        index += 1
        if index > 3 * int(k) + 10:
            raise GenerationError(f"only {len(out)} of {k} demonstrations in {index - 1} indices", field=f"task {task}")
        f = None if data_dir is None else Path(data_dir) / task / f"{scenario}_{seed}_{index:04d}.npz"
        if f is not None and f.with_suffix(".failed").is_file():
            continue
        if f is not None and f.is_file():
            with np.load(f) as z:
                out.append({**{n: z[n] for n in ("image", "q", "closed")}, "index": index})
            continue
        try:
            arr = demo_arrays(generate_demonstration(task, scenario, seed, index=index, kin=kin))
        except GenerationError as exc:
            log.info("%s index %d: no demonstration (%s)", task, index, exc)
            if f is not None:
                f.parent.mkdir(parents=True, exist_ok=True)
                f.with_suffix(".failed").write_text(str(exc) + "\n")
            continue
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(f, **arr)
        out.append({**arr, "index": index})
    return out


def train_policy(demos: Sequence[dict[str, np.ndarray]], *, steps: int = DEFAULT_STEPS, seed: int = 0,
                 lr: float = 1e-3, state_noise: float | None = None, log_every: int = 0):
    """Train a new policy on ``demos`` (:func:`demo_arrays`): ``(net, q_mean, q_std, losses)`` with the
    loss of every step; ``state_noise`` (rad, default :data:`STATE_NOISE`) on the joint input. Deterministic
    for the same data and seed (one torch thread)."""
    import torch

    if not demos:
        raise ValidationError("no demonstrations", field="demos", expected=">= 1")
    sigma = STATE_NOISE if state_noise is None else float(state_noise)
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    images = torch.from_numpy(np.stack([d["image"] for d in demos]).astype(np.float32))
    Q = [np.asarray(d["q"], np.float32) for d in demos]
    G = [np.asarray(d["closed"], bool) for d in demos]
    allq = np.concatenate(Q)
    q_mean, q_std = allq.mean(0), np.maximum(allq.std(0), 0.05).astype(np.float32)
    net = make_policy()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    bce = torch.nn.BCEWithLogitsLoss()
    losses = []
    for step in range(int(steps)):
        di = rng.integers(0, len(demos), BATCH_DEMOS)
        rows_img, states, targets, grip = [], [], [], []
        for d in di:
            n = Q[d].shape[0]
            f = rng.integers(0, n - 1, BATCH_FRAMES)
            q_in = Q[d][f] + rng.normal(0.0, sigma, (BATCH_FRAMES, 7)).astype(np.float32)
            g_in = G[d][f] ^ (rng.random(BATCH_FRAMES) < GRIPPER_FLIP)
            states.append(policy_state(q_in, g_in, f / (n - 1), q_mean, q_std))
            targets.append((Q[d][f + 1] - q_mean) / q_std)
            grip.append(G[d][f + 1])
            rows_img.append(np.full(BATCH_FRAMES, d))
        gain = torch.from_numpy(rng.uniform(0.8, 1.2, (BATCH_DEMOS, 1, 1, 1)).astype(np.float32))
        img = images[torch.from_numpy(di)].clone()
        img[:, :3] = (img[:, :3] * gain).clamp(0.0, 1.0)
        keys = net.encode(img).repeat_interleave(BATCH_FRAMES, dim=0)  # one encoding per image
        out = net.head(keys, torch.from_numpy(np.concatenate(states)))
        loss = torch.mean((out[:, :7] - torch.from_numpy(np.concatenate(targets).astype(np.float32))) ** 2) + \
            GRIPPER_WEIGHT * bce(out[:, 7], torch.from_numpy(np.concatenate(grip).astype(np.float32)))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        if log_every and (step + 1) % log_every == 0:
            log.info("step %d: loss %.4f (mean of the last %d)", step + 1, np.mean(losses[-log_every:]), log_every)
    net.eval()
    return net, q_mean, q_std, np.asarray(losses)


def save_policy(file: str | Path, net, q_mean: np.ndarray, q_std: np.ndarray, meta: dict) -> Path:
    """Write the checkpoint ``file`` and its record ``file.json``."""
    import torch

    file = Path(file)
    file.parent.mkdir(parents=True, exist_ok=True)
    meta = {"n_keypoints": 32, "hidden": 256, **meta}
    torch.save({"state_dict": net.state_dict(), "q_mean": torch.from_numpy(np.asarray(q_mean, np.float32)),
                "q_std": torch.from_numpy(np.asarray(q_std, np.float32)), "meta": meta}, file)
    file.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
    return file


def _machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads 1, CPU"


def _train_one(name: str, tasks: Sequence[str], k: int, args, command: str) -> Path:
    t0 = time.perf_counter()
    demos = [{**d, "task": t} for t in tasks for d in load_demos(t, k, scenario=args.scenario, seed=args.seed,
                                                                  data_dir=args.data)]
    t_data = time.perf_counter() - t0
    t1, c1 = time.perf_counter(), time.process_time()
    net, q_mean, q_std, losses = train_policy(demos, steps=args.steps, seed=args.train_seed, log_every=200)
    meta = {"name": name, "tasks": list(tasks), "demos_per_task": int(k), "scenario": args.scenario,
            "generator_seed": int(args.seed),
            "indices": {t: [int(d["index"]) for d in demos if d["task"] == t] for t in tasks},
            "train_seed": int(args.train_seed),
            "steps": int(args.steps), "batch": [BATCH_DEMOS, BATCH_FRAMES], "state_noise_rad": STATE_NOISE,
            "loss_first100": float(losses[:100].mean()), "loss_last100": float(losses[-100:].mean()),
            "train_wall_s": time.perf_counter() - t1, "train_cpu_s": time.process_time() - c1,
            "data_s": t_data, "machine": _machine(), "command": command}
    f = save_policy(Path(args.out) / f"{name}.pt", net, q_mean, q_std, meta)
    log.info("%s: loss %.4f -> %.4f in %.0f s", f, meta["loss_first100"], meta["loss_last100"], meta["train_wall_s"])
    return f


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (module docstring)."""
    from tbbf_planner.data.tasks import NOVEL_TASKS, TASKS

    ap = argparse.ArgumentParser(prog="python -m tbbf_planner.baselines.bc_train", description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", required=True, help="comma-separated task names, or 'novel'")
    ap.add_argument("--demos", type=int, required=True, help="demonstrations per task (1, 100 for the methods)")
    ap.add_argument("--mt", action="store_true", help="one multi-task policy over the tasks")
    ap.add_argument("-o", "--out", required=True, help="checkpoint folder (models/baselines/)")
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    ap.add_argument("--seed", type=int, default=TRAIN_SEED, help="generator seed of the demonstrations")
    ap.add_argument("--train-seed", type=int, default=0)
    ap.add_argument("--scenario", default="sim", choices=("sim", "com"))
    ap.add_argument("--data", default=str(DATA_DIR), help="cache of the demonstrations' policy data")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    tasks = list(NOVEL_TASKS) if args.tasks == "novel" else [t.strip() for t in args.tasks.split(",") if t.strip()]
    bad = [t for t in tasks if t not in TASKS]
    if bad or not tasks or args.demos < 1 or args.steps < 1:
        print(f"error: tasks {bad or tasks}, demos {args.demos}, steps {args.steps}: expected known task "
              f"names, --demos >= 1, --steps >= 1", file=sys.stderr)
        return 2
    known = {k for _, k in VARIANTS.values()}
    if args.demos not in known:
        log.warning("no method uses %d demonstrations per task (methods: %s)", args.demos, sorted(known))
    command = "python -m tbbf_planner.baselines.bc_train " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.mt:
        _train_one(f"bc_mt{args.demos}", tasks, args.demos, args, command)
    else:
        for t in tasks:
            _train_one(f"bc_st{args.demos}_{t}", [t], args.demos, args, command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
