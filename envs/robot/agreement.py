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

`python -m envs.robot.agreement --suite dense --objects 8 --problems 20 --out FILE.json`
writes a results file (eval.reports.results_files: a table of the counts per planner and kind,
beside the counts themselves); `--variants` judges more planner settings against the same
executor verdicts, `--verbose` prints each disagreement.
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
             plan_config: PlanConfig = PlanConfig(), plan_configs=None):
    """(planner bool[n], executor reason names [n]) for every object of `scene` standing
    at `positions` f[n,3] (its clouds drawn with `rng`), by the planner's hand check with
    `plan_config` and by the executor with `config`. plan_configs: a sequence of
    PlanConfigs, judged on the same clouds (the planner's verdicts then bool[C,n])."""
    seen = camera.observe_c(scene, positions, rng)
    points, mask = np.asarray(seen.points), np.asarray(seen.mask)
    many = plan_configs is not None
    planner = np.stack([np.asarray(_planner_verdicts(c, jnp.asarray(points), jnp.asarray(mask)))
                        for c in (plan_configs if many else [plan_config])])
    reasons = []
    for obj in range(scene.num_objects):
        plan = executor.plan_execution(scene, positions, obj, positions[obj][None],
                                       config=config, clouds=points, cloud_mask=mask)
        reasons.append(executor.REASON_NAMES[plan.reason])
    planner = planner[:, :scene.num_objects]
    return (planner if many else planner[0]), reasons


def agreements(suite: str, objects: int, problems: int, seed: int = 0,
               config: executor.ExecutorConfig = executor.ExecutorConfig(),
               plan_configs=(PlanConfig(),), verbose: bool = False) -> list[dict]:
    """Verdict counts over `problems` problems of `suite` (start: picks; goal: placements),
    one {"picks": counts, "placements": counts} per PlanConfig of `plan_configs` (the
    executor judges each object once). verbose: print every disagreement of the first
    (problem, object, its height, the two verdicts)."""
    counts = [{"picks": Counter(), "placements": Counter()} for _ in plan_configs]
    for k, problem in enumerate(suites.make_problems(suite, seed, problems, objects)):
        scene = build_scene(problem)
        rng = np.random.default_rng([seed, k])
        for kind, positions in (("picks", problem.start_pos), ("placements", problem.goal_pos)):
            planner, reasons = verdicts(scene, np.asarray(positions, np.float64), rng, config,
                                       plan_configs=plan_configs)
            for c, row in enumerate(planner):
                for obj, (ok, reason) in enumerate(zip(row, reasons)):
                    name = _kind(bool(ok), reason)
                    counts[c][kind][name] += 1
                    if verbose and c == 0 and not name.startswith("agree"):
                        shape = problem.shapes[obj]
                        print(f"problem {k} {kind[:-1]}: object {obj} ({shape.name}, "
                              f"{shape.height * 100:.1f} cm tall): {name}"
                              f" (executor: {reason})", flush=True)
    return [{kind: dict(c) for kind, c in per.items()} for per in counts]


def agreement(suite: str, objects: int, problems: int, seed: int = 0,
              config: executor.ExecutorConfig = executor.ExecutorConfig(),
              plan_config: PlanConfig = PlanConfig(), verbose: bool = False) -> dict:
    """Verdict counts over `problems` problems of `suite` (start: picks; goal: placements)
    with one PlanConfig (`agreements`)."""
    return agreements(suite, objects, problems, seed, config, (plan_config,), verbose)[0]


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


# Columns of the results table (`table`), then any other kind a run meets.
COLUMNS = ("agree_ok", "agree_refused:hand_blocked", "agree_refused:path_blocked",
           "planner_only:path_blocked", "planner_only:hand_blocked", "planner_only:too_wide",
           "executor_only", "unreachable")


def table(rows: list[tuple[str, dict]]) -> dict:
    """{"columns", "rows"} (a results file's table, eval.reports.results_files) of (label, counts
    of one kind of verdict) pairs: the count of each kind, then the agreement."""
    seen = {k for _, c in rows for k in c}
    columns = list(COLUMNS) + sorted(seen - set(COLUMNS))
    return {"columns": ["planner, verdicts", *columns, "agreement"],
            "rows": [[label, *(str(c.get(k, 0)) for k in columns), f"{100 * rate(c):.1f} %"]
                     for label, c in rows]}


