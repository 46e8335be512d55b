"""A corpus of bad inputs and faults run through the ``tbbf`` command line, one subprocess per case.

Each case writes its inputs into its own temporary folder, runs ``python -m tbbf_planner ARGS`` (or, for
library calls, ``python -c CODE``) there and checks three things:

* no traceback on the console (stdout or stderr);
* the exit status documented in ``tbbf --help`` (2 for bad input unless the case says otherwise);
* the message names what is wrong: every string of the case's ``mentions`` appears in stderr
  (case-insensitive) — the file, the field or argument, and what was expected.

Categories: problem files (syntax, types, ranges, unknown keys, physical sense), demonstrations (.npz
and CSV: shapes, values, time, labels, rates), segmentation checkpoints, CLI arguments of every verb,
output folders (missing, a file, read-only, reused), stage inputs that report failure, and library calls
with wrong types.

    python tools/bad_input_corpus.py                 # the whole corpus; table on stdout
    python tools/bad_input_corpus.py --out out/bad_input_corpus.md --fast --jobs 2

The fast subset (``--fast``: cases that need no solved plan and no trained-model file of their own) is
what ``tests/test_bad_input_corpus.py`` runs. The whole corpus first solves one small problem (the
coarse paper-stamping problem) to have real joint paths and trajectories to corrupt.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
GOOD_DEMO_SPEC = "{task: paper_stamping, scenario: sim, seed: 0, index: 0, duration: 60.0}"


@dataclass
class Case:
    """One bad input: ``build(folder, fixtures)`` writes its files into ``folder`` and returns the
    ``tbbf`` arguments (a list) or Python code to run (a str)."""

    category: str
    name: str
    build: Callable[[Path, Fixtures], list[str] | str]
    mentions: tuple[str, ...] = ()
    rc: tuple[int, ...] = (2,)
    fast: bool = True
    #: what must hold of the folder afterwards (the reused-output cases): a failed check's message, or ""
    after: Callable[[Path], str] | None = None
    #: s: send Ctrl-C (SIGINT) this long after the run's ``out/manifest.json`` says "running"
    interrupt_after: float | None = None


@dataclass
class Result:
    case: Case
    rc: int
    ok: bool
    why: str
    stderr: str = ""


@dataclass
class Fixtures:
    """Valid inputs the cases corrupt, made once in ``root``."""

    root: Path
    full: bool
    demo_npz: Path = field(init=False)
    demo_csv: Path = field(init=False)
    joint_path: Path | None = None
    trajectory: Path | None = None

    def make(self) -> None:
        code = textwrap.dedent(f"""
            from tbbf_planner.data.generator import GeneratorConfig, generate_demonstration
            d = generate_demonstration("paper_stamping", "sim", 0, index=0, config=GeneratorConfig(render_image=False))
            d.save(r"{self.root / 'demo.npz'}", overwrite=True)
            d.to_csv(r"{self.root / 'demo.csv'}", overwrite=True)
        """)
        _python(code, self.root)
        self.demo_npz, self.demo_csv = self.root / "demo.npz", self.root / "demo.csv"
        if self.full:
            out = self.root / "solved"
            _tbbf(["solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o", str(out), "--no-sim",
                   "--no-plots", "-q"], self.root, timeout=900)
            if (out / "trajectory.npz").is_file():
                self.joint_path, self.trajectory = out / "joint_path.npz", out / "trajectory.npz"


def _env() -> dict[str, str]:
    env = dict(os.environ, MPLBACKEND="Agg", YOLO_OFFLINE="1", PYTHONPATH=str(ROOT), COLUMNS="200")
    env.pop("PYTHONWARNINGS", None)
    return env


def _python(code: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=_env(), capture_output=True, text=True,
                          timeout=timeout)


def _tbbf(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tbbf_planner", *argv], cwd=cwd, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


def _interrupted(argv: list[str], folder: Path, delay: float, timeout: float) -> subprocess.CompletedProcess:
    """Run ``tbbf ARGV`` and send it SIGINT ``delay`` s after ``folder/out/manifest.json`` says running."""
    import signal
    import time

    # SIGINT's default action restored in the child: a program started in the background of a
    # non-interactive shell inherits SIGINT ignored, and Python then never raises KeyboardInterrupt
    proc = subprocess.Popen([sys.executable, "-m", "tbbf_planner", *argv], cwd=folder, env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    manifest, t0 = folder / "out" / "manifest.json", time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        try:
            if json.loads(manifest.read_text()).get("status") == "running":
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.2)
    time.sleep(delay)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_case(case: Case, fx: Fixtures, timeout: float = 600) -> Result:
    """Build and run one case in its own folder under ``fx.root``; check it."""
    folder = Path(tempfile.mkdtemp(prefix="".join(ch if ch.isalnum() else "_" for ch in case.name[:40]) + "_", dir=fx.root))
    try:
        what = case.build(folder, fx)
    except _Skip as exc:
        return Result(case, -1, False, f"not run: {exc}")
    except Exception as exc:  # noqa: BLE001 - a broken case is a failed case, not the end of the corpus
        return Result(case, -1, False, f"the case could not be built: {type(exc).__name__}: {exc}")
    try:
        if case.interrupt_after is not None:
            p = _interrupted(what, folder, case.interrupt_after, timeout)
        else:
            p = _python(what, folder, timeout) if isinstance(what, str) else _tbbf(what, folder, timeout)
    except subprocess.TimeoutExpired:
        return Result(case, -1, False, f"ran past {timeout:.0f} s")
    err = p.stderr
    problems = []
    if "Traceback (most recent call last)" in err + p.stdout:
        problems.append("a traceback on the console")
    if p.returncode not in case.rc:
        problems.append(f"exit {p.returncode}, expected {'/'.join(map(str, case.rc))}")
    low = err.lower()
    missing = [m for m in case.mentions if m.lower() not in low]
    if missing:
        problems.append("the message does not name " + ", ".join(repr(m) for m in missing))
    if case.after is not None:
        bad = case.after(folder)
        if bad:
            problems.append(bad)
    last = err.strip().splitlines()[-1] if err.strip() else ""
    return Result(case, p.returncode, not problems, "; ".join(problems), last[:300])


class _Skip(Exception):
    """A case whose fixture could not be made (e.g. the solve of the whole corpus failed)."""


# ------------------------------------------------------------------------------------- builders
def _problem(text: str, *extra: str) -> Callable[[Path, Fixtures], list[str]]:
    """A problem file with ``text`` (``{demo}`` -> a good demo spec), solved without simulation."""
    def build(d: Path, fx: Fixtures) -> list[str]:
        f = d / "p.yaml"
        f.write_text(text.replace("{demo}", GOOD_DEMO_SPEC))
        return ["solve", str(f), "-o", str(d / "out"), "--no-sim", "--no-plots", *extra]
    return build


def _raw_problem(data: bytes) -> Callable[[Path, Fixtures], list[str]]:
    def build(d: Path, fx: Fixtures) -> list[str]:
        f = d / "p.yaml"
        f.write_bytes(data)
        return ["solve", str(f), "-o", str(d / "out"), "--no-sim", "--no-plots"]
    return build


def _npz(mutate: str, verb: str = "inspect") -> Callable[[Path, Fixtures], str | list[str]]:
    """The good demonstration .npz with ``mutate`` applied to its arrays (``a``: dict name -> array) in
    Python, then ``tbbf inspect`` (or ``segment predict``) on it."""
    def build(d: Path, fx: Fixtures) -> list[str]:
        code = textwrap.dedent(f"""
            import json, numpy as np
            with np.load(r"{fx.demo_npz}", allow_pickle=False) as z:
                a = {{k: z[k] for k in z.files}}
        """) + textwrap.dedent(mutate) + f"\nnp.savez(r'{d / 'bad.npz'}', **a)\n"
        p = _python(code, d)
        if p.returncode != 0:
            raise _Skip(p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "mutation failed")
        f = str(d / "bad.npz")
        return ["inspect", f] if verb == "inspect" else ["segment", "predict", f, "-o", str(d / "s.json")]
    return build


def _csv(mutate: Callable[[list[str]], list[str]] | bytes) -> Callable[[Path, Fixtures], list[str]]:
    """The good demonstration's CSV with its lines changed by ``mutate`` (or replaced by bytes)."""
    def build(d: Path, fx: Fixtures) -> list[str]:
        f = d / "bad.csv"
        if isinstance(mutate, bytes):
            f.write_bytes(mutate)
        else:
            f.write_text("\n".join(mutate(fx.demo_csv.read_text().splitlines())) + "\n")
        return ["inspect", str(f)]
    return build


