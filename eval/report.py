"""`python -m eval.report`: regenerates the results tables of the docs from docs/results/*.json.

A generated block of README.md or docs/*.md lies between two marker comments,

    <!-- results:NAME -->
    ...table written by this module...
    <!-- /results:NAME -->

where NAME is a key of `BLOCKS`. Each block is rendered from files under docs/results/,
and names each file it used with its date and device below the table. `--check` changes
nothing and exits 1 naming every stale block (the docs no longer match the files).

A results file is one JSON object of one of three kinds:
  eval            what `eval.evaluate` writes as summary.json: {"summary": {"planner/N":
                  metrics.summarize output}, ...}; a run's summary.json can be copied in as
                  it is (the date and command are then "not recorded" until added);
  bench_collision {"results": [...]}, the records `eval.bench_collision --out` writes;
  table           {"columns": [...], "rows": [[...], ...]}: a benchmark table as printed;
                  the card files of `eval.bench_all` (card*.json) are tables that also
                  carry `status` ("ok", "failed", "timed out", "skipped") and `error`.
Every kind may carry `measured_on` (YYYY-MM-DD), `device`, `command`, `commit` and
`source` (where transcribed numbers came from, or "measured ..." for numbers a run printed;
absent for a run's own output).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
from pathlib import Path
from typing import Mapping, Sequence

from eval.metrics import FAILURE_CAUSES, SUCCESS_TOLERANCES_M

RESULTS_DIR = Path("docs") / "results"  # results files, relative to the repository root
DOC_PATTERNS = ("README.md", "docs/*.md")  # Markdown files that may hold generated blocks
# A marker is a line of its own; the same text inside a sentence is not one.
BLOCK = re.compile(r"^(<!-- results:(?P<name>[\w-]+) -->\n)(?P<body>.*?)"
                   r"^(<!-- /results:(?P=name) -->)$", re.S | re.M)
OPENING = re.compile(r"^<!-- results:([\w-]+) -->$", re.M)
SUCCESS_KEYS = tuple(f"success_rate_{round(t * 1000)}mm" for t in SUCCESS_TOLERANCES_M)
PAIR_KEYS = (*SUCCESS_KEYS, "steps", "final_error_m", "steps_over_optimal", "optimal_length")
NOT_RECORDED = "not recorded"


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


# ----------------------------------------------------------------------------- loading


def _fail(path: Path, problem: str):
    raise ReportError(f"{path}: {problem}")


def _is_number(v) -> bool:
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
                    and all(x is None or _is_number(x) for x in v)):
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
    """Raises ReportError unless `records` are eval.bench_collision --out records."""
    needed = ("dataset", "preset", "pairs", "collision_accuracy", "collision_precision",
              "collision_recall")
    if not isinstance(records, list) or not records:
        _fail(path, '"results" must be a non-empty list of eval.bench_collision records')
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


# ----------------------------------------------------------------------------- formatting


def _trim(value: float, digits: int) -> str:
    """`value` rounded to `digits` decimals, trailing zeros dropped (99.30 -> 99.3)."""
    text = f"{value:.{digits}f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def percent_digits(episodes: int) -> int:
    """Decimals a success rate over `episodes` episodes resolves (100 -> 0, 1500 -> 2)."""
    return max(0, math.ceil(math.log10(episodes / 100))) if episodes > 100 else 0


def format_rate(pair, episodes: int, with_std: bool) -> str:
    """A success rate [mean, std] (%) as "97.1 +- 0.5 %" ("-" when not recorded)."""
    mean, std = pair
    if mean is None:
        return "-"
    digits = percent_digits(episodes)
    text = _trim(mean, digits)
    if with_std and std:  # a spread of 0 (every seed the same) or unknown is not shown
        text += f" +- {_trim(std, max(digits, 1))}"
    return text + " %"


def _mean(metrics: Mapping, key: str, digits: int = 2) -> str:
    """The mean of a [mean, std] metric with fixed decimals ("-" when not recorded)."""
    mean = metrics.get(key, [None, None])[0]
    return "-" if mean is None else f"{mean:.{digits}f}"


def format_failures(failures: Mapping[str, int]) -> str:
    """Failure counts by cause as "7 no_collision_free_placement, 3 wrong_object_matching"."""
    parts = [f"{failures[c]} {c}" for c in FAILURE_CAUSES if failures.get(c)]
    return ", ".join(parts) if parts else "none"


def format_rejections(rejections: Mapping[str, int] | None) -> str:
    """Rejected placements and executions by reason, most first ("-" when not recorded)."""
    if rejections is None:
        return "-"
    parts = [f"{n} {r}" for r, n in sorted(rejections.items(), key=lambda x: (-x[1], x[0])) if n]
    return ", ".join(parts) if parts else "none"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub Markdown table (header row, rule, one line per row)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def sources_line(files: Sequence[ResultFile]) -> str:
    """The line below a table naming each results file with its date and device."""
    parts = []
    for f in files:
        note = f"`{RESULTS_DIR.as_posix()}/{f.name}.json` ({f.measured_on}, {f.device}"
        transcribed = bool(f.source) and not f.source.startswith("measured")
        parts.append(note + ("; transcribed)" if transcribed else ")"))
    return "Source: " + "; ".join(parts) + "."


# ----------------------------------------------------------------------------- blocks


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of an eval table: a setting of one results file."""

    label: str  # first cell
    file: str  # results file name without .json
    setting: str  # key of its "summary", "planner/objects"
    paper: str = ""  # setting of the paper's numbers (file "paper") to show beside it