def parse_settings(text: str) -> dict:
    """{"hand.grasp_axes": 2, ...} of "hand.grasp_axes=2,hand.cloud_error_hand=0" (values
    as Python literals)."""
    import ast

    settings = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, _, value = item.partition("=")
        try:
            settings[name.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError) as err:
            raise ValueError(f"setting {item!r}: the value must be a Python literal") from err
    return settings


def _label(variant: str) -> tuple[str, str]:
    """(label, settings) of a variant "LABEL: SETTINGS" ("" when it has no label)."""
    head, colon, tail = variant.partition(":")
    if colon and "=" not in head:
        return head.strip(), tail
    return "", variant


def _command(argv) -> list[str]:
    """argv without the recorded metadata (--device, --notes) and with its values quoted
    where they hold spaces."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in ("--device", "--notes"):
            skip = True
        elif not a.startswith(("--device=", "--notes=")):
            out.append(repr(a) if " " in a or ";" in a else a)
    return out


def _commit() -> str:
    """The checkout's short commit ("unknown" outside a git checkout)."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=False).stdout.strip()
    except OSError:
        out = ""
    return out or "unknown"


@dataclass(frozen=True)
class Args:
    """Planner-executor agreement on a suite's packed scenes."""

    suite: str = "dense"  # problem suite (envs.world.suites)
    objects: int = 8  # objects per problem
    problems: int = 5  # problems (each judged at its start and at its goal)
    seed: int = 0  # evaluation seed
    grasp_source: str = "cloud"  # the executor's grasps: "cloud" or "hull"
    planner_axes: int | None = None  # PlanConfig.hand.grasp_axes of the planner (None: its default)
    variants: tuple[str, ...] = ()  # more planners judged on the same verdicts, each a
    # comma-separated list of settings after an optional label, e.g.
    # "two axes: hand.grasp_axes=2,hand.cloud_error_hand=0.0"
    out: str | None = None  # results file (a table with the counts; None: print only)
    device: str = ""  # the machine, as recorded in the results file ("": its CPU count)
    notes: str = ""  # notes recorded in the results file
    verbose: bool = False  # print every disagreement (of the first planner) as it is found


def main(argv=None) -> int:
    import datetime
    import os
    import sys

    import tyro

    args = tyro.cli(Args, args=argv)
    start = time.perf_counter()
    config = executor.ExecutorConfig(backend="c", grasp_source=args.grasp_source)
    first = {} if args.planner_axes is None else {"hand.grasp_axes": args.planner_axes}
    named = [_label(v) for v in args.variants]
    settings = [first] + [parse_settings(v) for _, v in named]
    plan_configs = [PlanConfig().with_settings(s) for s in settings]
    per = agreements(args.suite, args.objects, args.problems, args.seed, config, plan_configs,
                     args.verbose)
    labels = [name or "PlanConfig(" + ", ".join(f"{k}={v!r}" for k, v in s.items()) + ")"
              for name, s in zip([""] + [n for n, _ in named], settings)]
    out = {"config": vars(args),
           "planners": [{"label": label, "counts": counts,
                         "rate": {k: rate(c) for k, c in counts.items()},
                         "rate_all": rate(Counter(counts["picks"]) + Counter(counts["placements"]))}
                        for label, counts in zip(labels, per)],
           "seconds": round(time.perf_counter() - start, 1)}
    print(json.dumps(out, indent=1))
    if args.out:
        argv = sys.argv[1:] if argv is None else list(argv)
        record = {"measured_on": datetime.date.today().isoformat(),
                  "device": args.device or f"{os.cpu_count()}-core CPU",
                  "command": " ".join(["python -m envs.robot.agreement", *_command(argv)]),
                  "commit": _commit(), "source": f"measured {datetime.date.today().isoformat()}",
                  "notes": args.notes,
                  **table([(f"{label}: {kind}", counts[kind])
                           for label, counts in zip(labels, per) for kind in counts]),
                  **out}
        with open(args.out, "w") as f:
            json.dump(record, f, indent=1)
            f.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
