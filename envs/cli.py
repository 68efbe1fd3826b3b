"""Command lines of the project's entry points: tyro over the frozen config dataclasses.

Every field of an entry point's dataclass is a flag spelled with hyphens, `--field-name`,
and a field of a nested dataclass is `--section.field-name` (tyro also accepts the
underscore spelling, `--field_name`). The dataclass holds the defaults; the one-line
comment beside each field is its `--help` text. Booleans are `--name` / `--no-name`;
tuples take space-separated values (`--objects 3 5 8`); `Names` and `Ints` fields also
take comma-separated ones (`--planners nerp,expert`). Unknown or malformed flags, and
values the dataclass rejects (its `__post_init__` ValueError), exit with status 2 and one
line on stderr naming the problem (`prog: error: ...`, no traceback).
"""

from __future__ import annotations

import contextlib
import io
import sys
from typing import Annotated, Callable, Sequence, TypeVar

import tyro

T = TypeVar("T")


def _comma_separated(item: Callable[[str], object], metavar: str):
    """tyro constructor of a tuple whose values may be space- and/or comma-separated."""
    return tyro.constructors.PrimitiveConstructorSpec(
        nargs="+", metavar=f"{metavar}[,{metavar}...]",
        instance_from_str=lambda args: tuple(item(v) for a in args for v in a.split(",") if v),
        is_instance=lambda value: isinstance(value, tuple),
        str_from_instance=lambda value: [",".join(map(str, value))])


# A tuple of names (or of integers) on the command line: `--planners nerp,expert` or
# `--planners nerp expert`.
Names = Annotated[tuple[str, ...], _comma_separated(str, "NAME")]
Ints = Annotated[tuple[int, ...], _comma_separated(int, "INT")]


def flag(*aliases: str, **kwargs):
    """tyro marker of a field: extra flag spellings (`flag("--objects")`)."""
    return tyro.conf.arg(aliases=aliases, **kwargs)


def parse(config_type: type[T], argv: Sequence[str] | None, prog: str,
          description: str | None = None) -> T:
    """`config_type` (a frozen dataclass, or a Union of subcommands) from command-line flags.

    argv: the flags (None: sys.argv[1:]). Exits with status 2 on unknown or malformed
    flags and on values that `config_type` rejects with a ValueError.
    """
    report = io.StringIO()  # tyro's error report (a framed box), made one line below
    try:
        with contextlib.redirect_stderr(report):
            config = tyro.cli(config_type, args=argv, prog=prog, description=description)
    except ValueError as err:  # from a nested dataclass's checks (tyro reports the outer's)
        fail(prog, str(err))
    except SystemExit as exit_:
        if exit_.code not in (0, None):
            fail(prog, one_line(report.getvalue()))
        sys.stderr.write(report.getvalue())
        raise
    sys.stderr.write(report.getvalue())
    return config


def one_line(report: str) -> str:
    """The message of a framed tyro error report on one line: the text of the frame's
    first section (its title and lines up to the first rule), whitespace collapsed."""
    lines = []
    for line in report.splitlines():
        text = line.strip().strip("│").strip()
        if line.strip().startswith("╭"):
            continue
        if not text or set(text) <= set("─╰╯"):
            break
        lines.append(text)
    return " ".join(" ".join(lines).split()) or " ".join(report.split())


def checked(prog: str, check: Callable[[T], None], config: T) -> T:
    """`config` once `check(config)` passes; a ValueError from the check (a value that
    cannot run, found before any work) exits like a bad flag: one line, status 2."""
    try:
        check(config)
    except ValueError as err:
        fail(prog, str(err))
    return config


def fail(prog: str, message: str):
    """Exits with status 2 after printing `prog: error: message` (a check after parsing)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise SystemExit(2)
