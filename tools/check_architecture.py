"""The package's architecture rules, checked from the source (no imports run).

- no module of ``tbbf_planner/`` over ``MAX_MODULE_LINES`` lines;
- no function over ``MAX_FUNCTION_LINES`` lines unless its docstring says why (a line starting ``Long:``);
- no import cycle between the package's units (its sub-packages and top-level modules), counting
  imports made inside functions.

``python tools/check_architecture.py`` prints what breaks a rule and exits 1 if anything does; the test
suite runs the same checks (``tests/test_architecture.py``).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

MAX_MODULE_LINES = 650
MAX_FUNCTION_LINES = 100
ROOT = Path(__file__).resolve().parents[1] / "tbbf_planner"


def unit_of(module: str) -> str:
    """``tbbf_planner.transfer.solve`` -> ``transfer``; ``tbbf_planner.scene`` -> ``scene``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Every ``tbbf_planner`` module ``path`` imports, at any depth of its code."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = module_name(path)
    pkg = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("tbbf_planner"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("tbbf_planner"):
                out.add(mod)
                # ``from tbbf_planner import x`` may import the sub-package x
                for a in node.names:
                    if (ROOT.parent / (mod.replace(".", "/") + "/" + a.name)).is_dir() or \
                            (ROOT.parent / (mod.replace(".", "/") + "/" + a.name + ".py")).is_file():
                        out.add(f"{mod}.{a.name}")
    return out


def unit_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in sorted(ROOT.rglob("*.py")):
        me = module_name(path)
        if me == "tbbf_planner" or unit_of(me) in ("__init__", "__main__", "_lazy"):
            continue
        u = unit_of(me)
        for m in imports_of(path):
            v = unit_of(m)
            if m != "tbbf_planner" and v != u:
                graph.setdefault(u, set()).add(v)
        graph.setdefault(u, set())
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one unit (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def long_modules() -> list[tuple[str, int]]:
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        n = len(path.read_text().splitlines())
        if n > MAX_MODULE_LINES:
            out.append((str(path.relative_to(ROOT.parent)), n))
    return out


def long_functions() -> list[tuple[str, int]]:
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                doc = ast.get_docstring(node) or ""
                if n > MAX_FUNCTION_LINES and "Long:" not in doc:
                    out.append((f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name}", n))
    return out


def main() -> int:
    bad = 0
    for name, n in long_modules():
        print(f"module over {MAX_MODULE_LINES} lines: {name} ({n})")
        bad += 1
    for name, n in long_functions():
        print(f"function over {MAX_FUNCTION_LINES} lines without a 'Long:' reason: {name} ({n})")
        bad += 1
    for comp in cycles(unit_graph()):
        print("import cycle between: " + " <-> ".join(comp))
        bad += 1
    if not bad:
        print("architecture: ok")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
