"""The solver options each back-end knows: name, type, range, meaning — and their validation.

A problem file's ``backend.options`` (and :func:`tbbf_planner.transfer.solve`'s ``**options``) are read
by the back-ends of :mod:`tbbf_planner.transfer.backends` (CasADi/IPOPT) and
:mod:`tbbf_planner.transfer.drake_backend` (Drake, SNOPT or IPOPT); :data:`BACKEND_OPTIONS` lists what
each one reads, with the type and the range it accepts. The nested ``ipopt`` (CasADi) and ``snopt``
(Drake) mappings are passed on to the solver verbatim: they are checked against :data:`IPOPT_OPTIONS` and
:data:`SNOPT_OPTIONS`, explicit allow-lists of common options with the solver's own types (IPOPT has
hundreds; only these are accepted here). Ranges are the solver's own, narrowed where a value beyond
is a mistake rather than a setting (a tolerance above 1, a time limit above a day).

:func:`check_options` raises a :class:`tbbf_planner.errors.ValidationError` naming the option (dotted,
e.g. ``backend.options.max_itr``), what was expected and, for an unknown name, the known ones.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tbbf_planner.errors import ValidationError

__all__ = ["OptionSpec", "BACKEND_OPTIONS", "FATROP_OPTIONS", "IPOPT_OPTIONS", "SNOPT_OPTIONS", "check_options",
           "option_schema"]

_DAY_S = 86400.0


@dataclass(frozen=True)
class OptionSpec:
    """One option: ``kind`` is ``int``, ``float`` (an int is accepted), ``bool``, ``str`` (one of
    ``choices`` if given) or ``map`` (a mapping checked against ``table``); numbers lie in ``[lo, hi]``
    (``lo`` excluded when ``lo_open``); ``meaning`` says what it does (and its default)."""

    kind: str
    meaning: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] | None = None
    table: Mapping[str, OptionSpec] | None = None

    def expected(self) -> str:
        """What a value must be, in words."""
        if self.kind == "bool":
            return "true or false"
        if self.kind == "str":
            return "one of " + ", ".join(repr(c) for c in self.choices) if self.choices else "a string"
        if self.kind == "map":
            return "a mapping of options"
        what = "an integer" if self.kind == "int" else "a finite number"
        if self.lo is None and self.hi is None:
            return what
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        return f"{what} in {'(' if self.lo_open else '['}{lo}, {hi}]"

    def accepts(self, value: Any) -> bool:
        """Whether ``value`` is of this option's type and in its range (not for ``map``)."""
        if self.kind == "bool":
            return isinstance(value, bool)
        if self.kind == "str":
            return isinstance(value, str) and (self.choices is None or value in self.choices)
        if isinstance(value, bool) or not isinstance(value, (int, float) if self.kind == "float" else int):
            return False
        v = float(value)
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            return False
        return self.hi is None or v <= self.hi


def _int(meaning: str, lo: float | None = 0, hi: float | None = None) -> OptionSpec:
    return OptionSpec("int", meaning, lo, hi)


def _pos(meaning: str, hi: float | None = None) -> OptionSpec:
    return OptionSpec("float", meaning, 0.0, hi, lo_open=True)


def _num(meaning: str, lo: float | None = 0.0, hi: float | None = None) -> OptionSpec:
    return OptionSpec("float", meaning, lo, hi)


def _choice(meaning: str, *choices: str) -> OptionSpec:
    return OptionSpec("str", meaning, choices=choices)


def _yes_no(meaning: str) -> OptionSpec:
    return _choice(meaning, "yes", "no")


_TOL = "a tolerance"
_TIME_LIMIT = ("budget of the whole transfer (presolve, attempts, diagnosis), s (30; work-seconds unless time_clock "
               "names a clock; the presolve's share is 2 of it); the solvers' limits are set from what is left")
_TIME_CLOCK = ("what time_limit counts: deterministic work ('work', the default: s read as work-seconds, about what "
               "as many CPU s buy unloaded) or a clock, this process's CPU time ('cpu') or the wall-clock time ('wall')")