def _setting(files: Mapping[str, ResultFile], name: str, setting: str) -> Mapping:
    """The metrics of `setting` in results file `name` (a ReportError if absent)."""
    if name not in files:
        raise ReportError(f"{RESULTS_DIR / (name + '.json')}: missing (a table reads it)")
    f = files[name]
    if f.kind != "eval" or setting not in f.data["summary"]:
        raise ReportError(f"{RESULTS_DIR / (name + '.json')}: has no setting {setting!r}")
    return f.data["summary"][setting]


def _paper_cell(files: Mapping[str, ResultFile], row: Row) -> str:
    """The paper's success rate and steps for `row` ("" when it reports none)."""
    if not row.paper:
        return ""
    m = _setting(files, "paper", row.paper)
    return f"{m[SUCCESS_KEYS[0]][0]:.2f} %, {_mean(m, 'steps')}"


def _problems(m: Mapping) -> str:
    """Seeds x problems per seed, e.g. "3 x 500"."""
    seeds = len(m["seeds"])
    return f"{seeds} x {m['episodes'] // seeds}" if seeds > 1 else str(m["episodes"])


def _rate(i: int, with_std: bool):
    return lambda m, f: format_rate(m.get(SUCCESS_KEYS[i], [None, None]), m["episodes"],
                                    with_std and len(m["seeds"]) > 1)


