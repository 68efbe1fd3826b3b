"""Command-line types and checks of the eval entry points (on top of `envs.cli`).

`Resolution` is the camera flag's type (`--camera 256x192`); configs are read with
`envs.cli.parse`. The `check_*` functions run on a parsed config, before anything heavy is
loaded or compiled: each ends in `envs.cli.fail` (one line naming the flag on stderr,
exit status 2).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Iterable

import tyro

from envs import cli
from envs.world import camera


def resolution(text: str) -> camera.CameraConfig:
    """'WxH' (pixels, both >= 2) -> the default CameraConfig at that resolution."""
    match = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not match or min(int(match[1]), int(match[2])) < 2:
        raise ValueError(f"the camera must be WIDTHxHEIGHT in pixels, both >= 2 (e.g. "
                         f"256x192), got {text!r}")
    return camera.CameraConfig(width=int(match[1]), height=int(match[2]))


# On the command line the loop's camera is its resolution, `--camera 256x192`.
Resolution = Annotated[camera.CameraConfig, tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="WxH", instance_from_str=lambda args: resolution(args[0]),
    is_instance=lambda value: isinstance(value, camera.CameraConfig),
    str_from_instance=lambda value: [f"{value.width}x{value.height}"])]


def check_model_dir(prog: str, flag: str, path: str | None) -> None:
    """Exits (status 2) unless `path` is None (the shipped model) or an intact exported
    model directory (its config readable and every file as nerp_jax.checkpoint.save_model
    recorded it: `verify_model_dir`)."""
    from nerp_jax.checkpoint import MODEL_CONFIG_FILE, is_model_dir, verify_model_dir

    if path is None:
        return
    if not is_model_dir(path):
        cli.fail(prog, f"{flag}: no exported model at {path} (needs {MODEL_CONFIG_FILE})")
    try:
        verify_model_dir(path)
    except ValueError as err:
        cli.fail(prog, f"{flag}: {err}")


def check_dirs(prog: str, flag: str, paths: Iterable[str]) -> None:
    """Exits (status 2) naming `flag` and the first of `paths` that is not a directory."""
    for path in paths:
        if not Path(path).is_dir():
            cli.fail(prog, f"{flag}: no directory {path}")