#: IPOPT options accepted in a CasADi ``ipopt:`` mapping (IPOPT's names and types; ``linear_solver`` is
#: ``mumps`` only, the one this build ships).
IPOPT_OPTIONS: Mapping[str, OptionSpec] = {
    "tol": _pos("desired relative optimality tolerance", 1.0),
    "max_iter": _int("maximum number of iterations", 0, 100000),
    "max_cpu_time": _pos("CPU time limit, s", _DAY_S),
    "max_wall_time": _pos("wall-clock time limit, s", _DAY_S),
    "dual_inf_tol": _pos("absolute tolerance on the dual infeasibility", 1e10),
    "constr_viol_tol": _pos("absolute tolerance on the constraint violation", 1.0),
    "compl_inf_tol": _pos("absolute tolerance on the complementarity", 1.0),
    "acceptable_tol": _pos("'acceptable' relative optimality tolerance", 1e10),
    "acceptable_iter": _int("acceptable iterates in a row before stopping (0: off)", 0, 100000),
    "acceptable_constr_viol_tol": _pos("'acceptable' constraint violation", 1e10),
    "acceptable_dual_inf_tol": _pos("'acceptable' dual infeasibility", 1e10),
    "acceptable_compl_inf_tol": _pos("'acceptable' complementarity", 1e10),
    "acceptable_obj_change_tol": _num("'acceptable' relative objective change", 0.0),
    "print_level": _int("console output verbosity", 0, 12),
    "file_print_level": _int("output file verbosity", 0, 12),
    "output_file": OptionSpec("str", "file to write IPOPT's output to"),
    "print_frequency_iter": _int("print every n-th iteration", 1),
    "print_timing_statistics": _yes_no("print the timing statistics"),
    "print_user_options": _yes_no("print the options set"),
    "sb": _yes_no("suppress IPOPT's banner"),
    "mu_strategy": _choice("barrier parameter update", "monotone", "adaptive"),
    "mu_oracle": _choice("adaptive barrier oracle", "probing", "loqo", "quality-function"),
    "mu_init": _pos("initial barrier parameter", 1e10),
    "mu_target": _num("target barrier parameter", 0.0),
    "linear_solver": _choice("linear solver of the KKT systems", "mumps"),
    "mumps_mem_percent": _int("MUMPS working-space increase, %", 0),
    "mumps_pivtol": _num("MUMPS pivot tolerance", 0.0, 1.0),
    "hessian_approximation": _choice("exact Hessian or a quasi-Newton one", "exact", "limited-memory"),
    "limited_memory_max_history": _int("quasi-Newton history length", 0, 10000),
    "warm_start_init_point": _yes_no("start from the given primal (and dual) point"),
    "warm_start_bound_push": _pos("warm start: push from the bounds", 1.0),
    "warm_start_bound_frac": _num("warm start: push from the bounds, relative", 0.0, 0.5),
    "warm_start_mult_bound_push": _pos("warm start: push of the multipliers", 1.0),
    "warm_start_slack_bound_push": _pos("warm start: push of the slacks", 1.0),
    "warm_start_slack_bound_frac": _num("warm start: push of the slacks, relative", 0.0, 0.5),
    "bound_push": _pos("push of the initial point from the bounds", 1.0),
    "bound_frac": OptionSpec("float", "push from the bounds, relative", 0.0, 0.5, lo_open=True),
    "bound_relax_factor": _num("relaxation of the bounds", 0.0, 1.0),
    "honor_original_bounds": _yes_no("project the solution onto the original bounds"),
    "nlp_scaling_method": _choice("NLP scaling", "none", "user-scaling", "gradient-based"),
    "nlp_scaling_max_gradient": _pos("gradient scaling threshold", 1e20),
    "obj_scaling_factor": _num("objective scaling factor", -1e20, 1e20),
    "fixed_variable_treatment": _choice("variables with equal bounds", "make_parameter",
                                        "make_parameter_nodual", "make_constraint", "relax_bounds"),
    "derivative_test": _choice("finite-difference derivative check", "none", "first-order",
                               "second-order", "only-second-order"),
    "derivative_test_tol": _pos("derivative check tolerance", 1.0),
    "check_derivatives_for_naninf": _yes_no("check the derivatives for NaN / Inf"),
    "expect_infeasible_problem": _yes_no("expect an infeasible problem"),
    "start_with_resto": _yes_no("start in the restoration phase"),
    "max_resto_iter": _int("restoration phase iteration limit", 0, 100000),
    "recalc_y": _yes_no("recompute the equality multipliers by least squares"),
    "max_soc": _int("second-order correction steps", 0, 100),
    "watchdog_shortened_iter_trigger": _int("watchdog trigger (0: off)", 0, 100000),
    "alpha_for_y": _choice("step size of the equality multipliers", "primal", "bound-mult", "min", "max",
                           "full", "min-dual-infeas", "safer-min-dual-infeas", "primal-and-full",
                           "dual-and-full", "acceptor"),
    "accept_every_trial_step": _yes_no("skip the line search"),
    "jac_c_constant": _yes_no("equality constraints are linear"),
    "jac_d_constant": _yes_no("inequality constraints are linear"),
    "hessian_constant": _yes_no("the problem is a QP"),
    "least_square_init_primal": _yes_no("least-squares initial primal point"),
    "least_square_init_duals": _yes_no("least-squares initial multipliers"),
    "constr_mult_init_max": _num("largest initial constraint multiplier", 0.0),
    "diverging_iterates_tol": _pos("primal iterate norm taken as divergence", 1e100),
    "timing_statistics": _yes_no("measure the time of each part"),
}

