"""Counts of a `pytest -q` run read from its output lines (the card's gpu_tests part)."""

from __future__ import annotations

import re

# "3 passed", "1 error", ... of a summary line
COUNT = re.compile(r"(\d+) (passed|failed|errors?|skipped|deselected|xfailed|xpassed)\b")
# "12 tests collected (520 deselected)" of a --collect-only run
COLLECTED = re.compile(r"(\d+)(?:/(\d+))? tests? collected(?: \((\d+) deselected\))?")
# a line of progress characters, "..F.s [ 30%]"
PROGRESS = re.compile(r"^([.FEsxX]+)\s*(\[\s*\d+%\])?$")
# the duration of a summary line, "in 12.5s"
ENDED = re.compile(r"\bin ([\d.]+)s\b")


def parse_pytest(lines) -> dict:
    """Counts of a pytest -q run from its output lines: its summary line, or where it
    was stopped before one, the progress characters printed so far."""
    counts = {"passed": 0, "failed": 0, "errors": 0, "skipped": 0, "deselected": 0}
    summary = next((ln.strip("= \n") for ln in reversed(lines)
                    if COUNT.search(ln) and ENDED.search(ln)), None)
    failed = [ln.split()[1] for ln in lines if ln.startswith(("FAILED ", "ERROR "))
              and len(ln.split()) > 1]
    if summary is not None:
        for number, word in COUNT.findall(summary):
            key = "errors" if word.startswith("error") else word
            if key in counts:
                counts[key] += int(number)
        seconds = float(ENDED.search(summary).group(1))
        return dict(counts, summary=summary, seconds=seconds, finished=True, failed_tests=failed)
    marks = "".join(m.group(1) for m in (PROGRESS.match(ln.strip()) for ln in lines) if m)
    counts.update(passed=marks.count("."), failed=marks.count("F"), errors=marks.count("E"),
                  skipped=marks.count("s"))
    return dict(counts, summary=None, seconds=None, finished=False, failed_tests=failed)
