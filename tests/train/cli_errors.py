"""The entry points' answer to a bad flag: exit status 2, one line on stderr naming it."""

from __future__ import annotations

import pytest


def assert_one_line_error(main, argv, capsys, flag: str) -> str:
    """`main(argv)` exits with status 2 and exactly one stderr line, which names `flag`
    (no traceback); returns that line."""
    with pytest.raises(SystemExit) as exit_info:
        main(list(argv))
    assert exit_info.value.code == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and flag in lines[0], lines
    return lines[0]


def refuse_work(monkeypatch, module, name: str = "run") -> None:
    """Makes `module.name` fail the test if called: the flag must be rejected before."""
    def called(*args, **kwargs):
        raise AssertionError(f"{module.__name__}.{name} ran despite a bad flag")
    monkeypatch.setattr(module, name, called)