#: SNOPT options accepted in a Drake ``snopt:`` mapping (SNOPT's names; Drake sets integer options with
#: an int and real ones with a float, so the type is SNOPT's own).
SNOPT_OPTIONS: Mapping[str, OptionSpec] = {
    "Major iterations limit": _int("major iterations", 0, 100000),
    "Minor iterations limit": _int("minor iterations per major one", 0, 10000000),
    "Iterations limit": _int("total minor iterations", 0, 100000000),
    "Major feasibility tolerance": _pos("nonlinear constraint violation", 1.0),
    "Major optimality tolerance": _pos("relative optimality tolerance", 1.0),
    "Minor feasibility tolerance": _pos("linear constraint and bound violation", 1.0),
    "Major step limit": _pos("largest change of the variables in a line search, relative", 1e10),
    "Linesearch tolerance": OptionSpec("float", "accuracy of the line search", 0.0, 1.0, lo_open=True),
    "Function precision": _pos("relative precision of the functions", 1.0),
    "Superbasics limit": _int("superbasic variables", 1, 10000000),
    "Hessian updates": _int("limited-memory Hessian updates before a reset", 0, 100000),
    "Elastic weight": _pos("weight of the elastic (infeasibility) objective", 1e20),
    "Scale option": _int("scaling: 0 none, 1 linear, 2 all", 0, 2),
    "Verify level": _int("derivative verification: -1 none .. 3 full", -1, 3),
    "Major print level": _int("major iteration output", 0, 111111),
    "Minor print level": _int("minor iteration output", 0, 10),
    "Print frequency": _int("print every n-th minor iteration", 0, 100000000),
    "Summary frequency": _int("summary every n-th minor iteration", 0, 100000000),
    "Timing level": _int("timing output: 0 none, 3 all", 0, 3),
    "Time limit": _pos("CPU time limit, s", _DAY_S),
}

#: Fatrop options accepted in a CasADi ``fatrop:`` mapping (those CasADi 3.8's Fatrop plugin passes on).
FATROP_OPTIONS: Mapping[str, OptionSpec] = {
    "tol": _pos("desired relative optimality tolerance", 1.0),
    "constr_viol_tol": _pos("absolute tolerance on the constraint violation", 1.0),
    "max_iter": _int("maximum number of iterations", 0, 100000),
    "print_level": _int("console output verbosity", 0, 12),
    "mu_init": _pos("initial barrier parameter", 1e10),
    "bound_push": _pos("push of the initial point from the bounds", 1.0),
    "bound_frac": OptionSpec("float", "push from the bounds, relative", 0.0, 0.5, lo_open=True),
    "acceptable_iter": _int("acceptable iterates in a row before stopping", 0, 100000),
    "linsol_perturbed_mode": OptionSpec("bool", "perturbed mode of the Riccati solver"),
}