def _per_seed(m: Mapping, f: ResultFile) -> str:
    """Success at 5 mm per seed (an optional field of transcribed files)."""
    values = m.get("success_rate_5mm_per_seed")
    if not values:
        return "-"
    digits = percent_digits(m["episodes"] // len(m["seeds"]))
    return " / ".join(_trim(v, digits) for v in values) + " %"


def _seconds(key: str):
    return lambda m, f: "-" if m.get(key) is None else f"{m[key]:.3g}"


EVAL_COLUMNS = {  # column name -> (header, cell(metrics, results file))
    "objects": ("objects", None),  # filled from the setting name
    "problems": ("problems", lambda m, f: _problems(m)),
    "per_seed": ("success 5 mm per seed", _per_seed),
    "success": ("success 5 mm", _rate(0, True)),
    "success_10mm": ("1 cm", _rate(1, True)),
    "success_20mm": ("2 cm", _rate(2, True)),
    "steps": ("steps (successes)", lambda m, f: _mean(m, "steps")),
    "optimal": ("steps / optimal", lambda m, f: _mean(m, "steps_over_optimal")),
    "s_per_step": ("plan s per step", _seconds("plan_time_per_step_s")),
    "s_per_episode": ("s per episode", _seconds("wall_time_per_episode_s")),
    "failures": ("failures", lambda m, f: format_failures(m.get("failures", {}))),
    "rejections": ("rejected actions", lambda m, f: format_rejections(m.get("rejections"))),
    "device": ("device", lambda m, f: f.device),
    "paper": ("paper (success, steps)", None),  # filled from the paper's numbers
}


@dataclasses.dataclass(frozen=True)
class EvalTable:
    """A table of closed-loop results: one row per (results file, setting)."""

    rows: tuple[Row, ...]  # the rows, top-down
    columns: tuple[str, ...]  # keys of EVAL_COLUMNS after the label column
    label: str = "planner"  # header of the label column

    def files(self) -> tuple[str, ...]:
        """Results files it reads (the paper's numbers first when shown)."""
        names = (["paper"] if any(r.paper for r in self.rows) else []) + [r.file for r in self.rows]
        return tuple(dict.fromkeys(names))

    def render(self, files: Mapping[str, ResultFile]) -> str:
        """The Markdown table and its source line."""
        body = []
        for row in self.rows:
            m, f = _setting(files, row.file, row.setting), files[row.file]
            cells = [row.label]
            for column in self.columns:
                if column == "objects":
                    cells.append(row.setting.split("/")[1])
                elif column == "paper":
                    cells.append(_paper_cell(files, row))
                else:
                    cells.append(EVAL_COLUMNS[column][1](m, f))
            body.append(cells)
        header = [self.label, *(EVAL_COLUMNS[c][0] for c in self.columns)]
        used = [files[n] for n in self.files()]
        return markdown_table(header, body) + "\n\n" + sources_line(used)


@dataclasses.dataclass(frozen=True)
class CopyTable:
    """A results file of kind "table", shown as it is."""

    file: str  # results file name without .json

    def files(self) -> tuple[str, ...]:
        """Results files it reads."""
        return (self.file,)

    def render(self, files: Mapping[str, ResultFile]) -> str:
        """The Markdown table and its source line."""
        f = _file_of_kind(files, self.file, "table")
        return markdown_table(f.data["columns"], f.data["rows"]) + "\n\n" + sources_line([f])


@dataclasses.dataclass(frozen=True)
class CollisionTable:
    """u_xi metrics per (dataset, preset) from an eval.bench_collision results file."""

    file: str  # results file name without .json
    labels: tuple[tuple[str, str], ...]  # (dataset path as recorded, label shown), in order

    def files(self) -> tuple[str, ...]:
        """Results files it reads."""
        return (self.file,)

    def render(self, files: Mapping[str, ResultFile]) -> str:
        """The Markdown table and its source line."""
        f = _file_of_kind(files, self.file, "bench_collision")
        label = dict(self.labels)
        records = sorted((r for r in f.data["results"] if r["dataset"] in label),
                         key=lambda r: [d for d, _ in self.labels].index(r["dataset"]))
        body = [[label[r["dataset"]], r["preset"], f"{r['pairs']:,}",
                 _optional_percent(r.get("collide_rate")), _optional_percent(r.get("near_rate")),
                 *(f"{r[k]:.3f}" for k in ("collision_accuracy", "collision_precision",
                                            "collision_recall")),
                 f"{_optional_3(r.get('collision_accuracy_near'))} / "
                 f"{_optional_3(r.get('collision_accuracy_far'))}"] for r in records]
        header = ["pairs", "preset", "count", "colliding", "within 5 mm", "accuracy",
                  "precision", "recall", "accuracy within 5 mm / farther"]
        return markdown_table(header, body) + "\n\n" + sources_line([f])


@dataclasses.dataclass(frozen=True)
class CardTable:
    """A table of `eval.bench_all`'s card: a results file of kind "table" that may not
    exist yet (no run has written it); a part that did not finish says so below it."""

    file: str  # results file name without .json

    def files(self) -> tuple[str, ...]:
        """Results files it needs: none (an absent card file renders as not measured)."""
        return ()

    def render(self, files: Mapping[str, ResultFile]) -> str:
        """The Markdown table, its status and its source line, or a line saying that no
        run has written the file."""
        path = f"{RESULTS_DIR.as_posix()}/{self.file}.json"
        if self.file not in files:
            return f"Not measured yet: `python -m eval.bench_all` writes `{path}`."
        f = _file_of_kind(files, self.file, "table")
        rows = [[_cell(c) for c in row] for row in f.data["rows"]]
        lines = [markdown_table(f.data["columns"], rows)]
        status = f.data.get("status", "ok")
        if status != "ok":
            error = " ".join(str(f.data.get("error", "")).split())
            lines.append(f"\nPart {status}" + (f": {error}" if error else "") + ".")
        elif f.data.get("size") == "smoke":
            lines.append("\nSmoke size (tiny batches and problem counts), not the card's.")
        return "\n".join(lines) + "\n\n" + sources_line([f])


@dataclasses.dataclass(frozen=True)
class CardSummary:
    """One row per part of `eval.bench_all`'s card, from the part files present (which
    several runs may have written: each row says when and at what size), below a line
    naming the card and the last date."""

    parts: tuple[tuple[str, str], ...]  # (results file name without .json, part name), in order

    def files(self) -> tuple[str, ...]:
        """Results files it needs: none (a part without a file renders as not measured)."""
        return ()

    def render(self, files: Mapping[str, ResultFile]) -> str:
        """The card line, the Markdown table and its source line."""
        present = [files[n] for n, _ in self.parts if n in files]
        if not present:
            return "Not measured yet: `python -m eval.bench_all` writes `docs/results/card_*.json`."
        for f in present:
            _file_of_kind(files, f.name, "table")
        cards = sorted({str(f.data.get("card") or f.device) for f in present})
        devices = sorted({f.device for f in present})
        last = max(f.measured_on for f in present)
        body = []
        for name, part in self.parts:
            f = files.get(name)
            if f is None:
                body.append([part, "not measured", "", "", "", "", ""])
                continue
            status = str(f.data.get("status", "ok"))
            detail = f.data.get("error") if status != "ok" else f.data.get("detail")
            body.append([part, status, _seconds_cell(f.data.get("seconds")),
                         _seconds_cell(f.data.get("limit_s")), f.measured_on,
                         str(f.data.get("size", "")), _cell(" ".join(str(detail or "").split()))])
        header = ["part", "status", "seconds", "limit s", "measured", "size", "detail"]
        return (f"Card: **{' / '.join(cards)}** ({'; '.join(devices)}), last measured {last}.\n\n"
                + markdown_table(header, body) + "\n\n" + sources_line(present))


def _cell(text) -> str:
    """A table cell's text, its pipes escaped."""
    return str(text).replace("|", "\\|")


def _seconds_cell(value) -> str:
    return "" if not _is_number(value) or not value else f"{value:.0f}"


def _optional_percent(value) -> str:
    return "-" if value is None else f"{100 * value:.0f} %"


def _optional_3(value) -> str:
    return "-" if value is None else f"{value:.3f}"


def _file_of_kind(files: Mapping[str, ResultFile], name: str, kind: str) -> ResultFile:
    """Results file `name`, which must be of `kind` (a ReportError otherwise)."""
    path = RESULTS_DIR / (name + ".json")
    if name not in files:
        raise ReportError(f"{path}: missing (a table reads it)")
    if files[name].kind != kind:
        raise ReportError(f"{path}: is of kind {files[name].kind!r}, the table needs {kind!r}")
    return files[name]


_RESULT_COLUMNS = ("problems", "success", "success_10mm", "success_20mm", "steps", "optimal")

BLOCKS = {  # marker name -> the table generated between its markers
    "headline": EvalTable(
        rows=(Row("NeRP (`gpu` preset)", "nerp_gpu_3x500_256x192", "nerp/5", "nerp/5"),
              Row("model-based expert", "expert_3x500_256x192", "expert/5", "expert/5"),
              Row("NeRP (`gpu` preset)", "nerp_gpu_3x500_256x192", "nerp/8", "nerp/8"),
              Row("model-based expert", "expert_3x500_256x192", "expert/8")),
        columns=("objects", *_RESULT_COLUMNS, "paper")),
    "nerp-per-seed": EvalTable(
        rows=(Row("NeRP", "nerp_gpu_3x500_256x192", "nerp/5"),
              Row("NeRP", "nerp_gpu_3x500_256x192", "nerp/8")),
        columns=("objects", "per_seed", "success", "failures", "s_per_step")),
    "planners-5": EvalTable(
        rows=(Row("NeRP (`gpu` preset)", "nerp_gpu_3x500_256x192", "nerp/5", "nerp/5"),
              Row("model-based expert", "expert_3x500_256x192", "expert/5", "expert/5"),
              Row("classical heuristic (parallelized)", "heuristic_cpu_100_256x192",
                  "heuristic/5", "heuristic/5"),
              Row("classical random (parallelized)", "random_cpu_100_256x192", "random/5",
                  "random/5")),
        columns=("problems", "success", "steps", "optimal", "failures", "device", "paper")),
    "panda": EvalTable(
        rows=(Row("Panda, avoiding an object whose execution moved nothing (default)",
                  "nerp_panda_c_100_256x192_avoid", "nerp/5"),
              Row("Panda, `--loop.no-avoid-failed-objects`", "nerp_panda_c_100_256x192_replan",
                  "nerp/5")),
        columns=("success", "success_10mm", "success_20mm", "steps", "optimal",
                 "s_per_episode"),
        label="executor"),
    "panda-suites": EvalTable(
        rows=(Row("paper 5: NeRP, teleport", "paper5_teleport_c_4", "nerp/5"),
              Row("paper 5: NeRP, Panda", "paper5_panda_c_4", "nerp/5"),
              Row("paper 5: expert, teleport", "paper5_teleport_c_4", "expert/5"),
              Row("small 2: NeRP, teleport", "small2_teleport_c_4", "nerp/2"),
              Row("small 2: NeRP, Panda", "small2_panda_c_4", "nerp/2"),
              Row("small 2: expert, teleport", "small2_teleport_c_4", "expert/2"),
              Row("dense 8: NeRP, teleport", "dense8_teleport_c_4", "nerp/8"),
              Row("dense 8: NeRP, Panda", "dense8_panda_c_4", "nerp/8"),
              Row("dense 8: expert, teleport", "dense8_teleport_c_4", "expert/8"),
              Row("real 5: NeRP, teleport", "real5_teleport_c_4", "nerp/5"),
              Row("real 5: NeRP, Panda", "real5_panda_c_4", "nerp/5"),
              Row("real 5: expert, teleport", "real5_teleport_c_4", "expert/5")),
        columns=("problems", "success", "success_10mm", "steps", "failures", "rejections"),
        label="suite: planner, executor"),
    "sweep": EvalTable(
        rows=tuple(Row(str(n), "nerp_cpu_sweep_8", f"nerp/{n}", f"nerp/{n}" if n <= 8 else "")
                   for n in range(3, 13)),
        columns=("success", "success_10mm", "success_20mm", "steps", "optimal", "s_per_step",
                 "paper"),
        label="objects"),
    "ablations": EvalTable(
        rows=(Row("NeRP", "ablations_cpu_50_nerp", "nerp/5", "nerp/5"),
              Row("w/o Dropout (deterministic pi_Omega)", "ablations_cpu_50",
                  "nerp_no_dropout/5", "nerp_no_dropout/5"),
              Row("w/o OS h_Phi (uniform over objects not at their goal)", "ablations_cpu_50",
                  "nerp_no_selector/5", "nerp_no_selector/5"),
              Row("w/o GS r_Psi (a random collision-free candidate)", "ablations_cpu_50",
                  "nerp_no_goal_net/5", "nerp_no_goal_net/5")),
        columns=("success", "success_10mm", "success_20mm", "steps", "optimal", "failures",
                 "paper")),
    "u-xi-queries": CollisionTable(
        file="u_xi_bench_cpu",
        labels=(("data/collision_test", "contact pairs"),
                ("data/problem_pairs_test", "planner's queries, 400 problems of 4-8 objects"))),
    "u-xi-bands": CopyTable("u_xi_bands_cpu"),
    "training": CopyTable("training_validation"),
    "training-suites": CopyTable("validation_suites"),
    "bench-plan": CopyTable("bench_plan_h100"),
    "bench-plan-cpu": CopyTable("bench_plan_cpu"),
    "bench-plan-batch-cpu": CopyTable("bench_plan_batch_cpu"),
    "first-call-cpu": CopyTable("first_call_cpu"),
    "quick-start-cpu": CopyTable("quick_start_cpu"),
    "bench-settle": CopyTable("bench_settle"),
    "bench-observe": CopyTable("bench_observe_cpu"),
    "executor-grip": CopyTable("executor_grip_cpu"),
    "expert-suites": CopyTable("expert_suites_cpu"),
    "card": CardSummary(tuple((f"card_{p}", p) for p in (
        "plan", "settle", "demos", "closed_loop", "gpu_tests"))),
    "card-plan": CardTable("card_plan"),
    "card-settle": CardTable("card_settle"),
    "card-demos": CardTable("card_demos"),
    "card-closed-loop": CardTable("card_closed_loop"),
    "card-gpu-tests": CardTable("card_gpu_tests"),
    "suites-planners": EvalTable(
        rows=tuple(Row(f"{suite} {n}: {label}", f"suites_planner_{suite}{n}_cpu", f"{p}/{n}")
                   for suite, n, planners in (("dense", 8, ("nerp",)),
                                              ("small", 2, ("nerp", "random")))
                   for p, label in (("nerp", "NeRP"), ("heuristic", "classical heuristic"),
                                    ("random", "classical random"))
                   if p in planners),
        columns=("problems", "success", "success_10mm", "steps", "optimal", "failures"),
        label="suite, objects: planner"),
}


# ----------------------------------------------------------------------------- regeneration


def doc_paths(root: Path) -> list[Path]:
    """The Markdown files that may hold generated blocks (README.md, docs/*.md)."""
    return sorted({p for pattern in DOC_PATTERNS for p in Path(root).glob(pattern)})


def render_doc(text: str, path: Path, files: Mapping[str, ResultFile]) -> tuple[str, list[str]]:
    """`text` with every generated block rendered again, and the names of blocks that changed."""
    opened = OPENING.findall(text)
    closed = [m["name"] for m in BLOCK.finditer(text)]
    if sorted(opened) != sorted(closed):
        unclosed = sorted(set(opened) - set(closed)) or opened
        raise ReportError(f"{path}: block results:{unclosed[0]} has no closing "
                          f"<!-- /results:{unclosed[0]} -->")
    changed: list[str] = []

    def replace(match: re.Match) -> str:
        name = match["name"]
        if name not in BLOCKS:
            raise ReportError(f"{path}: unknown block results:{name} (known: "
                              f"{', '.join(sorted(BLOCKS))})")
        body = BLOCKS[name].render(files) + "\n"
        if body != match["body"]:
            changed.append(name)
        return match[1] + body + match[4]

    return BLOCK.sub(replace, text), changed


def regenerate(root, check: bool = False) -> list[str]:
    """Renders every generated block of the docs under `root` from its docs/results files.

    Args:
      root: the repository root (holds README.md, docs/ and docs/results/).
      check: only compare; write nothing.

    Returns:
      "FILE: results:NAME" for every block that differed (and, unless `check`, was rewritten).

    Raises:
      ReportError naming the file, for a malformed results file, a missing one, an unknown
      block name or a block without its closing marker.
    """
    root = Path(root)
    files = load_results(root / RESULTS_DIR)
    stale = []
    for path in doc_paths(root):
        text = path.read_text()
        new, changed = render_doc(text, path.relative_to(root), files)
        stale += [f"{path.relative_to(root).as_posix()}: results:{name}" for name in changed]
        if changed and not check:
            path.write_text(new)
    return stale


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: regenerate (or with --check, verify) the docs' results tables."""
    p = argparse.ArgumentParser(prog="python -m eval.report", description=__doc__.split("\n")[0])
    p.add_argument("--root", default=str(Path(__file__).resolve().parents[1]),
                   help="repository root (default: the one holding this module)")
    p.add_argument("--check", action="store_true",
                   help="change nothing; exit 1 naming each block that differs from the files")
    a = p.parse_args(argv)
    try:
        stale = regenerate(a.root, check=a.check)
    except ReportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for block in stale:
        print(("stale: " if a.check else "regenerated: ") + block)
    return 1 if a.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
