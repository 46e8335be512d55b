"""Reading the project's YAML files (problems, robot limits, robot description) strictly.

:func:`load_yaml` is the one reader: it differs from ``yaml.safe_load`` where YAML 1.1's rules would
silently give a value other than the one written (the YAML 1.2 core schema's reading instead):

* ``1e6``, ``1.0e6`` and ``-2E-3`` are floats (YAML 1.1 needs a dot and a signed exponent, and reads
  them as strings); ``.inf`` / ``.nan`` stay floats;
* integers are decimal (``010`` is 10, not octal 8), ``0x1F`` / ``0o17`` hexadecimal / octal; ``1:30``
  is a string, not the sexagesimal 90;
* only ``true`` / ``false`` (any case form YAML 1.2 allows) are booleans: ``yes``, ``no``, ``on``,
  ``off`` are strings, so a field expecting a boolean or a name says so;
* dates are strings;
* a key given twice in one mapping is an error naming the key and its line (``safe_load`` keeps the last);
* a binary file, a file that is not UTF-8, a file nested too deeply and a syntax error (with its line and
  column) are errors naming the file.

Errors are of the class the caller names (``error=``), :class:`tbbf_planner.errors.ValidationError` by
default (:class:`tbbf_planner.errors.ModelError` for model assets).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from tbbf_planner.errors import TbbfError, ValidationError

__all__ = ["StrictLoader", "DuplicateKeyError", "load_yaml", "parse_yaml", "MAX_YAML_BYTES"]

#: the largest YAML file read (bytes)
MAX_YAML_BYTES = 16 * 1024 * 1024

_BOOL = re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$")
_INT = re.compile(r"^(?:[-+]?[0-9]+|0x[0-9a-fA-F]+|0o[0-7]+)$")
_FLOAT = re.compile(r"^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|[-+]?[0-9]+[eE][-+]?[0-9]+"
                    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")
_NULL = re.compile(r"^(?:~|null|Null|NULL|)$")
_MERGE = re.compile(r"^(?:<<)$")


class DuplicateKeyError(yaml.MarkedYAMLError):
    """A mapping names ``key`` twice (the second time at ``problem_mark``)."""

    def __init__(self, key: Any, first: yaml.Mark, again: yaml.Mark) -> None:
        super().__init__(context=f"the key {key!r} first given on line {first.line + 1}", context_mark=None,
                         problem=f"duplicate key {key!r}", problem_mark=again)
        self.key = key
        self.first = first
        self.again = again


class StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with the YAML 1.2 core schema's scalars and duplicate keys refused."""

    yaml_implicit_resolvers: dict = {}

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, yaml.Mark] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: the base constructor names it
                    continue
                if first is not None:
                    raise DuplicateKeyError(key, first, key_node.start_mark)
                seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        value = str(self.construct_scalar(node))
        if value.startswith(("0x", "0o")):
            return int(value[2:], 16 if value[1] == "x" else 8)
        return int(value, 10)


for _tag, _regexp, _first in (
        ("bool", _BOOL, "tTfF"), ("int", _INT, "-+0123456789"), ("float", _FLOAT, "-+0123456789."),
        ("null", _NULL, ["~", "n", "N", ""]), ("merge", _MERGE, "<")):
    StrictLoader.add_implicit_resolver(f"tag:yaml.org,2002:{_tag}", _regexp, list(_first))
StrictLoader.add_constructor("tag:yaml.org,2002:int", StrictLoader.construct_yaml_int)


def _where(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    if mark is None:
        return ""
    return f" at line {mark.line + 1}, column {mark.column + 1}"


def parse_yaml(text: str, *, file: str | Path | None = None, error: type[TbbfError] = ValidationError) -> Any:
    """The document of YAML ``text`` read by :class:`StrictLoader` (``file`` only names it in errors).

    Raises:
        error: a syntax error (line, column), a duplicate key (the key, its lines), nesting too deep.
    """
    try:
        return yaml.load(text, Loader=StrictLoader)  # noqa: S506 - StrictLoader is a SafeLoader
    except DuplicateKeyError as exc:
        raise error(f"duplicate key {exc.key!r} at line {exc.again.line + 1}, column {exc.again.column + 1} "
                    f"(first at line {exc.first.line + 1}, column {exc.first.column + 1})", file=file,
                    expected="each key once per mapping") from None
    except yaml.MarkedYAMLError as exc:
        raise error(f"not valid YAML{_where(exc)}: {exc.problem}", file=file,
                    expected="a YAML document") from None
    except yaml.YAMLError as exc:
        raise error(f"not valid YAML: {exc}", file=file, expected="a YAML document") from None
    except RecursionError:
        raise error("not valid YAML: nested too deeply", file=file, expected="a YAML document") from None


def load_yaml(path: str | Path, *, error: type[TbbfError] = ValidationError) -> Any:
    """The document of the YAML file ``path`` (UTF-8, an optional byte-order mark), read by
    :class:`StrictLoader`; None for an empty file.

    Raises:
        error: no such file, unreadable, over :data:`MAX_YAML_BYTES`, binary (a NUL byte), not UTF-8, or
            not valid YAML (:func:`parse_yaml`).
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_YAML_BYTES:
            raise error(f"{path.stat().st_size} bytes", file=path, expected=f"a YAML file under {MAX_YAML_BYTES} bytes")
        data = path.read_bytes()
    except FileNotFoundError:
        raise error("no such file", file=path, expected="a YAML file") from None
    except OSError as exc:
        raise error(f"cannot be read ({exc.strerror or exc})", file=path, expected="a YAML file") from None
    if b"\x00" in data:
        raise error(f"a binary file (NUL byte at offset {data.index(0)})", file=path,
                    expected="a YAML text file (UTF-8)")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})", file=path,
                    expected="a YAML text file (UTF-8)") from None
    return parse_yaml(text, file=path, error=error)