#: back-end -> option -> spec: what :class:`tbbf_planner.transfer.backends.CasadiBackend` and
#: :class:`tbbf_planner.transfer.drake_backend.DrakeBackend` read from their options.
BACKEND_OPTIONS: Mapping[str, Mapping[str, OptionSpec]] = {
    "casadi": {
        "max_iter": _int("IPOPT iteration limit (300)", 0, 100000),
        "tol": _pos("IPOPT's optimality tolerance on the scaled NLP error (1e-4)", 1.0),
        "constr_viol_tol": _pos("IPOPT's constraint violation tolerance (1e-7)", 1.0),
        "print_level": _int("IPOPT output verbosity (0)", 0, 12),
        "max_cpu_time": _pos("IPOPT's limit per solve, s (20; work-seconds on a work budget, else CPU s)", _DAY_S),
        "hessian": _choice("IPOPT's Hessian: exact or quasi-Newton ('exact')", "exact", "limited-memory"),
        "formulation": _choice("the NLP: per-knot kinematics mapped, or CasADi's AD of it all ('lifted')",
                               "lifted", "plain"),
        "symbolic": _choice("CasADi symbols of the plain formulation ('MX'; 'SX' implies plain)", "MX", "SX"),
        "expand": OptionSpec("bool", "expand the MX graph to SX: the plain formulation's, or Fatrop's staged "
                                     "NLP (false)"),
        "custom_jacobian": OptionSpec("bool", "the lifted formulation's assembled Jacobian (true)"),
        "warm_duals": OptionSpec("bool", "a solve that continues another (the active set's next round, a "
                                         "refined plan) starts from its multipliers too (true)"),
        "ipopt": OptionSpec("map", "further IPOPT options, passed on verbatim", table=IPOPT_OPTIONS),
        "time_limit": _pos(_TIME_LIMIT, _DAY_S),
        "time_clock": _choice(_TIME_CLOCK, "work", "cpu", "wall"),
        "solver": _choice("the NLP solver: IPOPT/MUMPS, or Fatrop on the NLP written in stages ('ipopt'; "
                          "Fatrop has no time limit: it runs to max_iter)", "ipopt", "fatrop"),
        "fatrop": OptionSpec("map", "further Fatrop options (solver: fatrop), passed on verbatim",
                             table=FATROP_OPTIONS),
    },
    "drake": {
        "solver": _choice("Drake's solver ('snopt', IPOPT where SNOPT is not available)", "snopt", "ipopt"),
        "max_iter": _int("SNOPT major iterations of phase 1 (100) / IPOPT iterations (300)", 0, 100000),
        "optimality_iters": _int("SNOPT major iterations of phase 2 (40)", 0, 100000),
        "optimality_tol": _pos("SNOPT major optimality tolerance (1e-3)", 1.0),
        "two_phase": OptionSpec("bool", "a feasibility phase, then an optimality phase (true)"),
        "cost_scale": _pos("weight of the cost (1.0)", 1e6),
        "print_file": OptionSpec("str", "SNOPT's print file"),
        "snopt": OptionSpec("map", "further SNOPT options, passed on verbatim", table=SNOPT_OPTIONS),
        "time_limit": _pos(_TIME_LIMIT, _DAY_S),
        "time_clock": _choice(_TIME_CLOCK, "work", "cpu", "wall"),
    },
}


def _unknown(name: Any, table: Mapping[str, OptionSpec], what: str, file, field: str) -> ValidationError:
    close = difflib.get_close_matches(str(name), list(table), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ValidationError(f"unknown {what} option {name!r}{hint}", file=file, field=field,
                           expected="one of " + ", ".join(sorted(table)))


def _check_table(options: Any, table: Mapping[str, OptionSpec], what: str, file, field: str) -> None:
    if not isinstance(options, Mapping):
        raise ValidationError(f"got {options!r}", file=file, field=field, expected="a mapping option -> value")
    for name, value in options.items():
        sub = f"{field}.{name}"
        spec = table.get(name) if isinstance(name, str) else None
        if spec is None:
            raise _unknown(name, table, what, file, sub)
        if spec.kind == "map":
            _check_table(value, spec.table or {}, name.upper(), file, sub)
        elif not spec.accepts(value):
            raise ValidationError(f"got {value!r} ({type(value).__name__})", file=file, field=sub,
                                  expected=f"{spec.expected()}: {spec.meaning}")


def check_options(backend: str, options: Mapping[str, Any] | None, *, file: str | Path | None = None,
                  field: str = "backend.options") -> dict[str, Any]:
    """``options`` as a dict, if every one is an option of ``backend`` of the right type and range.

    For :func:`tbbf_planner.transfer.solve`'s overrides call it with ``field="options"`` and the back-end
    that will run (its options differ: a CasADi problem's options are not all Drake's).

    Raises:
        ValidationError: an unknown back-end (``backend.name``), options that are not a mapping, an
            unknown option (named, with the known ones), a value of the wrong type or out of range.
    """
    table = BACKEND_OPTIONS.get(backend) if isinstance(backend, str) else None
    if table is None:
        raise ValidationError(f"got {backend!r}", file=file, field="backend.name",
                              expected=" or ".join(BACKEND_OPTIONS))
    if options is None:
        return {}
    _check_table(options, table, f"{backend} back-end", file, field)
    return dict(options)


def option_schema(spec: OptionSpec) -> dict[str, Any]:
    """The JSON Schema of one option's value."""
    if spec.kind == "map":
        table = spec.table or {}
        return {"type": "object", "description": spec.meaning, "additionalProperties": False,
                "properties": {k: option_schema(v) for k, v in table.items()}}
    out: dict[str, Any] = {"description": spec.meaning}
    out["type"] = {"int": "integer", "float": "number", "bool": "boolean", "str": "string"}[spec.kind]
    if spec.choices:
        out["enum"] = list(spec.choices)
    if spec.lo is not None:
        out["exclusiveMinimum" if spec.lo_open else "minimum"] = spec.lo
    if spec.hi is not None:
        out["maximum"] = spec.hi
    return out