def _csv_cell(row: int, col: str, value: str) -> Callable[[list[str]], list[str]]:
    def m(lines: list[str]) -> list[str]:
        head = lines[0].split(",")
        k = head.index(col)
        cells = lines[row].split(",")
        cells[k] = value
        lines[row] = ",".join(cells)
        return lines
    return m


def _csv_time(fn: str) -> Callable[[list[str]], list[str]]:
    """Rewrite the ``t`` column: ``fn`` a Python expression of ``i`` (row index) and ``t`` (value)."""
    def m(lines: list[str]) -> list[str]:
        head = lines[0].split(",")
        k = head.index("t")
        out = [lines[0]]
        for i, line in enumerate(lines[1:]):
            cells = line.split(",")
            cells[k] = repr(float(eval(fn, {"i": i, "t": float(cells[k])})))  # noqa: S307 - the corpus' own text
            out.append(",".join(cells))
        return out
    return m


def _checkpoint(mutate: str) -> Callable[[Path, Fixtures], list[str]]:
    """The shipped checkpoint with ``mutate`` applied to it (``ck``: the loaded dict) in Python, then
    ``tbbf segment predict`` with it."""
    def build(d: Path, fx: Fixtures) -> list[str]:
        src = ROOT / "models" / "segmentation" / "mgsf_default.pt"
        code = textwrap.dedent(f"""
            import torch
            ck = torch.load(r"{src}", map_location="cpu", weights_only=True)
        """) + textwrap.dedent(mutate) + f"\ntorch.save(ck, r'{d / 'bad.pt'}')\n"
        p = _python(code, d)
        if p.returncode != 0:
            raise _Skip(p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "mutation failed")
        return ["segment", "predict", str(fx.demo_npz), "-o", str(d / "s.json"), "--model", str(d / "bad.pt")]
    return build


