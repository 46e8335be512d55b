"""A fast subset of the bad-input corpus (``tools/bad_input_corpus.py``): one or two cases per category,
each through the real ``tbbf`` command line in a subprocess: no traceback, exit status 2, the message
names the file or field. The whole corpus (about 130 cases, several minutes) is run by the tool itself.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

TOOL = Path(__file__).resolve().parents[1] / "tools" / "bad_input_corpus.py"

#: one or two cheap cases per category (no solve, no checkpoint of their own)
SUBSET = (
    "syntax: duplicate key", "types: seed 1.7", "unknown: solver option",
    "npz: bad JSON meta", "npz: float labels",
    "csv: binary",
    "checkpoint: not a torch file",
    "data generate --n -3", "segment train --epochs 0",
    "output is a file", "plot output read-only (/sys)",
    "inspect a folder that is no run",
    "run_problem(5, out)", "export_trajectory(dict)",
)


@pytest.fixture(scope="module")
def corpus():
    spec = importlib.util.spec_from_file_location("bad_input_corpus", TOOL)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def test_the_subset_names_cases_of_the_corpus(corpus):
    names = {c.name for c in corpus.cases()}
    assert set(SUBSET) <= names, set(SUBSET) - names
    cats = {c.category for c in corpus.cases() if c.name in SUBSET}
    assert len(cats) >= 7, cats


def test_fast_subset_of_bad_inputs(corpus, tmp_path):
    results = corpus.run_corpus(fast=True, jobs=2, root=tmp_path, names=SUBSET)
    assert len(results) == len(SUBSET)
    bad = [f"{r.case.category} / {r.case.name}: {r.why} ({r.stderr})" for r in results if not r.ok]
    assert not bad, "\n".join(bad)
    md = corpus.markdown(results)
    assert md.startswith("| category | cases | passed |") and f"| **all** | {len(SUBSET)} | {len(SUBSET)} |" in md


def test_a_case_that_should_fail_does(corpus, tmp_path):
    """The checks can fail: a valid input reported as if it were bad input fails its case."""
    good = corpus.Case("self-check", "tasks lists the library", lambda d, fx: ["tasks"], ("no such text",))
    fx = corpus.Fixtures(tmp_path, full=False)
    r = corpus.run_case(good, fx)
    assert not r.ok and "exit 0, expected 2" in r.why and "does not name" in r.why
