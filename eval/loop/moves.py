"""Where each executed move went: goal, near its own goal, onto a pending goal, storage,
re-move, nothing moved.

    python -m eval.loop.moves RESULTS_DIR [RESULTS_DIR ...]

reads `traces.jsonl` of each `eval.rollout` results directory, classifies every executed
move against its problem's goals, prints one table per directory (moves per class, per
planner and object count) and writes it to `moves.json` beside the traces.

A move is the object `moved[t]` going from `positions[t]` to `positions[t + 1]` (true
poses, m). Its class is the first that holds, in this order:

- `nothing_moved`: the object's centroid moved less than `still` (2 mm);
- `re_move`: the object was already at its goal (within `at_goal`, 5 mm) before the move;
- `goal`: it ends within `at_goal` of its goal;
- `near_goal`: it ends within `near` (2 cm) of its own goal, so it must move again;
- `pending_goal`: it ends within `blocking` (3 cm, in the table plane) of the goal of
  another object that is not at its goal after the move, which it now blocks;
- `storage`: anywhere else.

The two wasted kinds on packed tables are `near_goal` and `pending_goal`; `wasted` in the
summary is their share of all moves. With look-alike groups an object's goal is the
nearest goal of its group, and a goal of its own group is never "another object's".
Traces written before goals were recorded (no `goals` field) regenerate their problems
from the directory's `summary.json` (suite and split).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eval.loop.records import load_traces

MOVE_CLASSES = ("goal", "near_goal", "pending_goal", "storage", "re_move", "nothing_moved")
WASTED = ("near_goal", "pending_goal")  # the classes that spend the budget for nothing


@dataclass(frozen=True)
class MoveThresholds:
    """Distances (m) that separate the move classes."""

    at_goal: float = 0.005  # an object this close to its goal is at it (the success tolerance)
    near: float = 0.02  # a move ending this close to its own goal (but not at it) is near_goal
    blocking: float = 0.03  # xy distance to another object's pending goal that blocks it
    still: float = 0.002  # a centroid that moves less than this was not moved

    def __post_init__(self):
        for name in ("at_goal", "near", "blocking", "still"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"MoveThresholds.{name} must be >= 0, got {getattr(self, name)}")
        if self.near < self.at_goal:
            raise ValueError("MoveThresholds.near must be >= at_goal")


def classify_moves(positions, moved, goals, groups=None,
                   thresholds: MoveThresholds = MoveThresholds()) -> list[str]:
    """The class (`MOVE_CLASSES`) of each executed move of one episode.

    Args:
      positions: f[T+1,n,3] true positions (m) at the start and after each move.
      moved: int[T] the object moved at each step.
      goals: f[n,3] target positions (m).
      groups: int[n] look-alike groups (None: every object its own).
    """
    positions = np.asarray(positions, float)
    goals = np.asarray(goals, float)
    moved = np.asarray(moved, int).reshape(-1)
    n = goals.shape[0]
    if goals.ndim != 2 or goals.shape[1] != 3:
        raise ValueError(f"goals must have shape [n, 3], got {goals.shape}")
    if positions.ndim != 3 or positions.shape[1:] != (n, 3):
        raise ValueError(f"positions must have shape [T+1, {n}, 3], got {positions.shape}")
    if positions.shape[0] != moved.shape[0] + 1:
        raise ValueError(f"positions has {positions.shape[0]} frames for {moved.shape[0]} "
                         f"moves; it needs one more frame than moves")
    if moved.size and (moved.min() < 0 or moved.max() >= n):
        raise ValueError(f"moved holds an object index outside [0, {n})")
    groups = np.arange(n) if groups is None else np.asarray(groups).reshape(-1)
    if groups.shape != (n,):
        raise ValueError(f"groups must have shape ({n},), got {groups.shape}")
    same = groups[:, None] == groups[None, :]  # object i may fill goal j
    t = thresholds
    classes = []
    for step, obj in enumerate(moved):  # an episode has at most 2N moves: plain numpy
        before, after = positions[step], positions[step + 1]
        own_before = np.linalg.norm(before[obj] - goals[same[obj]], axis=-1).min()
        own_after = np.linalg.norm(after[obj] - goals[same[obj]], axis=-1).min()
        dist = np.linalg.norm(after[:, None] - goals[None], axis=-1)  # object, goal
        goal_filled = np.where(same, dist, np.inf).min(axis=0) <= t.at_goal
        xy = np.linalg.norm(after[obj, :2] - goals[:, :2], axis=-1)
        blocks = (~same[obj]) & ~goal_filled & (xy <= t.blocking)
        if np.linalg.norm(after[obj] - before[obj]) < t.still:
            classes.append("nothing_moved")
        elif own_before <= t.at_goal:
            classes.append("re_move")
        elif own_after <= t.at_goal:
            classes.append("goal")
        elif own_after <= t.near:
            classes.append("near_goal")
        elif blocks.any():
            classes.append("pending_goal")
        else:
            classes.append("storage")
    return classes


def count_classes(classes) -> dict:
    """{class: count} over `MOVE_CLASSES`, plus `moves` and `wasted` (share of WASTED)."""
    counts = {c: 0 for c in MOVE_CLASSES}
    for c in classes:
        counts[c] += 1
    total = sum(counts.values())
    counts["moves"] = total
    counts["wasted"] = sum(counts[c] for c in WASTED) / total if total else 0.0
    return counts


def _problem_goals(record: dict, summary: dict):
    """(goals f[n,3], groups int[n]) of a trace record: its own fields, else the problem
    regenerated from the results directory's suite and split."""
    if "goals" in record:
        return np.asarray(record["goals"], float), record.get("groups")
    from envs.world import suites

    config = summary.get("config", {})
    problem = suites.make_problems(config.get("suite", "paper"), record["seed"], 1,
                                   record["num_objects"], record["problem_id"],
                                   record.get("split", config.get("split", "test")))[0]
    return problem.goal_pos, problem.groups


