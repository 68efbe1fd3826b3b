"""The results files of docs/results/: reading and validating them.

A results file is one JSON object of one of three kinds:
  eval            what `eval.loop.evaluate` writes as summary.json: {"summary": {"planner/N":
                  metrics.summarize output}, ...}; a run's summary.json can be copied in as
                  it is (the date and command are then "not recorded" until added);
  bench_collision {"results": [...]}, the records `eval.bench.bench_collision --out` writes;
  table           {"columns": [...], "rows": [[...], ...]}: a benchmark table as printed;
                  the card files of `eval.bench_all` (card*.json) are tables that also
                  carry `status` ("ok", "failed", "timed out", "skipped") and `error`.
Every kind may carry `measured_on` (YYYY-MM-DD), `device`, `command`, `commit` and
`source` (where transcribed numbers came from, or "measured ..." for numbers a run printed;
absent for a run's own output).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Mapping

from eval.loop.metrics import FAILURE_CAUSES, SUCCESS_TOLERANCES_M

RESULTS_DIR = Path("docs") / "results"  # results files, relative to the repository root
# Success-rate metrics of an eval summary, one per tolerance ([mean, std] in %).
SUCCESS_KEYS = tuple(f"success_rate_{round(t * 1000)}mm" for t in SUCCESS_TOLERANCES_M)
# Metrics of an eval summary stored as [mean, std].
PAIR_KEYS = (*SUCCESS_KEYS, "steps", "final_error_m", "steps_over_optimal", "optimal_length")
NOT_RECORDED = "not recorded"  # date or device of a file that does not say


class ReportError(ValueError):
    """A results file or a doc that cannot be rendered; the message names the file."""


@dataclasses.dataclass(frozen=True)
class ResultFile:
    """One file of docs/results/, validated."""

    name: str  # file name without .json
    kind: str  # "eval", "bench_collision" or "table"
    measured_on: str  # date the run finished, YYYY-MM-DD (NOT_RECORDED when absent)
    device: str  # where it ran, e.g. "one NVIDIA H200", "2-core CPU"
    command: str  # the command that produced it ("" when not recorded)
    source: str  # where transcribed numbers came from ("": the run's own output)
    data: Mapping  # the whole JSON object


def _fail(path: Path, problem: str):
    raise ReportError(f"{path}: {problem}")


def is_number(v) -> bool:
    """True for a finite int or float (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_eval(path: Path, summary) -> None:
    """Raises ReportError unless `summary` maps "planner/N" to metrics.summarize-like dicts."""
    if not isinstance(summary, dict) or not summary:
        _fail(path, '"summary" must be a non-empty object of settings ("planner/objects")')
    for setting, m in summary.items():
        where = f'setting "{setting}"'
        if not re.fullmatch(r"\w+/\d+", setting):
            _fail(path, f'{where}: a setting is named "planner/objects", e.g. "nerp/5"')
        if not isinstance(m, dict):
            _fail(path, f"{where} must be an object of metrics")
        if not (isinstance(m.get("episodes"), int) and m["episodes"] > 0):
            _fail(path, f'{where}: "episodes" must be a positive integer')
        if not (isinstance(m.get("seeds"), list) and m["seeds"]
                and all(isinstance(s, int) for s in m["seeds"])):
            _fail(path, f'{where}: "seeds" must be a non-empty list of integers')
        if SUCCESS_KEYS[0] not in m:
            _fail(path, f'{where}: "{SUCCESS_KEYS[0]}" is missing')
        for key in PAIR_KEYS:
            v = m.get(key, [None, None])
            if not (isinstance(v, list) and len(v) == 2
                    and all(x is None or is_number(x) for x in v)):
                _fail(path, f'{where}: "{key}" must be [mean, std] (numbers or null), got {v!r}')
        for key in ("failures", "rejections"):
            counts = m.get(key, {})
            if not (isinstance(counts, dict)
                    and all(isinstance(c, int) and c >= 0 for c in counts.values())):
                _fail(path, f'{where}: "{key}" must map names to counts')
        unknown = set(m.get("failures", {})) - set(FAILURE_CAUSES)
        if unknown:
            _fail(path, f"{where}: unknown failure causes {sorted(unknown)}")


def _check_table(path: Path, data: dict) -> None:
    """Raises ReportError unless `data` holds string columns and rows of that width."""
    columns, rows = data.get("columns"), data.get("rows")
    if not (isinstance(columns, list) and columns and all(isinstance(c, str) for c in columns)):
        _fail(path, '"columns" must be a non-empty list of strings')
    if not isinstance(rows, list) or not rows:
        _fail(path, '"rows" must be a non-empty list')
    for i, row in enumerate(rows):
        if not (isinstance(row, list) and len(row) == len(columns)
                and all(isinstance(c, str) for c in row)):
            _fail(path, f"row {i} must be a list of {len(columns)} strings")


def _check_collision(path: Path, records) -> None:
    """Raises ReportError unless `records` are eval.bench.bench_collision --out records."""
    needed = ("dataset", "preset", "pairs", "collision_accuracy", "collision_precision",
              "collision_recall")
    if not isinstance(records, list) or not records:
        _fail(path, '"results" must be a non-empty list of eval.bench.bench_collision records')
    for i, r in enumerate(records):
        missing = [k for k in needed if not isinstance(r, dict) or k not in r]
        if missing:
            _fail(path, f"record {i} lacks {missing}")


def load_result(path: Path) -> ResultFile:
    """Reads and validates one results file; a ReportError names the file and the problem."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as err:
        _fail(path, f"cannot be read ({err})")
    except json.JSONDecodeError as err:
        _fail(path, f"is not valid JSON ({err})")
    if not isinstance(data, dict):
        _fail(path, "must hold one JSON object")
    if "summary" in data:
        kind = "eval"
        _check_eval(path, data["summary"])
    elif "results" in data:
        kind = "bench_collision"
        _check_collision(path, data["results"])
    elif "columns" in data or "rows" in data:
        kind = "table"
        _check_table(path, data)
    else:
        _fail(path, 'holds none of "summary" (eval), "results" (bench_collision) or '
                    '"columns"/"rows" (table)')
    for key in ("measured_on", "device", "command", "commit", "source"):
        if data.get(key) is not None and not isinstance(data[key], str):
            _fail(path, f'"{key}" must be a string')
    date = data.get("measured_on")
    if date is not None and not re.fullmatch(r"\d{4}(-\d{2}(-\d{2})?)?", date):
        _fail(path, f'"measured_on" must be a date YYYY-MM-DD, got {date!r}')
    device = data.get("device") or data.get("summary_device") or NOT_RECORDED
    return ResultFile(name=Path(path).stem, kind=kind, measured_on=date or NOT_RECORDED,
                      device=device, command=data.get("command", ""),
                      source=data.get("source", ""), data=data)


def load_results(results_dir: Path) -> dict[str, ResultFile]:
    """Every *.json of `results_dir`, validated, by file name without .json."""
    return {p.stem: load_result(p) for p in sorted(Path(results_dir).glob("*.json"))}

