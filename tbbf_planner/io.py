"""Shared file I/O at the bottom of the package's layers: nothing in here imports another tbbf module but
:mod:`tbbf_planner.errors`.

Every artefact the library writes goes through :func:`atomic_write_bytes` (a temporary file in the same
folder, then a rename), so a reader never sees half a file and an interrupted write leaves the old file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from tbbf_planner.errors import ValidationError

__all__ = ["atomic_write_bytes", "write_json"]


def atomic_write_bytes(path: str | Path, data: bytes, *, overwrite: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise ValidationError("refusing to overwrite an existing file", file=path,
                              expected="a new path, or overwrite=True")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a result file is as readable as any other
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | Path, data: Any, *, indent: int = 1, overwrite: bool = True) -> Path:
    """``data`` as JSON (non-JSON values through ``str``), written atomically."""
    return atomic_write_bytes(path, json.dumps(data, indent=indent, default=str).encode(), overwrite=overwrite)