def _args(*argv: str) -> Callable[[Path, Fixtures], list[str]]:
    def build(d: Path, fx: Fixtures) -> list[str]:
        return [a.replace("{demo}", str(fx.demo_npz)).replace("{dir}", str(d)) for a in argv]
    return build


def _needs_plan(kind: str, mutate: str = "", then: tuple[str, ...] = ()) -> Callable[[Path, Fixtures], list[str]]:
    """The whole corpus' solved joint path or trajectory (``kind``), its arrays/meta changed by ``mutate``
    (Python; ``art`` the loaded artefact, rebound to the changed one), then ``then`` ({f}: the file)."""
    def build(d: Path, fx: Fixtures) -> list[str]:
        src = fx.joint_path if kind == "joint_path" else fx.trajectory
        if src is None:
            raise _Skip("the corpus' small problem did not solve")
        cls = "JointPath" if kind == "joint_path" else "TimedTrajectory"
        f = d / f"{kind}.npz"
        code = textwrap.dedent(f"""
            import dataclasses, numpy as np
            from tbbf_planner.trajectory import {cls}
            art = {cls}.load(r"{src}")
        """) + textwrap.dedent(mutate) + f"\nart.save(r'{f}', overwrite=True)\n"
        p = _python(code, d)
        if p.returncode != 0:
            raise _Skip(p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "mutation failed")
        return [a.replace("{f}", str(f)).replace("{dir}", str(d)) for a in then]
    return build


def _raw_trajectory(mutate: str, then: tuple[str, ...]) -> Callable[[Path, Fixtures], list[str]]:
    """The solved trajectory's .npz arrays (``a``) changed by ``mutate`` and written with numpy, past the
    library's own checks on saving; then ``then`` ({f}: the file)."""
    def build(d: Path, fx: Fixtures) -> list[str]:
        if fx.trajectory is None:
            raise _Skip("the corpus' small problem did not solve")
        f = d / "trajectory.npz"
        code = textwrap.dedent(f"""
            import numpy as np
            with np.load(r"{fx.trajectory}", allow_pickle=False) as z:
                a = {{k: z[k] for k in z.files}}
        """) + textwrap.dedent(mutate) + f"\nnp.savez(r'{f}', **a)\n"
        p = _python(code, d)
        if p.returncode != 0:
            raise _Skip(p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "mutation failed")
        return [a.replace("{f}", str(f)).replace("{dir}", str(d)) for a in then]
    return build


def _after_reuse(folder: Path) -> str:
    """A failed run into a used folder: no earlier verdict of success left beside it."""
    out = folder / "out"
    s = out / "summary.json"
    if s.is_file() and json.loads(s.read_text()).get("success"):
        return "an earlier summary.json saying success is left in the reused folder"
    m = out / "manifest.json"
    if not m.is_file():
        return "no manifest.json in the reused folder"
    if json.loads(m.read_text()).get("status") == "success":
        return "manifest.json says success after a failed run"
    return ""


def _reuse(d: Path, fx: Fixtures) -> list[str]:
    """A folder holding an earlier run's successful summary, then a run with a bad problem into it."""
    out = d / "out"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"success": True, "verdict": "success"}))
    (out / "manifest.json").write_text(json.dumps({"format": "tbbf-run", "version": 1, "status": "success"}))
    f = d / "p.yaml"
    f.write_text(f"demo:\n  generate: {GOOD_DEMO_SPEC}\nnew_poses:\n  stamp: [0.6, 0.2, abc]\n")
    return ["solve", str(f), "-o", str(out), "--no-sim", "--no-plots"]


def _after_interrupt(folder: Path) -> str:
    """An interrupted run: its manifest says so, and no verdict of success is left."""
    m = folder / "out" / "manifest.json"
    status = json.loads(m.read_text()).get("status") if m.is_file() else None
    if status != "interrupted":
        return f"manifest.json says {status!r}, not 'interrupted'"
    s = folder / "out" / "summary.json"
    if s.is_file() and json.loads(s.read_text()).get("success"):
        return "summary.json says success after an interrupt"
    return ""


def _solve_coarse(d: Path, fx: Fixtures) -> list[str]:
    return ["solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o", str(d / "out"), "--no-plots"]


