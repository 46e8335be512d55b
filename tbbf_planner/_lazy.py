"""Lazy public names for package ``__init__`` modules: heavy parts import on first attribute access.

A package ``__init__`` lists ``name -> module`` and calls :func:`lazy_exports`; importing the package
then imports nothing but this module, and ``package.name`` (or ``from package import name``) imports
``module`` the first time it is asked for.

A public name may share its name with the submodule that defines it (``tbbf_planner.timing.retime``
the function in ``tbbf_planner.timing.retime`` the module). Python's import system sets the submodule
as an attribute of its package once it is loaded, which would shadow the function; the package module
is therefore given a class whose ``__setattr__`` keeps the exported object in that case.
"""

from __future__ import annotations

import importlib
import sys
import types
from collections.abc import Callable, Mapping

TYPE_CHECKING = False
if TYPE_CHECKING:  # typing costs a few ms at every ``tbbf`` start; annotations are strings here
    from typing import Any


class _LazyPackage(types.ModuleType):
    """A package module whose exported names are not replaced by their same-named submodules."""

    _lazy_exports: Mapping[str, str]

    def __setattr__(self, name: str, value: Any) -> None:
        target = self.__dict__.get("_lazy_exports", {}).get(name)
        if isinstance(value, types.ModuleType) and target is not None and \
                value.__name__ == f"{self.__name__}.{name}" and _absolute(self.__name__, target) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


def _absolute(package: str, module: str) -> str:
    return module if "." in module else f"{package}.{module}"


def lazy_exports(package: str, namespace: dict[str, Any], exports: Mapping[str, str]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package`` whose public ``name`` lives in module ``exports[name]``
    (absolute, or relative to the package when it has no dot); resolved values are cached in
    ``namespace`` (the package's ``globals()``). Call it from the package's ``__init__``."""
    module_obj = sys.modules.get(package)
    if module_obj is not None and type(module_obj) is types.ModuleType:
        namespace["_lazy_exports"] = exports
        module_obj.__class__ = _LazyPackage

    def __getattr__(name: str) -> Any:
        module = exports.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(_absolute(package, module)), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports))

    return __getattr__, __dir__
