"""`python -m eval.report`: regenerates the results tables of the docs from docs/results/*.json.

A generated block of README.md or docs/*.md lies between two marker comments,

    <!-- results:NAME -->
    ...table written by this module...
    <!-- /results:NAME -->

where NAME is a key of `BLOCKS`. Each block is rendered from files under docs/results/,
and names each file it used with its date and device below the table. `--check` changes
nothing and exits 1 naming every stale block (the docs no longer match the files).
The results files are described in `eval.reports.results_files`, the tables in
`eval.reports.report_tables`.
"""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path
from typing import Mapping, Sequence

from envs import cli
from eval.reports.report_tables import (CardSummary, CardTable, CollisionTable, CopyTable,
                                        EvalTable, Row)
from eval.reports.results_files import RESULTS_DIR, ReportError, ResultFile, load_results

DOC_PATTERNS = ("README.md", "docs/*.md")  # Markdown files that may hold generated blocks
# A marker is a line of its own; the same text inside a sentence is not one.
BLOCK = re.compile(r"^(<!-- results:(?P<name>[\w-]+) -->\n)(?P<body>.*?)"
                   r"^(<!-- /results:(?P=name) -->)$", re.S | re.M)
OPENING = re.compile(r"^<!-- results:([\w-]+) -->$", re.M)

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
    "panda-cloud": EvalTable(
        rows=(Row("paper 5: NeRP, teleport", "paper5_teleport_c_4", "nerp/5"),
              Row("paper 5: NeRP, Panda, hull grasps, before", "paper5_panda_c_4", "nerp/5"),
              Row("paper 5: NeRP, Panda, cloud grasps", "paper5_panda_cloud_c_4", "nerp/5"),
              Row("small 2: NeRP, teleport", "small2_teleport_c_4", "nerp/2"),
              Row("small 2: NeRP, Panda, hull grasps, before", "small2_panda_c_4", "nerp/2"),
              Row("small 2: NeRP, Panda, cloud grasps", "small2_panda_cloud_c_4", "nerp/2"),
              Row("real 5: NeRP, teleport", "real5_teleport_c_4", "nerp/5"),
              Row("real 5: NeRP, Panda, hull grasps, before", "real5_panda_c_4", "nerp/5"),
              Row("real 5: NeRP, Panda, cloud grasps", "real5_panda_cloud_c_4", "nerp/5"),
              Row("real 5: NeRP, Panda, hull grasps (oracle)", "real5_panda_hull_c_4", "nerp/5"),
              Row("dense 8: NeRP, teleport", "dense8_teleport_c_4", "nerp/8"),
              Row("dense 8: NeRP, Panda, hull grasps, before", "dense8_panda_c_4", "nerp/8"),
              Row("dense 8: NeRP, Panda, cloud grasps", "dense8_panda_cloud_c_2", "nerp/8"),
              Row("dense 8: NeRP, Panda, cloud grasps, failures named by what ended them",
                  "dense8_panda_cloud_c_3", "nerp/8"),
              Row("dense 8: NeRP, Panda, hull grasps (oracle)", "dense8_panda_hull_c_1",
                  "nerp/8"),
              Row("dense 8: random, teleport", "dense8_random_teleport_c_1", "random/8"),
              Row("dense 8: random, Panda, cloud grasps", "dense8_random_panda_cloud_c_1",
                  "random/8")),
        columns=("problems", "success", "success_10mm", "steps", "failures", "rejections",
                 "blocked"),
        label="suite: planner, executor"),
    "hand-agreement": CopyTable("hand_agreement_dense8"),
    "hand-agreement-seed1": CopyTable("hand_agreement_dense8_seed1"),
    "panda-precision": CopyTable("panda_precision_real5"),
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
    "bench-train": CopyTable("bench_train"),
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
    "training-suites-ft": CopyTable("validation_suites_ft_h200"),
    "training-suites-ft-cpu": CopyTable("validation_suites_ft_cpu"),
    "packed-tables": EvalTable(
        rows=(Row("crowd 12: NeRP, shipped model (H100)", "suite_crowd12_nerp_shipped_gpu",
                  "nerp/12"),
              Row("look-alike 6: NeRP, suites fine-tune (H100)",
                  "suite_lookalike6_nerp_suites_ft_h200_gpu", "nerp/6"),
              Row("dense 8: NeRP, shipped model (CPU), before the fixes below",
                  "suite_dense8_nerp_shipped_cpu", "nerp/8"),
              Row("dense 8: NeRP, shipped model (CPU), planner of 9e53a25",
                  "suite_dense8_nerp_shipped_cpu8", "nerp/8"),
              Row("dense 8: NeRP, suites fine-tune on the CPU (CPU), planner of 9e53a25",
                  "suite_dense8_nerp_suites_ft_cpu", "nerp/8"),
              Row("dense 8: NeRP, shipped model (CPU), + park a blocker where no goal is free",
                  "suite_dense8_nerp_blockers_cpu8", "nerp/8"),
              Row("dense 8: NeRP, shipped model (CPU), + a blocker alone on a goal first",
                  "suite_dense8_nerp_sole_cpu8", "nerp/8"),
              Row("dense 8: NeRP, shipped model (CPU), + the goal move over the hand: "
                  "today's planner", "suite_dense8_nerp_cpu8", "nerp/8"),
              Row("dense 8: NeRP, shipped model (CPU), today's planner, problems 8-19",
                  "suite_dense8_nerp_cpu_p8_19", "nerp/8"),
              Row("dense 8: classical random, same u_xi and checks (CPU)",
                  "suite_dense8_random_cpu8", "random/8"),
              Row("dense 8: classical random, same u_xi and checks (CPU), problems 8-11",
                  "suite_dense8_random_cpu_p8_11", "random/8"),
              Row("dense 8: NeRP with rules.park_cycles (opt-in), shipped model (CPU)",
                  "suite_dense8_nerp_park_cycles_cpu", "nerp_park_cycles/8"),
              Row("paper 5: NeRP w/o the packed-table rules, shipped model (CPU)",
                  "suite_paper5_nerp_no_packing_shipped_cpu", "nerp_no_packing/5")),
        columns=("problems", "success", "success_10mm", "optimal", "failures", "wasted",
                 "moves"),
        label="suite: planner, model (machine)"),
    "packed-tables-gpu": EvalTable(  # the gpu preset on one H200, 48 problems per seed
        rows=tuple(Row(f"{suite}: {label}, {seeds}", f"gpu_{file}", key)
                   for suite, label, seeds, file, key in (
                       ("dense 8", "NeRP, shipped", "seeds 0-1", "dense8_nerp_shipped", "nerp/8"),
                       ("dense 8", "NeRP, suites fine-tune", "seeds 0-1",
                        "dense8_nerp_suites_ft_cpu", "nerp/8"),
                       ("dense 8", "classical heuristic", "seed 0", "dense8_heuristic_s0",
                        "heuristic/8"),
                       ("paper 5", "NeRP, shipped", "seed 0", "paper5_nerp_shipped_s0", "nerp/5"),
                       ("paper 5", "NeRP, shipped", "seed 1", "paper5_nerp_shipped_s1", "nerp/5"),
                       ("paper 5", "NeRP, suites fine-tune", "seeds 0-1",
                        "paper5_nerp_suites_ft_cpu", "nerp/5"),
                       ("paper 8", "NeRP, shipped", "seed 0", "paper8_nerp_shipped", "nerp/8"),
                       ("paper 8", "NeRP, suites fine-tune", "seed 0",
                        "paper8_nerp_suites_ft_cpu", "nerp/8"),
                       ("small 3", "NeRP, shipped", "seed 0", "small3_nerp_shipped_s0", "nerp/3"),
                       ("small 3", "NeRP, shipped", "seed 1", "small3_nerp_shipped_s1", "nerp/3"),
                       ("small 3", "NeRP, suites fine-tune", "seed 1",
                        "small3_nerp_suites_ft_cpu", "nerp/3"),
                       ("real 5", "NeRP, shipped", "seed 0", "real5_nerp_shipped_s0", "nerp/5"),
                       ("real 5", "NeRP, shipped", "seed 1", "real5_nerp_shipped_s1", "nerp/5"),
                       ("real 5", "NeRP, suites fine-tune", "seed 1",
                        "real5_nerp_suites_ft_cpu", "nerp/5"),
                       ("look-alike 6", "NeRP, shipped", "seed 1", "lookalike6_nerp_shipped",
                        "nerp/6"),
                       ("look-alike 6", "NeRP, suites fine-tune", "seed 1",
                        "lookalike6_nerp_suites_ft_cpu", "nerp/6"))),
        columns=("problems", "success", "success_10mm", "optimal", "failures", "wasted",
                 "moves"),
        label="suite: planner, model, seeds"),
    "stuck-dense8": EvalTable(  # the dense-8 problems the shipped model lost on the GPU
        rows=(Row("NeRP, today's planner: 8 problems", "stuck_dense8_nerp_cpu", "nerp/8"),
              Row("NeRP + rules.park_frees: 6 of them", "stuck_dense8_nerp_park_frees_cpu",
                  "nerp_park_frees/8"),
              Row("NeRP + rules.planar_goal: seed 1, problem 30",
                  "stuck_dense8_nerp_planar_goal_cpu", "nerp_planar_goal/8")),
        columns=("problems", "success", "steps", "optimal", "failures", "wasted", "moves"),
        label="planner (CPU, cpu preset)"),
    "suites-planners": EvalTable(
        rows=tuple(Row(f"{suite} {n}: {label}", f"suites_planner_{suite}{n}_cpu", f"{p}/{n}")
                   for suite, n, planners in (("dense", 8, ("nerp",)),
                                              ("small", 2, ("nerp", "random")))
                   for p, label in (("nerp", "NeRP"), ("heuristic", "classical heuristic"),
                                    ("random", "classical random"))
                   if p in planners),
        columns=("problems", "success", "success_10mm", "steps", "optimal", "failures"),
        label="suite, objects: planner"),
    "perception-noise": EvalTable(  # docs/perception.md: NeRP under segmentation errors
        rows=tuple(Row(f"{observer}: {label}", f"perception_{level}_cpu", f"{p}/5")
                   for level, observer, planners in (
                       ("direct", "direct clouds", ("nerp", "heuristic", "expert")),
                       ("none", "RGB-D, `none`", ("nerp", "heuristic")),
                       ("mild", "RGB-D, `mild`", ("nerp", "heuristic")),
                       ("realistic", "RGB-D, `realistic`", ("nerp", "heuristic")),
                       ("harsh", "RGB-D, `harsh`", ("nerp", "heuristic")))
                   for p, label in (("nerp", "NeRP"), ("heuristic", "classical heuristic"),
                                    ("expert", "model-based expert"))
                   if p in planners),
        columns=("problems", "success", "success_10mm", "steps", "optimal", "failures"),
        label="observer, noise: planner"),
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


@dataclasses.dataclass(frozen=True)
class ReportArgs:
    """Regenerates the results tables of the docs from docs/results/*.json."""

    root: str | None = None  # repository root (None: the one holding this module)
    check: bool = False  # change nothing; exit 1 naming each block that differs from the files


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: regenerate (or with --check, verify) the docs' results tables."""
    prog = "python -m eval.report"
    a = cli.parse(ReportArgs, argv, prog=prog)
    root = Path(__file__).resolve().parents[2] if a.root is None else Path(a.root)
    if not root.is_dir():
        cli.fail(prog, f"--root: {a.root!r} is not a folder")
    try:
        stale = regenerate(root, check=a.check)
    except ReportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for block in stale:
        print(("stale: " if a.check else "regenerated: ") + block)
    return 1 if a.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