def _busy_folder(d: Path, fx: Fixtures) -> list[str]:
    """A folder another (live) run holds: a process in a RunFolder for 60 s (or until the case's run ends)."""
    import time

    out, ready = d / "out", d / "holder_ready"
    code = textwrap.dedent(f"""
        import time
        from pathlib import Path
        from tbbf_planner.run_folder import RunFolder
        with RunFolder(r"{out}", command="solve"):
            Path(r"{ready}").write_text("1")
            t0 = time.monotonic()
            while time.monotonic() - t0 < 60 and not Path(r"{d / 'release'}").exists():
                time.sleep(0.2)
    """)
    subprocess.Popen([sys.executable, "-c", code], cwd=d, env=_env(), stdout=subprocess.DEVNULL,
                     stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    while not ready.exists():
        if time.monotonic() - t0 > 120:
            raise _Skip("the holding run did not start")
        time.sleep(0.2)
    return ["solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o", str(out), "--no-sim", "--no-plots"]


def _release(folder: Path) -> str:
    (folder / "release").write_text("1")
    return ""


def _output_is_file(d: Path, fx: Fixtures) -> list[str]:
    (d / "taken").write_text("a file, not a folder")
    return ["solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o", str(d / "taken"), "--no-sim"]


def _output_under_file(d: Path, fx: Fixtures) -> list[str]:
    (d / "taken").write_text("a file, not a folder")
    return ["solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o", str(d / "taken" / "out"), "--no-sim"]


def _plot_under_file(d: Path, fx: Fixtures) -> list[str]:
    (d / "taken").write_text("a file")
    return ["plot", "demo", str(fx.demo_npz), "-o", str(d / "taken" / "x.png")]


def _lib(code: str) -> Callable[[Path, Fixtures], str]:
    """A library call that must raise a named :class:`TbbfError` (printed as one line, exit 2)."""
    wrapped = textwrap.dedent("""
        import sys
        import tbbf_planner as tb
        from tbbf_planner.errors import TbbfError
        try:
            {body}
        except TbbfError as exc:
            print(f"named error: {{type(exc).__name__}}: {{exc}}", file=sys.stderr)
            sys.exit(2)
        except Exception as exc:
            print(f"unnamed error: {{type(exc).__name__}}: {{exc}}", file=sys.stderr)
            sys.exit(3)
        print("no error", file=sys.stderr)
    """)

    def build(d: Path, fx: Fixtures) -> str:
        return wrapped.format(body=code.replace("{demo}", str(fx.demo_npz)).replace("{dir}", str(d)))
    return build


def cases() -> list[Case]:
    """The corpus. ``mentions``: what the message must name (the field or argument, and what it expected)."""
    P, C = "problem files", []
    # --- problem files: syntax
    C += [Case(P, "syntax: unclosed bracket", _problem("demo: [1, 2\n"), ("p.yaml", "line")),
          Case(P, "syntax: tab indentation", _problem("demo:\n\tgenerate: {demo}\n"), ("p.yaml",)),
          Case(P, "syntax: binary file", _raw_problem(bytes(range(256)) * 4), ("p.yaml",)),
          Case(P, "syntax: empty file", _raw_problem(b""), ("p.yaml",)),
          Case(P, "syntax: a list at the top", _problem("- demo\n- new_poses\n"), ("p.yaml",)),
          Case(P, "syntax: duplicate key", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                    "new_poses:\n  stamp: [0.5, 0.2, 0]\n"), ("new_poses",)),
          Case(P, "syntax: not UTF-8", _raw_problem(b"demo:\n  generate: \xff\xfe\xfa\n"), ("p.yaml",))]
    # --- types
    C += [Case(P, "types: pose not a number", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, abc]\n"),
               ("new_poses.stamp",)),
          Case(P, "types: pose too short", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2]\n"),
               ("new_poses.stamp",)),
          Case(P, "types: seed abc", _problem("demo:\n  generate: {task: paper_stamping, scenario: sim, seed: abc}\n"
                                              "new_poses:\n  stamp: [0.6, 0.2, 0]\n"), ("seed",)),
          Case(P, "types: seed 1.7", _problem("demo:\n  generate: {task: paper_stamping, scenario: sim, seed: 1.7}\n"
                                              "new_poses:\n  stamp: [0.6, 0.2, 0]\n"), ("seed",)),
          Case(P, "types: limits a list", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                   "limits: [1, 2]\n"), ("limits",)),
          Case(P, "types: knots a string", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                    "knots: {stride: x}\n"), ("knots.stride",)),
          Case(P, "types: backend a number", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                      "backend: 5\n"), ("backend",)),
          Case(P, "types: max_iter abc", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                  "backend: {name: casadi, options: {max_iter: abc}}\n"), ("max_iter",))]
    # --- ranges
    C += [Case(P, "ranges: duration .nan", _problem("demo:\n  generate: {task: paper_stamping, scenario: sim, seed: 0, "
                                                    "duration: .nan}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"), ("duration",)),
          Case(P, "ranges: joint_margin 5", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                     "limits: {joint_margin: 5}\n"), ("joint_margin",)),
          Case(P, "ranges: tolerance 1e6 m", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                      "tolerances: {position: 1.0e6}\n"), ("tolerances.position",)),
          Case(P, "ranges: knot stride 0", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                    "knots: {stride: 0}\n"), ("knots.stride",)),
          Case(P, "ranges: negative seed", _problem("demo:\n  generate: {task: paper_stamping, scenario: sim, seed: -3}\n"
                                                    "new_poses:\n  stamp: [0.6, 0.2, 0]\n"), ("seed",)),
          Case(P, "ranges: pose inf", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [.inf, 0.2, 0]\n"),
               ("new_poses.stamp",)),
          Case(P, "ranges: max_iter -1", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                  "backend: {name: casadi, options: {max_iter: -1}}\n"), ("max_iter",))]
    # --- unknown keys
    C += [Case(P, "unknown: top-level key", _problem("demo:\n  generate: {demo}\nnew_pose:\n  stamp: [0.6, 0.2, 0]\n"),
               ("new_pose",)),
          Case(P, "unknown: solver option", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                     "backend: {name: casadi, options: {max_itr: 5}}\n"), ("max_itr",)),
          Case(P, "unknown: generator key", _problem("demo:\n  generate: {task: paper_stamping, scenario: sim, sed: 0}\n"
                                                     "new_poses:\n  stamp: [0.6, 0.2, 0]\n"), ("sed",)),
          Case(P, "unknown: tolerance", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                 "tolerances: {postion: 0.01}\n"), ("postion",)),
          Case(P, "unknown: backend name", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                    "backend: {name: gurobi}\n"), ("backend.name",)),
          Case(P, "unknown: task", _problem("demo:\n  generate: {task: juggling, scenario: sim, seed: 0}\n"
                                            "new_poses:\n  ball: [0.6, 0.2, 0]\n"), ("juggling",)),
          Case(P, "unknown: object in new_poses", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stapler: [0.6, 0.2, 0]\n"),
               ("stapler",), fast=False)]
    # --- physical sense (these generate the demonstration first)
    C += [Case(P, "physical: object off the table", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [1.16, 0.2, 0]\n"),
               ("stamp", "table"), fast=False),
          Case(P, "physical: objects overlap", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.5, 0.1, 0]\n"
                                                        "  ink_pad: [0.5, 0.1, 0]\n"), ("stamp", "ink_pad"), fast=False),
          Case(P, "physical: limits file missing", _problem("demo:\n  generate: {demo}\nnew_poses:\n  stamp: [0.6, 0.2, 0]\n"
                                                            "limits: {file: nowhere.yaml}\n"), ("nowhere.yaml",)),
          Case(P, "files: problem missing", _args("solve", "{dir}/none.yaml", "-o", "{dir}/out"), ("none.yaml",)),
          Case(P, "files: problem is a folder", _args("solve", "{dir}", "-o", "{dir}/out"), ("expected",))]

    D = "demonstrations (.npz)"
    C += [Case(D, "npz: not a zip", _csv(b"not an npz at all"), ("bad.csv",)),
          Case(D, "npz: missing states", _npz("del a['states']"), ("states",)),
          Case(D, "npz: 25 features", _npz("a['states'] = a['states'][:, :25]"), ("states",)),
          Case(D, "npz: NaN state", _npz("a['states'][10, 3] = np.nan"), ("states",)),
          Case(D, "npz: time decreasing", _npz("a['t'][50] = a['t'][40]"), ("t",)),
          Case(D, "npz: time jump 1e6 s", _npz("a['t'][300:] += 1e6"), ("t",)),
          Case(D, "npz: 1-D states", _npz("a['states'] = a['states'][:, 0]"), ("states",)),
          Case(D, "npz: t of another length", _npz("a['t'] = a['t'][:-5]"), ("t",)),
          Case(D, "npz: label 9", _npz("a['labels'][20] = 9"), ("labels",)),
          Case(D, "npz: float labels", _npz("a['labels'] = a['labels'] + 0.5"), ("labels",)),
          Case(D, "npz: labels of another length", _npz("a['labels'] = a['labels'][:-3]"), ("labels",)),
          Case(D, "npz: bad JSON meta", _npz("a['meta_json'] = np.array('{not json')"), ("meta_json",)),
          Case(D, "npz: bad JSON scene", _npz("a['scene_json'] = np.array('[1, 2')"), ("scene_json",)),
          Case(D, "npz: joint far outside range", _npz("a['states'][:, 0] += 6.0"), ("joint",)),
          Case(D, "npz: non-uniform rate", _npz("a['t'] = np.cumsum(np.r_[0, np.where(np.arange(a['t'].size - 1) % 2, 0.05, 0.15)])"),
               ("t",)),
          Case(D, "npz: string states", _npz("a['states'] = a['states'].astype(str)"), ("states",)),
          Case(D, "npz: predict on a broken file", _npz("a['states'][5, 5] = np.inf", verb="predict"), ("states",))]
    V = "demonstrations (CSV)"
    C += [Case(V, "csv: binary", _csv(bytes(range(256)) * 8), ("bad.csv",)),
          Case(V, "csv: empty", _csv(b""), ("bad.csv",)),
          Case(V, "csv: a column missing", _csv(lambda L: [",".join(x.split(",")[:3] + x.split(",")[4:]) for x in L]),
               ("bad.csv", "q_3")),
          Case(V, "csv: a cell not a number", _csv(_csv_cell(5, "q_1", "abc")), ("q_1",)),
          Case(V, "csv: a NaN cell", _csv(_csv_cell(7, "dq_2", "nan")), ("dq_2",)),
          Case(V, "csv: a short row", _csv(lambda L: L[:9] + [",".join(L[9].split(",")[:5])] + L[10:]), ("bad.csv",)),
          Case(V, "csv: time decreasing", _csv(_csv_time("t if i != 30 else 0.0")), ("t",)),
          Case(V, "csv: 100 Hz non-uniform", _csv(_csv_time("i * (0.01 if i % 3 else 0.03)")), ("t",)),
          Case(V, "csv: label out of range", _csv(_csv_cell(12, "label", "11")), ("label",)),
          Case(V, "csv: float label", _csv(_csv_cell(12, "label", "2.5")), ("label",)),
          Case(V, "csv: header only", _csv(lambda L: L[:1]), ("bad.csv",))]
    K = "segmentation checkpoints"
    C += [Case(K, "checkpoint: not a torch file", _args("segment", "predict", "{demo}", "-o", "{dir}/s.json",
                                                        "--model", "{demo}"), ("checkpoint",)),
          Case(K, "checkpoint: missing file", _args("segment", "predict", "{demo}", "-o", "{dir}/s.json",
                                                    "--model", "{dir}/none.pt"), ("none.pt",)),
          Case(K, "checkpoint: NaN weights", _checkpoint("k = next(iter(ck['state_dict'])); ck['state_dict'][k].fill_(float('nan'))"),
               ("bad.pt",), fast=False),
          Case(K, "checkpoint: zero std", _checkpoint("ck['normalizer']['std'] = [0.0] * len(ck['normalizer']['std'])"),
               ("bad.pt", "std"), fast=False),
          Case(K, "checkpoint: short normaliser", _checkpoint("ck['normalizer']['mean'] = ck['normalizer']['mean'][:5]"),
               ("bad.pt", "mean"), fast=False),
          Case(K, "checkpoint: wrong tensor shape", _checkpoint(
              "k = next(iter(ck['state_dict'])); ck['state_dict'][k] = torch.zeros(3, 3)"), ("bad.pt",), fast=False),
          Case(K, "checkpoint: unknown model", _checkpoint("ck['model'] = 'ResNet-9000'"), ("ResNet-9000",), fast=False),
          Case(K, "checkpoint: a list", _checkpoint("ck = [1, 2, 3]"), ("bad.pt",), fast=False)]
    A = "CLI arguments"
    C += [Case(A, "data generate --n -3", _args("data", "generate", "--n", "-3", "--out", "{dir}/o"), ("--n",)),
          Case(A, "data generate --n abc", _args("data", "generate", "--n", "abc", "--out", "{dir}/o"), ("--n",)),
          Case(A, "data generate --seed 1.5", _args("data", "generate", "--seed", "1.5", "--out", "{dir}/o"), ("--seed",)),
          Case(A, "data generate --task juggling", _args("data", "generate", "--task", "juggling", "--out", "{dir}/o"),
               ("juggling",)),
          Case(A, "data generate --workers 0", _args("data", "generate", "--workers", "0", "--out", "{dir}/o"), ("--workers",)),
          Case(A, "data generate --payload-mass-range nan 1", _args("data", "generate", "--payload-mass-range", "nan", "1",
                                                                   "--out", "{dir}/o"), ("--payload-mass-range",)),
          Case(A, "plot demo: missing file", _args("plot", "demo", "{dir}/none.npz", "-o", "{dir}/x.png"), ("none.npz",)),
          Case(A, "inspect: missing file", _args("inspect", "{dir}/none.npz"), ("none.npz",)),
          Case(A, "quickstart --task juggling", _args("quickstart", "--task", "juggling", "--out", "{dir}/q"), ("juggling",)),
          Case(A, "segment train --epochs 0", _args("segment", "train", "--data", "{dir}", "--out", "{dir}/m.pt",
                                                    "--epochs", "0"), ("--epochs",)),
          Case(A, "segment train: no data", _args("segment", "train", "--data", "{dir}/none", "--out", "{dir}/m.pt"),
               ("none",)),
          Case(A, "segment train --model nope", _args("segment", "train", "--data", "{dir}", "--out", "{dir}/m.pt",
                                                      "--model", "nope"), ("--model",)),
          Case(A, "segment train --threads -1", _args("segment", "train", "--data", "{dir}", "--out", "{dir}/m.pt",
                                                      "--threads", "-1"), ("--threads",)),
          Case(A, "segment predict: missing demo", _args("segment", "predict", "{dir}/none.npz", "-o", "{dir}/s.json"),
               ("none.npz",)),
          Case(A, "solve: no -o", _args("solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml")), ("--output",)),
          Case(A, "solve --max-iter 0", _args("solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o", "{dir}/o",
                                              "--max-iter", "0"), ("--max-iter",)),
          Case(A, "solve --backend gurobi", _args("solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o",
                                                  "{dir}/o", "--backend", "gurobi"), ("--backend",)),
          Case(A, "solve --json --quiet", _args("solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o",
                                                "{dir}/o", "--json", "--quiet"), ("--quiet",)),
          Case(A, "retime --stride 0", _args("retime", "{demo}", "-o", "{dir}/t.npz", "--stride", "0"), ("--stride",)),
          Case(A, "retime --use-speed-scale -1", _args("retime", "{demo}", "-o", "{dir}/t.npz", "--use-speed-scale", "-1"),
               ("--use-speed-scale",)),
          Case(A, "retime: missing file", _args("retime", "{dir}/none.npz", "-o", "{dir}/t.npz"), ("none.npz",)),
          Case(A, "simulate --time-step 0", _args("simulate", "{dir}/t.npz", "--time-step", "0"), ("--time-step",)),
          Case(A, "simulate: missing trajectory", _args("simulate", "{dir}/none.npz"), ("none.npz",)),
          Case(A, "simulate: a demonstration as trajectory", _args("simulate", "{demo}"), ("demo.npz",)),
          Case(A, "export --rate 0", _args("export", "{dir}/t.npz", "--rate", "0"), ("--rate",)),
          Case(A, "export --format xml", _args("export", "{dir}/t.npz", "--format", "xml"), ("--format",)),
          Case(A, "export: a demonstration", _args("export", "{demo}"), ("demo.npz",)),
          Case(A, "evaluate --seeds x", _args("evaluate", "--seeds", "x", "-o", "{dir}/e"), ("--seeds",)),
          Case(A, "evaluate --tasks juggling", _args("evaluate", "--tasks", "juggling", "-o", "{dir}/e"), ("juggling",)),
          Case(A, "register: missing image", _args("register", "{demo}", "{dir}/none.png", "-o", "{dir}/r"), ("none",)),
          Case(A, "render-new-scene: missing problem", _args("render-new-scene", "{dir}/none.yaml", "-o", "{dir}/r"),
               ("none.yaml",)),
          Case(A, "unknown verb", _args("juggle"), ("juggle",)),
          Case(A, "no verb", _args(), ("command",))]
    O = "output folders"
    C += [Case(O, "output is a file", _output_is_file, ("taken",)),
          Case(O, "output under a file", _output_under_file, ("taken",)),
          Case(O, "output read-only (/sys)", _args("solve", str(PROBLEMS / "paper_stamping_sim_coarse.yaml"), "-o",
                                                  "/sys/tbbf_corpus_out", "--no-sim"), ("/sys/tbbf_corpus_out",)),
          Case(O, "plot output under a file", _plot_under_file, ("taken",)),
          Case(O, "plot output read-only (/sys)", _args("plot", "demo", "{demo}", "-o", "/sys/tbbf_corpus.png"),
               ("/sys/tbbf_corpus.png",)),
          Case(O, "reused folder, failed run", _reuse, ("new_poses.stamp",), after=_after_reuse),
          Case(O, "shared by two runs", _busy_folder, ("another run", "out"), fast=False, after=_release),
          Case(O, "interrupted solve (Ctrl-C)", _solve_coarse, ("interrupted",), rc=(130,), fast=False,
               interrupt_after=3.0, after=_after_interrupt),
          Case(O, "segments output in a missing folder", _args("segment", "predict", "{demo}", "-o",
                                                             "{dir}/deep/er/s.json"), (), rc=(0,))]
    S = "stage inputs that report failure"
    C += [Case(S, "retime a failed transfer's path", _needs_plan(
              "joint_path", "art = dataclasses.replace(art, meta={**art.meta, 'transfer_status': 'infeasible'})",
              ("retime", "{f}", "-o", "{dir}/t.npz")), ("transfer_status",), fast=False),
          Case(S, "export a trajectory over its limits", _needs_plan(
              "trajectory", "art = dataclasses.replace(art, t=art.t / 3, dq=art.dq * 3, ddq=art.ddq * 9, "
                            "events=tuple(dataclasses.replace(e, at=e.at / 3) for e in art.events))",
              ("export", "{f}", "-o", "{dir}/x.csv")), ("trajectory.npz", "limit"), fast=False),
          Case(S, "simulate a NaN trajectory", _raw_trajectory("a['q'][3, 2] = np.nan", ("simulate", "{f}")),
               ("trajectory.npz", "q"), fast=False),
          Case(S, "export a trajectory with time going back", _raw_trajectory(
              "a['t'][5] = a['t'][2]", ("export", "{f}", "-o", "{dir}/x.csv")), ("trajectory.npz", "t"), fast=False),
          Case(S, "retime a trajectory, not a path", _needs_plan("trajectory", "", ("retime", "{f}", "-o", "{dir}/t2.npz")),
               ("trajectory.npz", "joint path"), fast=False),
          Case(S, "inspect a folder that is no run", _args("inspect", "{dir}"), ("result folder",))]
    L = "library calls with wrong types"
    C += [Case(L, "simulate(str, str)", _lib("tb.simulate('scene', 'traj')"), ("scene",)),
          Case(L, "Demonstration.load(5)", _lib("tb.Demonstration.load(5)"), ()),
          Case(L, "Demonstration(states=list).validate()", _lib("tb.Demonstration(states=[[1, 2]], t=[0.0]).validate()"),
               ("states",)),
          Case(L, "run_problem(5, out)", _lib("tb.run_problem(5, r'{dir}/o')"), ("problem",)),
          Case(L, "make_problem(None, {})", _lib("tb.make_problem(None, {})"), ("demo",)),
          Case(L, "retime('x')", _lib("tb.retime('x')"), ("path",)),
          Case(L, "PandaLimits.load(3)", _lib("from tbbf_planner.robot import PandaLimits; PandaLimits.load(3)"), ()),
          Case(L, "segment(None): a FAILED result", _lib(
              "from tbbf_planner.segmentation.inference import segment; r = segment(None); "
              "print(f'named error: segment {r.status.value}: {r.message}', file=sys.stderr); "
              "sys.exit(2 if r.status.value == 'failed' else 0)"), ("demo",)),
          Case(L, "export_trajectory(dict)", _lib("from tbbf_planner.export import export_trajectory; "
                                                  "export_trajectory({}, r'{dir}/x.csv')"), ("traj",)),
          Case(L, "Scene.from_dict(list)", _lib("from tbbf_planner.scene import Scene; Scene.from_dict([1, 2])"), ())]
    return C


