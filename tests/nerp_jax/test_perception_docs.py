"""docs/perception.md "On your robot": the snippet runs on the shipped example frames."""

import contextlib
import dataclasses
import io
import re
from pathlib import Path

import numpy as np
import pytest

import nerp_jax
from nerp_jax import checkpoint
from tests.train import synthetic

ROOT = Path(__file__).resolve().parents[2]


def robot_snippet() -> str:
    """The first python block after the "On your robot" heading."""
    text = (ROOT / "docs" / "perception.md").read_text()
    section = text[text.index("## On your robot"):]
    return re.search(r"```python\n(.*?)```", section, re.S)[1]


def test_snippet_is_about_twenty_lines():
    lines = [line for line in robot_snippet().splitlines() if line.strip()]
    assert len(lines) <= 26


def test_example_file_is_small_and_realsense_like():
    path = ROOT / "docs" / "examples" / "rgbd_frames.npz"
    assert path.stat().st_size < 300_000
    frames = np.load(path)
    assert frames["current_depth"].dtype == np.uint16 and frames["current_depth"].shape == (480, 640)
    assert frames["current_labels"].dtype == np.uint8 and float(frames["depth_scale"]) == 0.00025


def run_snippet(monkeypatch, plan_config: str, params: bool = True) -> str:
    """What the snippet prints, with a small random model (the shipped one's planner
    compiles for minutes; params=False: no parameters at all) and `plan_config` as its
    PlanConfig."""
    model = dataclasses.replace(synthetic.TINY_MODEL, max_objects=8)
    from train.main import initial_params

    monkeypatch.setattr(checkpoint, "load_model", lambda path=None: (
        initial_params(0, model) if params else None, model))
    monkeypatch.chdir(ROOT)
    code = robot_snippet().replace("nerp_jax.PlanConfig.cpu(model=model_config)", plan_config)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "docs/perception.md", "exec"), {"__name__": "snippet"})
    printed = out.getvalue()
    kept = [int(x) for x in re.search(r"points kept per object: \[([\d ]+)\]", printed)[1].split()]
    assert len(kept) == 5 and min(kept) > 500  # 640x480: hundreds of pixels per object
    return printed


def test_snippet_reaches_the_planner_with_valid_inputs(monkeypatch):
    # The planner itself is replaced by its input checks and a fixed answer: the path
    # from frames to plan inputs is what runs here, in seconds.
    from nerp_jax import planner, validate

    def checked_plan(params, current, target, key, config, workspace=None):
        validate.check_observation_pair(current, target, config.sizes.max_objects, aligned=False)
        validate.check_workspace(workspace, None)
        return nerp_jax.PlanResult(*([np.int32(2), np.full(3, 0.1, np.float32)]
                                     + [None] * 9))

    monkeypatch.setattr(planner, "plan", checked_plan)
    printed = run_snippet(monkeypatch, "nerp_jax.PlanConfig.cpu(model=model_config)",
                          params=False)
    assert "move label 3 by [0.1 0.1 0.1] m" in printed, printed


@pytest.mark.slow
def test_snippet_plans_the_example(monkeypatch):
    printed = run_snippet(monkeypatch, "nerp_jax.PlanConfig.cpu(model=model_config, "
                          "n_rollouts=1, num_candidates=4, pair_budget=4, horizon_mode='K+1')")
    assert re.search(r"move label [1-5] by \[", printed), printed
