"""eval.loop.moves on hand-made traces: every class, look-alike groups, the CLI and bad input."""

import json

import numpy as np
import pytest

from eval.loop import moves

GOALS = np.array([[0.40, 0.00, 0.40], [0.50, 0.10, 0.40], [0.60, -0.10, 0.40]])
START = np.array([[0.30, 0.20, 0.40], [0.40, 0.00, 0.40], [0.60, -0.10, 0.40]])


def _episode():
    """Object 1 sits on object 0's goal; object 2 starts at its own goal."""
    frames = [START.copy()]

    def move(obj, to):
        frame = frames[-1].copy()
        frame[obj] = to
        frames.append(frame)

    move(0, [0.41, 0.01, 0.40])  # 1.4 cm from its goal: near_goal
    move(0, [0.30, 0.25, 0.40])  # out of the way
    move(1, [0.41, 0.01, 0.40])  # parked 1.4 cm from object 0's pending goal
    move(1, [0.20, 0.30, 0.40])  # storage
    move(1, [0.2005, 0.3005, 0.40])  # nudged 0.7 mm: nothing moved
    move(0, GOALS[0] + [0.003, 0.0, 0.0])  # within 5 mm: goal
    move(2, [0.70, 0.20, 0.40])  # object 2 was at its goal: re_move
    return np.stack(frames), [0, 0, 1, 1, 1, 0, 2]


def test_every_class_on_a_hand_made_trace():
    positions, moved = _episode()
    got = moves.classify_moves(positions, moved, GOALS)
    assert got == ["near_goal", "storage", "pending_goal", "storage", "nothing_moved", "goal",
                   "re_move"]
    counts = moves.count_classes(got)
    assert counts["moves"] == 7 and counts["storage"] == 2
    assert counts["wasted"] == pytest.approx(2 / 7)


def test_a_filled_goal_is_not_pending():
    """Parking next to another object's goal that is already filled blocks nothing."""
    start = np.array([[0.40, 0.00, 0.40], [0.30, 0.30, 0.40]])  # object 0 at its goal
    goals = np.array([[0.40, 0.00, 0.40], [0.70, 0.30, 0.40]])
    after = start.copy()
    after[1] = [0.42, 0.0, 0.40]  # 2 cm from object 0's (filled) goal
    assert moves.classify_moves(np.stack([start, after]), [1], goals) == ["storage"]


def test_lookalikes_fill_any_goal_of_their_group():
    """Two identical objects: either goal is each one's own."""
    start = np.array([[0.30, 0.30, 0.40], [0.30, -0.30, 0.40]])
    goals = np.array([[0.40, 0.00, 0.40], [0.50, 0.00, 0.40]])
    after = start.copy()
    after[0] = goals[1]
    positions = np.stack([start, after])
    assert moves.classify_moves(positions, [0], goals, groups=[0, 0]) == ["goal"]
    assert moves.classify_moves(positions, [0], goals) == ["pending_goal"]


def test_bad_traces_are_refused():
    positions, moved = _episode()
    with pytest.raises(ValueError, match="one more frame"):
        moves.classify_moves(positions[:-1], moved, GOALS)
    with pytest.raises(ValueError, match="object index"):
        moves.classify_moves(positions, [5] * len(moved), GOALS)
    with pytest.raises(ValueError, match="near must be"):
        moves.MoveThresholds(near=0.001)


def test_cli_writes_moves_json(tmp_path, capsys):
    positions, moved = _episode()
    record = {"planner": "nerp", "seed": 0, "problem_id": 0, "num_objects": 3,
              "split": "test", "moved": moved, "events": ["moved"] * len(moved),
              "positions": positions.tolist(), "goals": GOALS.tolist(), "groups": [0, 1, 2]}
    (tmp_path / "traces.jsonl").write_text(json.dumps(record) + "\n")
    assert moves.main([str(tmp_path)]) == 0
    written = json.loads((tmp_path / "moves.json").read_text())
    assert written["nerp/3"]["pending_goal"] == 1 and written["nerp/3"]["moves"] == 7
    assert "pending_goal" in capsys.readouterr().out
    assert moves.main([str(tmp_path / "missing")]) == 2
    assert "no traces.jsonl" in capsys.readouterr().err
