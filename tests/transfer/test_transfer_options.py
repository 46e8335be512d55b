"""The solver options table (:mod:`tbbf_planner.transfer.options`): what each back-end reads is listed,
anything else is a named error."""

import re
from pathlib import Path

import pytest

from tbbf_planner.errors import ValidationError
from tbbf_planner.transfer.options import BACKEND_OPTIONS, FATROP_OPTIONS, IPOPT_OPTIONS, SNOPT_OPTIONS, check_options

TRANSFER = Path(__file__).resolve().parents[2] / "tbbf_planner" / "transfer"
_READ = re.compile(r"options(?:\.get\(|\[)\"(\w+)\"")


def _read_by(*modules: str) -> set[str]:
    return {m for mod in modules if (TRANSFER / mod).exists() for m in _READ.findall((TRANSFER / mod).read_text())}


def test_the_table_lists_every_option_the_backends_read():
    casadi = _read_by("backends.py", "fatrop_backend.py")
    drake = _read_by("drake_backend.py") or _read_by("backends.py") - casadi
    assert {"max_iter", "tol", "max_cpu_time", "hessian", "ipopt"} <= casadi
    assert casadi <= set(BACKEND_OPTIONS["casadi"]), casadi - set(BACKEND_OPTIONS["casadi"])
    assert drake <= set(BACKEND_OPTIONS["drake"]), drake - set(BACKEND_OPTIONS["drake"])
    # the IPOPT options the CasADi back-end sets itself are in the IPOPT allow-list
    set_by_casadi = set(re.findall(r"\"ipopt\.(\w+)\"", (TRANSFER / "backends.py").read_text()))
    assert set_by_casadi and set_by_casadi <= set(IPOPT_OPTIONS), set_by_casadi - set(IPOPT_OPTIONS)
    assert {"Major iterations limit", "Major optimality tolerance", "Major feasibility tolerance"} <= set(SNOPT_OPTIONS)


def test_every_option_has_a_meaning_and_a_checkable_spec():
    for table in (*BACKEND_OPTIONS.values(), IPOPT_OPTIONS, SNOPT_OPTIONS, FATROP_OPTIONS):
        for name, spec in table.items():
            assert spec.meaning and spec.kind in ("int", "float", "bool", "str", "map"), name
            assert spec.expected()


@pytest.mark.parametrize("backend, options", [
    ("casadi", {"max_iter": 300, "tol": 1e-4, "print_level": 0, "max_cpu_time": 3, "hessian": "limited-memory",
                "formulation": "plain", "symbolic": "SX", "expand": True, "custom_jacobian": False,
                "constr_viol_tol": 1e-7, "ipopt": {"linear_solver": "mumps", "acceptable_tol": 1e-3,
                                                   "mu_strategy": "monotone", "acceptable_iter": 5}}),
    ("drake", {"solver": "ipopt", "max_iter": 50, "optimality_iters": 10, "optimality_tol": 1e-3,
               "two_phase": False, "cost_scale": 2, "print_file": "snopt.out",
               "snopt": {"Major iterations limit": 20, "Major step limit": 2.0}}),
    ("casadi", None),
])
def test_known_options_pass(backend, options):
    assert check_options(backend, options) == dict(options or {})


@pytest.mark.parametrize("backend, options, field, match", [
    ("casadi", {"max_itr": 5}, "options.max_itr", "did you mean 'max_iter'"),
    ("casadi", {"max_iter": True}, "options.max_iter", "an integer"),
    ("casadi", {"print_level": 13}, "options.print_level", r"\[0, 12\]"),
    ("casadi", {"max_cpu_time": 0}, "options.max_cpu_time", r"\(0, 86400\]"),
    ("casadi", {"ipopt": {"linear_solver": "ma57"}}, "options.ipopt.linear_solver", "mumps"),
    ("casadi", {"ipopt": {"mu_strategy": "fast"}}, "options.ipopt.mu_strategy", "monotone"),
    ("casadi", {"ipopt": {"hessian_approximation": 1}}, "options.ipopt.hessian_approximation", "exact"),
    ("casadi", {3: 1}, "options.3", "unknown casadi back-end option 3"),
    ("drake", {"formulation": "plain"}, "options.formulation", "unknown drake back-end option"),
    ("drake", {"snopt": {"Major iterations limit": "10"}}, "options.snopt.Major iterations limit", "integer"),
])
def test_solve_overrides_are_checked(backend, options, field, match):
    """What :func:`tbbf_planner.transfer.solve` can call on its ``**options`` (``field="options"``)."""
    with pytest.raises(ValidationError, match=match) as info:
        check_options(backend, options, field="options")
    assert info.value.field == field


def test_unknown_backend_and_non_mapping():
    with pytest.raises(ValidationError, match="casadi or drake") as info:
        check_options("gurobi", {})
    assert info.value.field == "backend.name"
    with pytest.raises(ValidationError, match="a mapping") as info:
        check_options("casadi", [("max_iter", 3)])
    assert info.value.field == "backend.options"
