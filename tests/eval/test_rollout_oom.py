"""eval.rollout out of accelerator memory: one message naming the flags to lower."""

import pytest

from eval.loop import rollout


def _exhausted(config):
    raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 1.27GiB\n"
                       "more lines")


def test_out_of_memory_names_the_flags_to_lower(monkeypatch):
    monkeypatch.setattr(rollout, "evaluate", _exhausted)
    with pytest.raises(SystemExit) as exit_info:
        rollout.main(["--objects", "5", "--problems", "1", "--plan-batch", "4"])
    message = str(exit_info.value.code)
    assert "--plan-batch (now 4)" in message and "XLA_PYTHON_CLIENT_MEM_FRACTION" in message
    assert "more lines" not in message


def test_other_errors_are_not_hidden(monkeypatch):
    def broken(config):
        raise RuntimeError("something else")

    monkeypatch.setattr(rollout, "evaluate", broken)
    with pytest.raises(RuntimeError, match="something else"):
        rollout.main(["--objects", "5", "--problems", "1"])