def run_corpus(*, fast: bool, jobs: int = 2, root: Path | None = None, only: str | None = None,
               names: tuple[str, ...] | None = None, echo: bool = False) -> list[Result]:
    """Make the fixtures and run every case (``fast``: the fast subset; ``only``: names containing it;
    ``names``: exactly these) with ``jobs`` in parallel; ``echo``: a line on stderr per finished case."""
    tmp = Path(tempfile.mkdtemp(prefix="tbbf_corpus_")) if root is None else Path(root)
    tmp.mkdir(parents=True, exist_ok=True)
    fx = Fixtures(tmp, full=not fast)
    fx.make()
    todo = [c for c in cases() if (c.fast or not fast) and (only is None or only.lower() in c.name.lower())
            and (names is None or c.name in names)]

    def one(c: Case) -> Result:
        r = run_case(c, fx)
        if echo:
            print(f"{'ok ' if r.ok else 'BAD'} {c.category} / {c.name}: exit {r.rc} {r.why}", file=sys.stderr, flush=True)
        return r

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        return list(pool.map(one, todo))


def table(results: list[Result]) -> list[tuple[str, int, int]]:
    """(category, cases, passed) in the corpus' order."""
    rows: dict[str, list[int]] = {}
    for r in results:
        n = rows.setdefault(r.case.category, [0, 0])
        n[0] += 1
        n[1] += r.ok
    return [(k, v[0], v[1]) for k, v in rows.items()]


def markdown(results: list[Result]) -> str:
    rows = table(results)
    lines = ["| category | cases | passed |", "|---|---|---|"]
    lines += [f"| {c} | {n} | {p} |" for c, n, p in rows]
    lines.append(f"| **all** | {sum(r[1] for r in rows)} | {sum(r[2] for r in rows)} |")
    failed = [r for r in results if not r.ok]
    if failed:
        lines += ["", "Failing cases:", ""]
        lines += [f"- {r.case.category} / {r.case.name}: {r.why} (stderr: `{r.stderr}`)" for r in failed]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/bad_input_corpus.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--fast", action="store_true", help="the fast subset only (no solve, no checkpoint files)")
    ap.add_argument("--jobs", type=int, default=2, help="cases run at once")
    ap.add_argument("--only", default=None, help="run the cases whose name contains this")
    ap.add_argument("--out", type=Path, default=None, help="write the table as markdown here")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every case's last stderr line")
    args = ap.parse_args(argv)
    results = run_corpus(fast=args.fast, jobs=args.jobs, only=args.only, echo=args.verbose)
    text = markdown(results)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
