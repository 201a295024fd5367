"""Atomic writes: a result file either is complete or is not there; JSON that any parser reads.

Everything is written to a temporary file in the destination folder and renamed into place
(``os.replace`` is atomic on one file system), so an interrupted run never leaves half a file
under a final name. JSON is strict (:func:`json_text`): a value that is not a finite number (an
interval without an upper bound, a metric no trial could give) is ``null``, not Python's ``NaN`` or
``Infinity``, which strict parsers (``jq``, JavaScript's) refuse.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml

__all__ = ["atomic_path", "json_text", "write_json", "write_yaml", "write_with"]


def _umask() -> int:
    # The only way to read the umask is to set it; set it straight back.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path``; on a clean exit it is renamed to ``path``, else removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial" + path.suffix, dir=path.parent)
    os.close(handle)
    try:
        yield Path(temporary)
        # mkstemp makes the file 0600; a result gets the mode any new file of the user's would get.
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_with(path: Path, writer: Callable[[Path], Any]) -> Path:
    """Call ``writer(temporary_path)`` and move the result to ``path`` atomically."""
    with atomic_path(path) as temporary:
        writer(temporary)
    return Path(path)


def _finite(data: Any) -> Any:
    """``data`` with every float that is not finite replaced by None, in dicts, lists and tuples."""
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {key: _finite(value) for key, value in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(value) for value in data]
    return data


def json_text(data: Any, indent: int | None = None) -> str:
    """``data`` as strict JSON: a float that is not finite (NaN, an infinite bound) is ``null``."""
    return json.dumps(_finite(data), indent=indent, allow_nan=False)


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented strict JSON (:func:`json_text`), atomically."""
    return write_with(path, lambda tmp: tmp.write_text(json_text(data, indent=2) + "\n", encoding="utf-8"))


def write_yaml(path: Path, data: Any) -> Path:
    """Write ``data`` as YAML in the given key order, atomically."""
    return write_with(path, lambda tmp: tmp.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8"))
