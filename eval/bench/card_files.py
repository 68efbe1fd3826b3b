"""The card's JSON files, written whole (atomically) and as plain JSON."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path


def write_json(path, data: dict) -> None:
    """Writes `data` to `path` atomically: a temporary file in its directory, then a rename,
    so the path always holds a whole JSON object (the old one until the new one is done)."""
    path = Path(path)
    text = json.dumps(_plain(data), indent=2, allow_nan=False) + "\n"
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a results file is not
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _plain(value):
    """`value` as plain JSON: numpy scalars as numbers, NaN and infinities as null."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        value = value.item()  # a numpy scalar
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


def status_table(part: str, status: str, detail: str) -> dict:
    """The table of a part that has no rows of its own (skipped, or failed before any)."""
    return {"columns": ["part", "status", "detail"], "rows": [[part, status, detail]]}

