"""The tables of the docs' generated blocks, rendered from results files (Markdown).

`EvalTable` shows closed-loop results (a row per results file and setting), `CopyTable` a
results file of kind "table" as it is, `CollisionTable` u_xi metrics of an
eval.bench.bench_collision file, `CardTable` and `CardSummary` the parts of `eval.bench_all`'s card.
Every table ends with a line naming each results file it read, with its date and device.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

from eval.loop.metrics import FAILURE_CAUSES
from eval.reports.results_files import RESULTS_DIR, SUCCESS_KEYS, ReportError, ResultFile, is_number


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


def format_moves(moves: Mapping | None) -> str:
    """Executed moves by class (`eval.loop.moves`) as "20 / 3 / 1 / 9 / 0 / 0 of 33"
    (goal / near goal / onto a pending goal / storage / re-move / nothing moved; "-"
    when not recorded)."""
    if not moves:
        return "-"
    from eval.loop.moves import MOVE_CLASSES

    return " / ".join(str(moves.get(c, 0)) for c in MOVE_CLASSES) + f" of {moves['moves']}"


def _wasted(metrics: Mapping) -> str:
    """The share of moves near their own goal or onto a pending goal ("-": not recorded)."""
    moves = metrics.get("moves")
    return "-" if not moves or not moves.get("moves") else f"{100 * moves['wasted']:.0f} %"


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


def _blocked(m: Mapping) -> str:
    """Executions refused as path_blocked or hand_blocked, per episode."""
    rejections = m.get("rejections")
    if rejections is None:
        return "-"
    blocked = rejections.get("path_blocked", 0) + rejections.get("hand_blocked", 0)
    return f"{blocked / m['episodes']:.2f}"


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
    "moves": ("moves: goal / near goal / on pending goal / storage / re-move / none",
              lambda m, f: format_moves(m.get("moves"))),
    "wasted": ("wasted moves", lambda m, f: _wasted(m)),
    "blocked": ("blocked per episode (path + hand)", lambda m, f: _blocked(m)),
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
    """u_xi metrics per (dataset, preset) from an eval.bench.bench_collision results file."""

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
    return "" if not is_number(value) or not value else f"{value:.0f}"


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

