"""Checks shared by the entry points' command-line tests (see `envs.cli`)."""

from __future__ import annotations

import dataclasses

import pytest


def leaf_flags(config, prefix: str = "", leaves: frozenset = frozenset()) -> list[str]:
    """`--section.field-name` of every leaf field of the config dataclass `config` (a
    nested dataclass is a section unless its dotted name is in `leaves`)."""
    flags = []
    for field in dataclasses.fields(config):
        name = prefix + field.name
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value) and name not in leaves:
            flags += leaf_flags(value, name + ".", leaves)
        else:
            flags.append("--" + name.replace("_", "-"))
    return flags


def help_text(parse, capsys, monkeypatch, argv=()) -> str:
    """The `--help` output of `parse(argv + ["--help"])`, whitespace collapsed; checks it
    exits with status 0."""
    monkeypatch.setenv("COLUMNS", "240")
    with pytest.raises(SystemExit) as exit_info:
        parse([*argv, "--help"])
    assert exit_info.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def assert_help_lists_every_field(parse, config, capsys, monkeypatch, argv=(),
                                  leaves: frozenset = frozenset()) -> str:
    """`--help` names a flag for every leaf field of `config`; returns the text."""
    text = help_text(parse, capsys, monkeypatch, argv)
    missing = [f for f in leaf_flags(config, leaves=leaves)
               if f"{f} " not in text and f"{f}," not in text]
    assert not missing, missing
    return text


def assert_exits_with_error(parse, argv, capsys, match: str) -> None:
    """`parse(argv)` exits with status 2 and an error message containing `match`."""
    with pytest.raises(SystemExit) as exit_info:
        parse(list(argv))
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert match in " ".join((captured.err + captured.out).split())


def assert_one_line_error(main, argv, capsys, flag: str) -> None:
    """`main(argv)` exits with status 2 and one stderr line that names `flag` (no traceback)."""
    with pytest.raises(SystemExit) as exit_info:
        main(list(argv))
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert flag in err and "Traceback" not in err, err
