"""Every eval entry point: tyro flags over its dataclass (envs.cli). No flags give exactly
the dataclass defaults, `--help` lists every field, unknown or malformed flags exit with
status 2 and a message."""

from __future__ import annotations

import pytest

from envs import cli
from eval.bench import bench_all, bench_collision, bench_executor, bench_expert, bench_first_call
from eval.bench import bench_networks, bench_observe, bench_plan, bench_settle
from eval.loop import rollout
from eval.loop.evaluate import EvalConfig
from tests.cli_checks import (assert_exits_with_error, assert_help_lists_every_field,
                              leaf_flags)

# (parse, config type, the flags a command line needs) of each bench
BENCHES = {
    "bench_all": (lambda argv: cli.parse(bench_all.CardConfig, argv, "a"), bench_all.CardConfig,
                  {}),
    "bench_collision": (bench_collision.parse_args, bench_collision.CollisionBench,
                        {"data": ("d",)}),
    "bench_executor": (bench_executor.parse_args, bench_executor.ExecutorBench, {}),
    "bench_first_call": (lambda argv: cli.parse(bench_first_call.FirstCallBench, argv, "f"),
                         bench_first_call.FirstCallBench, {}),
    "bench_networks": (lambda argv: cli.parse(bench_networks.NetworksBench, argv, "n"),
                       bench_networks.NetworksBench, {}),
    "bench_observe": (lambda argv: cli.parse(bench_observe.ObserveBench, argv, "o"),
                      bench_observe.ObserveBench, {}),
    "bench_plan": (lambda argv: cli.parse(bench_plan.PlanBench, argv, "p"),
                   bench_plan.PlanBench, {}),
    "bench_settle": (lambda argv: cli.parse(bench_settle.SettleBench, argv, "s"),
                     bench_settle.SettleBench, {}),
}


def _argv(required: dict) -> list[str]:
    return [x for name, values in required.items()
            for x in (f"--{name.replace('_', '-')}", *values)]


@pytest.mark.parametrize("name", sorted(BENCHES))
def test_bench_defaults_help_and_unknown_flags(name, capsys, monkeypatch):
    parse, config_type, required = BENCHES[name]
    argv = _argv(required)
    default = config_type(**required)
    assert parse(argv) == default
    assert_help_lists_every_field(parse, default, capsys, monkeypatch)
    assert_exits_with_error(parse, [*argv, "--no-such-flag", "1"], capsys, "--no-such-flag")


def test_bench_mains_reject_unknown_flags(capsys):
    for module in (bench_first_call, bench_networks, bench_observe, bench_plan, bench_settle):
        assert_exits_with_error(module.main, ["--bogus"], capsys, "--bogus")


def test_bench_flags_keep_their_spelling():
    assert bench_collision.parse_args(["--data", "a", "b", "--presets", "cpu,gpu",
                                       "--batch-size", "8", "--no-progress"]) == \
        bench_collision.CollisionBench(data=("a", "b"), presets=("cpu", "gpu"), batch_size=8,
                                       progress=False)
    parse = BENCHES["bench_networks"][0]
    assert parse(["--pairs", "1,1000", "--chunk", "4"]).pairs == (1, 1000)
    assert BENCHES["bench_plan"][0](["--no-reference", "--objects", "3", "5"]) == \
        bench_plan.PlanBench(reference=False, objects=(3, 5))
    config = bench_executor.parse_args(["--executor-config.lift-height", "0.06", "--physics", "mjx",
                                        "--batch", "8"])
    assert config.executor_config.lift_height == 0.06 and config.physics == "mjx"
    assert config.batch == 8


def test_the_executor_bench_has_one_physics_flag(capsys):
    """--physics decides the executions' physics; the nested backend is refused."""
    assert_exits_with_error(bench_executor.parse_args, ["--executor-config.backend", "mjx"],
                            capsys, "--physics")


def test_bench_values_are_checked(capsys):
    assert_exits_with_error(bench_collision.parse_args, ["--data", "d", "--presets", "fast"],
                            capsys, "presets")
    assert_exits_with_error(BENCHES["bench_settle"][0], ["--backends", "gpu"], capsys,
                            "backends")
    assert_exits_with_error(BENCHES["bench_observe"][0], ["--scenes", "0"], capsys, "scenes")
    assert_exits_with_error(BENCHES["bench_collision"][0], [], capsys, "--data")


def test_rollout_no_flags_give_the_eval_config_defaults():
    assert rollout.parse_args([]) == EvalConfig()


def test_rollout_help_lists_every_field(capsys, monkeypatch):
    text = assert_help_lists_every_field(rollout.parse_args, EvalConfig(), capsys, monkeypatch,
                                         leaves=frozenset({"loop.camera"}))
    for flag in ("--sweep", "--ablations", "--objects", "--camera WxH", "--plan-batch",
                 "--placement-fallbacks", "--no-progress", "--loop.no-avoid-failed-objects"):
        assert flag in text, flag
    assert "plan strips drawn per planner" in text  # a field's comment
    assert "(default: 128x96)" in text


