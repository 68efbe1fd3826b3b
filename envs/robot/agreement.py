"""Do the planner's hand check and the executor agree on what the hand can do?

On packed scenes (a suite's problems, at their start and at their goal arrangement) every
object is judged twice, from the camera's clouds of that arrangement:
- the planner (nerp_jax.hand_check, with a PlanConfig): some usable grasp axis is clear
  (`pick_clear`), or the object has none (too wide: left to u_xi);
- the executor (envs.robot.executor.plan_execution): a pick-and-place back onto the same
  spot has a grasp clear of the clouds, IK along its whole path and no static collision.
Picking an object where it stands and placing it there among the same neighbours are the
same geometry, so the start arrangements judge picks and the goal arrangements
placements. Kinds of disagreement: "planner_only" (the planner accepts, the executor
refuses, with its reason) and "executor_only" (the other way round). Unreachable
verdicts (arm reach, which the hand check does not model) are reported apart.

`python -m envs.robot.agreement --suite dense --objects 8 --problems 5 --out FILE.json`.
"""

from __future__ import annotations

import functools
import json
import time
from collections import Counter
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import executor
from envs.world import camera, suites
from envs.world.scene import build_scene
from nerp_jax import hand_check
from nerp_jax.config import PlanConfig


@functools.partial(jax.jit, static_argnums=0)
def _planner_verdicts(config: PlanConfig, points, mask):
    frames = hand_check.grasp_frames(config, points)
    clear = hand_check.pick_clear(config, frames, points, mask)
    return hand_check.hand_pickable(frames, clear)


def verdicts(scene, positions, rng, config: executor.ExecutorConfig,
             plan_config: PlanConfig = PlanConfig()):
    """(planner bool[n], executor reason names [n]) for every object of `scene` standing
    at `positions` f[n,3] (its clouds drawn with `rng`), by the planner's hand check with
    `plan_config` and by the executor with `config`."""
    seen = camera.observe_c(scene, positions, rng)
    points, mask = np.asarray(seen.points), np.asarray(seen.mask)
    planner = np.asarray(_planner_verdicts(plan_config, jnp.asarray(points), jnp.asarray(mask)))
    reasons = []
    for obj in range(scene.num_objects):
        plan = executor.plan_execution(scene, positions, obj, positions[obj][None],
                                       config=config, clouds=points, cloud_mask=mask)
        reasons.append(executor.REASON_NAMES[plan.reason])
    return planner[:scene.num_objects], reasons


def agreement(suite: str, objects: int, problems: int, seed: int = 0,
              config: executor.ExecutorConfig = executor.ExecutorConfig(),
              plan_config: PlanConfig = PlanConfig()) -> dict:
    """Verdict counts over `problems` problems of `suite` (start: picks; goal: placements)."""
    counts = {"picks": Counter(), "placements": Counter()}
    for k, problem in enumerate(suites.make_problems(suite, seed, problems, objects)):
        scene = build_scene(problem)
        rng = np.random.default_rng([seed, k])
        for kind, positions in (("picks", problem.start_pos), ("placements", problem.goal_pos)):
            planner, reasons = verdicts(scene, np.asarray(positions, np.float64), rng, config,
                                       plan_config)
            for ok, reason in zip(planner, reasons):
                counts[kind][_kind(bool(ok), reason)] += 1
    return {kind: dict(c) for kind, c in counts.items()}


def _kind(planner_ok: bool, reason: str) -> str:
    """The verdict pair's name: agree_ok, agree_refused:<reason>, planner_only:<reason>,
    executor_only or unreachable (the executor's reach, apart)."""
    if reason == "unreachable":
        return "unreachable"
    if planner_ok:
        return "agree_ok" if reason == "ok" else f"planner_only:{reason}"
    return "executor_only" if reason == "ok" else f"agree_refused:{reason}"


def rate(counts: dict) -> float:
    """Share (0..1) of agreeing verdicts among those judged (unreachable left out)."""
    total = sum(n for k, n in counts.items() if k != "unreachable")
    agree = sum(n for k, n in counts.items() if k.startswith("agree"))
    return agree / total if total else float("nan")


@dataclass(frozen=True)
class Args:
    """Planner-executor agreement on a suite's packed scenes."""

    suite: str = "dense"  # problem suite (envs.world.suites)
    objects: int = 8  # objects per problem
    problems: int = 5  # problems (each judged at its start and at its goal)
    seed: int = 0  # evaluation seed
    grasp_source: str = "cloud"  # the executor's grasps: "cloud" or "hull"
    planner_axes: int | None = None  # PlanConfig.hand.grasp_axes of the planner (None: its default)
    out: str | None = None  # JSON file for the counts (None: print only)


def main(argv=None) -> int:
    import tyro

    args = tyro.cli(Args, args=argv)
    start = time.perf_counter()
    config = executor.ExecutorConfig(backend="c", grasp_source=args.grasp_source)
    plan_config = PlanConfig() if args.planner_axes is None else PlanConfig().with_settings(
        {"hand.grasp_axes": args.planner_axes})
    counts = agreement(args.suite, args.objects, args.problems, args.seed, config, plan_config)
    out = {"config": vars(args), "counts": counts,
           "rate": {k: rate(c) for k, c in counts.items()},
           "rate_all": rate(Counter(counts["picks"]) + Counter(counts["placements"])),
           "seconds": round(time.perf_counter() - start, 1)}
    print(json.dumps(out, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
