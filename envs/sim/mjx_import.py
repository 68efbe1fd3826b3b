"""`mujoco.mjx`, imported without its import-time notice about the optional Warp backend.

Importing `mujoco.mjx` without the `warp` package installed prints "Failed to import
warp: ..." and "Failed to import mujoco_warp: ..." to stdout (a `print`, not a log
record). The JAX backend this project uses does not need Warp, so every module of `envs`
imports mjx from here: those two notices are dropped, anything else the import prints is
passed on.
"""

from __future__ import annotations

import contextlib
import io
import sys

_WARP_NOTICES = ("Failed to import warp:", "Failed to import mujoco_warp:")

with contextlib.redirect_stdout(io.StringIO()) as _printed:
    from mujoco import mjx  # noqa: E402  (the import whose output is filtered)

_kept = [line for line in _printed.getvalue().splitlines(keepends=True)
         if not line.startswith(_WARP_NOTICES)]
if _kept:
    sys.stdout.write("".join(_kept))

__all__ = ["mjx"]