def classify_dir(results_dir, thresholds: MoveThresholds = MoveThresholds(),
                 select=None) -> dict:
    """{"planner/objects": counts} (`count_classes`) over every episode of the directory's
    traces.jsonl (those whose key (planner, objects, seed, problem_id) passes `select`,
    None: all), plus the thresholds used, under "thresholds"."""
    results_dir = Path(results_dir)
    path = results_dir / "traces.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no traces.jsonl (is this an eval.rollout "
                                f"results directory?)")
    summary_path = results_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    by_setting: dict = {}
    for key, record in sorted(load_traces(path).items()):
        if select is not None and not select(key):
            continue
        planner, n = key[0], key[1]
        goals, groups = _problem_goals(record, summary)
        by_setting.setdefault(f"{planner}/{n}", []).extend(classify_moves(
            record["positions"], record["moved"], goals, groups, thresholds))
    out = {key: count_classes(v) for key, v in by_setting.items()}
    out["thresholds"] = thresholds.__dict__.copy()
    return out


def format_moves(result: dict, title: str = "Moves by class") -> str:
    """A text table of `classify_dir`'s result: moves per class and the wasted share."""
    head = ["setting", "moves", *MOVE_CLASSES, "wasted"]
    rows = [[key, str(c["moves"]), *(str(c[k]) for k in MOVE_CLASSES), f"{100 * c['wasted']:.0f} %"]
            for key, c in result.items() if key != "thresholds"]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "  ".join(x.ljust(w) for x, w in zip(r, widths))  # noqa: E731
    return "\n".join([title, line(head), *(line(r) for r in rows)])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.loop.moves", description=__doc__.split(
        "\n\n")[0])
    parser.add_argument("results_dirs", nargs="+", metavar="RESULTS_DIR",
                        help="eval.rollout output directories (each with traces.jsonl)")
    args = parser.parse_args(argv)
    for d in args.results_dirs:
        try:
            result = classify_dir(d)
        except (FileNotFoundError, ValueError, KeyError) as err:
            print(f"eval.loop.moves: {err}", file=sys.stderr)
            return 2
        (Path(d) / "moves.json").write_text(json.dumps(result, indent=2) + "\n")
        print(format_moves(result, f"Moves by class: {d}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
