"""The package's architecture rules (``tools/check_architecture.py``): module and function sizes, and no
import cycle between the package's units, counting imports inside functions."""

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "check_architecture", Path(__file__).resolve().parents[1] / "tools" / "check_architecture.py")
arch = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(arch)


def test_no_module_over_the_size_limit():
    assert arch.long_modules() == []


def test_no_long_function_without_a_reason():
    assert arch.long_functions() == []


def test_no_import_cycle_between_units():
    assert arch.cycles(arch.unit_graph()) == []


def test_the_cycle_finder_finds_a_cycle():
    assert arch.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
