"""`python -m eval.rollout`: closed-loop evaluation of NeRP and the paper's baselines.

Examples:
  python -m eval.rollout --objects 8                   # Table I at 8 objects
  python -m eval.rollout --sweep                       # Table II: NeRP at 3..12 objects
  python -m eval.rollout --ablations --objects 5       # Table III
  python -m eval.rollout --objects 5 --executor panda  # the simulated Panda executes
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from typing import Sequence

from envs.camera import CameraConfig
from envs.executor import BACKENDS, ExecutorConfig
from envs.objects import SPLITS
from eval.closed_loop import EXECUTORS, PLANNERS, LoopConfig
from eval.evaluate import PLAN_PRESETS, EvalConfig, evaluate


def parse_args(argv: Sequence[str] | None = None) -> EvalConfig:
    """Builds the EvalConfig from command-line flags."""
    p = argparse.ArgumentParser(prog="python -m eval.rollout", description=__doc__.split("\n")[0])
    p.add_argument("--objects", type=int, default=8, help="objects per problem (2..12)")
    p.add_argument("--sweep", action="store_true",
                   help="NeRP over 3..12 objects (Table II) instead of one count")
    p.add_argument("--ablations", action="store_true",
                   help="NeRP and its ablations w/o Dropout, w/o OS, w/o GS (Table III)")
    p.add_argument("--planners", default="nerp,expert,heuristic,random",
                   help=f"comma-separated planners from {','.join(PLANNERS)}")
    p.add_argument("--problems", type=int, default=500, help="problems per seed and setting")
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds F..F+S-1")
    p.add_argument("--first-seed", type=int, default=0,
                   help="F, the first evaluation seed (split one protocol over processes; "
                        "their episodes.jsonl files concatenate)")
    p.add_argument("--first-problem", type=int, default=0,
                   help="run problems P..P+N-1 of each seed's set (P a multiple of --chunk; "
                        "the episodes equal those of one whole run)")
    p.add_argument("--split", choices=SPLITS, default="test",
                   help="objects of the problems: test (unseen; the evaluation) or train "
                        "(problems not in the demonstrations, for tuning settings)")
    p.add_argument("--checkpoint", default=None,
                   help="exported model directory (default: the model shipped with nerp_jax)")
    p.add_argument("--plan", choices=PLAN_PRESETS, default="cpu",
                   help="PlanConfig preset: cpu (4 rollouts x 16), gpu (10 x 64, trimmed u_xi) "
                        "or paper (10 x 64, dense float32 u_xi)")
    p.add_argument("--plan-batch", type=int, default=16, help="problems per jitted plan call")
    p.add_argument("--pair-budget", type=int, default=None,
                   help="u_xi pairs per imagined step (default: the preset's)")
    p.add_argument("--retry-pairs", type=int, default=8, metavar="FACTOR",
                   help="a plan call that finds no collision-free first move for a problem "
                        "plans it again with FACTOR x the u_xi pair budget (0: no retry)")
    p.add_argument("--horizon", choices=("2K", "K+1"), default="2K", help="planning budget")
    p.add_argument("--goal-tolerance", type=float, default=0.004,
                   help="m, observed distance at which planners consider an object placed")
    p.add_argument("--goal-snap", type=float, default=0.02,
                   help="m, NeRP placements this close to the target snap onto it (0: paper)")
    p.add_argument("--placement-fallbacks", type=int, default=4,
                   help="teleport: planner placement points tried, in cost order, when the "
                        "physics rejects the planned delta (0: paper)")
    p.add_argument("--camera", default="128x96", metavar="WxH",
                   help="overhead depth camera resolution in pixels (default 128x96, the "
                        "training data's); a finer camera locates objects more precisely")
    p.add_argument("--strips", type=int, default=2, help="plan strips (PNG) per planner")
    p.add_argument("--chunk", type=int, default=64,
                   help="problems run in lockstep and saved together (resume granularity)")
    p.add_argument("--executor", choices=EXECUTORS, default="teleport",
                   help="how actions are executed: teleport + settle (paper) or the simulated "
                        "Panda (envs.executor)")
    p.add_argument("--executor-backend", choices=BACKENDS, default="c",
                   help="Panda executor physics: c (C MuJoCo, CPU) or mjx")
    p.add_argument("--replan-failed-objects", action="store_true",
                   help="Panda: let the next plan choose an object whose execution moved "
                        "nothing (default: it is avoided until the scene changes)")
    p.add_argument("--mjx-fast-compile", action="store_true",
                   help="MJX executor: low XLA optimisation (compiles faster, steps slower)")
    p.add_argument("--compile-cache", default=None, metavar="DIR",
                   help="persistent XLA compilation cache: later runs load the compiled "
                        "planner and MJX programs from DIR instead of compiling them")
    p.add_argument("--out", default=None,
                   help="output directory (default results/eval, with _panda for --executor "
                        "panda and _train for --split train)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    if a.sweep and a.ablations:
        p.error("--sweep and --ablations are separate tables: pass one")
    planners = tuple(x for x in a.planners.split(",") if x)
    counts = (a.objects,)
    if a.sweep:
        planners, counts = ("nerp",), tuple(range(3, 13))
    if a.ablations:
        planners = ("nerp", "nerp_no_dropout", "nerp_no_selector", "nerp_no_goal_net")
    if a.seeds < 1:
        p.error("--seeds must be >= 1")
    if a.first_seed < 0:
        p.error("--first-seed must be >= 0")
    width, height = _resolution(p, a.camera)
    try:
        return EvalConfig(
            object_counts=counts, planners=planners, problems=a.problems,
            seeds=tuple(range(a.first_seed, a.first_seed + a.seeds)),
            first_problem=a.first_problem, split=a.split, checkpoint=a.checkpoint,
            plan=a.plan,
            pair_budget=a.pair_budget, retry_pair_factor=a.retry_pairs,
            goal_tolerance=a.goal_tolerance, goal_snap_radius=a.goal_snap,
            out_dir=a.out or ("results/eval" + ("_panda" if a.executor == "panda" else "")
                              + ("_train" if a.split == "train" else "")),
            strips=a.strips, chunk=a.chunk, progress=not a.quiet,
            compile_cache=a.compile_cache,
            loop=dataclasses.replace(
                LoopConfig(), plan_batch=a.plan_batch, horizon_mode=a.horizon,
                camera=CameraConfig(width=width, height=height),
                executor=a.executor, placement_fallbacks=a.placement_fallbacks,
                avoid_failed_objects=not a.replan_failed_objects,
                executor_config=ExecutorConfig(backend=a.executor_backend,
                                               fast_compile=a.mjx_fast_compile)))
    except ValueError as err:
        p.error(str(err))


def _resolution(parser: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    """'WxH' -> (W, H) pixels, both >= 2 (a parser error otherwise)."""
    match = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not match or min(int(match[1]), int(match[2])) < 2:
        parser.error(f"--camera must be WIDTHxHEIGHT in pixels, both >= 2 (e.g. 256x192), "
                     f"got {text!r}")
    return int(match[1]), int(match[2])


def main(argv: Sequence[str] | None = None) -> dict:
    """Parses flags, runs the evaluation, prints the tables."""
    result = evaluate(parse_args(argv))
    print(result["tables"])
    return result


if __name__ == "__main__":
    main()