def test_rollout_convenience_flags():
    config = rollout.parse_args(["--objects", "3", "5", "--planners", "nerp,expert",
                                 "--camera", "256x192", "--plan-batch", "4", "--horizon", "K+1",
                                 "--seeds", "3", "4", "--out", "o", "--no-progress"])
    assert config.object_counts == (3, 5) and config.planners == ("nerp", "expert")
    assert (config.loop.camera.width, config.loop.camera.height) == (256, 192)
    assert config.loop.plan_batch == 4 and config.loop.horizon_mode == "K+1"
    assert config.seeds == (3, 4) and config.output_dir() == "o" and not config.progress
    assert rollout.parse_args(["--planners", "nerp", "random"]).planners == ("nerp", "random")
    sweep = rollout.parse_args(["--sweep"])
    assert sweep.planners == ("nerp",) and sweep.object_counts == tuple(range(3, 13))
    assert rollout.parse_args(["--ablations"]).planners[1:] == (
        "nerp_no_dropout", "nerp_no_selector", "nerp_no_goal_net")


def test_rollout_bad_flags_are_rejected(capsys):
    parse = rollout.parse_args
    assert_exits_with_error(parse, ["--sweep", "--ablations"], capsys, "separate tables")
    assert_exits_with_error(parse, ["--planners", "oracle"], capsys, "unknown planners")
    assert_exits_with_error(parse, ["--objects", "13"], capsys, "object counts")
    assert_exits_with_error(parse, ["--first-seed", "1"], capsys, "--first-seed")
    assert_exits_with_error(parse, ["--plan-batch", "many"], capsys, "--plan-batch")
    assert_exits_with_error(parse, ["--camera", "256"], capsys, "WIDTHxHEIGHT")
    assert_exits_with_error(parse, ["--loop.executor", "robot"], capsys, "executor")


def test_every_eval_config_field_has_a_flag():
    assert "--loop.settle.max-steps" in leaf_flags(EvalConfig())


# A bad value of each eval entry point: (main, argv, the flag its one-line error names)
BAD_FLAGS = {
    "rollout checkpoint": (rollout.main, ["--checkpoint", "/no/such/model"], "--checkpoint"),
    "rollout seeds": (rollout.main, ["--seeds", "-1"], "--seeds"),
    "bench_collision data": (bench_collision.main, ["--data", "/no/such/data"], "--data"),
    "bench_collision checkpoint": (bench_collision.main, ["--data", ".", "--checkpoint",
                                                          "/no/such/model"], "--checkpoint"),
    "bench_executor": (bench_executor.main, ["--problems", "0"], "--problems"),
    "bench_executor seed": (bench_executor.main, ["--seed", "-1"], "--seed"),
    "bench_expert": (bench_expert.main, ["--seed", "-1"], "--seed"),
    "bench_first_call": (bench_first_call.main, ["--objects", "0"], "objects"),
    "bench_networks": (bench_networks.main, ["--reps", "0"], "--reps"),
    "bench_observe": (bench_observe.main, ["--scenes", "0"], "scenes"),
    "bench_plan": (bench_plan.main, ["--points", "0"], "--points"),
    "bench_settle": (bench_settle.main, ["--seed", "-1"], "--seed"),
}


@pytest.mark.parametrize("name", sorted(BAD_FLAGS))
def test_a_bad_flag_is_one_line_and_status_2(name, capsys):
    main, argv, flag = BAD_FLAGS[name]
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0], err


def test_rollout_missing_checkpoint_exits_without_a_traceback(tmp_path):
    """The command a user types: one line on stderr, status 2, before loading anything."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    done = subprocess.run([sys.executable, "-m", "eval.rollout", "--checkpoint",
                           str(tmp_path / "missing")], cwd=root, capture_output=True,
                          text=True, timeout=300)
    lines = [line for line in done.stderr.splitlines() if "cpu_aot_loader" not in line]
    assert done.returncode == 2 and len(lines) == 1 and "--checkpoint" in lines[0], lines


def test_a_damaged_checkpoint_is_one_line_naming_the_file(tmp_path, capsys):
    """A model directory whose params file changed since export: one line naming the file
    (its SHA-256 no longer matches), status 2, before any evaluation."""
    import shutil
    from pathlib import Path

    import nerp_jax

    model = tmp_path / "model"
    shutil.copytree(Path(nerp_jax.__file__).parent / "default_model", model)
    victim = max((p for p in (model / "params").rglob("*") if p.is_file()),
                 key=lambda p: p.stat().st_size)
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    with pytest.raises(SystemExit) as exit_info:
        rollout.main(["--checkpoint", str(model)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--checkpoint" in err[0] and victim.name in err[0], err
