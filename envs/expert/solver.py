"""The model-based expert of NeRP: the teacher of the demonstrations and a baseline.

It knows the ground truth (object ids, meshes, poses) and repeats, until every object is
within `goal_tolerance` of its goal or `max_steps_per_object * n` moves were made:

1. if some pending object's goal is free (exact convex footprint test,
   `envs.world.problems.objects_overlap`), move one of them, drawn uniformly, to its goal;
2. otherwise park an object that occupies a pending goal at a storage (buffer) spot.

Which object is parked, and where, is the buffer choice. `buffer_choice="lookahead"`
(the default) searches over parking moves with the dependency graph in view
(`envs.expert.buffers`: A* over candidate spots grouped by the goals they block, bounded
by n' + MFVS, `search_nodes` expansions per decision): a buffer must not block a goal
that is still needed before the parked object leaves, or must be the cheapest such.
`buffer_choice="greedy"` is the former rule, kept as an ablation: pick a pending object
i at random, park a random occupant j of its goal at a random spot, spots clear of every
pending goal first (`avoid_goals`). On a dependency graph made of disjoint cycles with
free space (the derangement problems of `envs.world.problems`) both take exactly
n + #cycles moves, the optimum of `envs.expert.plan_length` (e.g. 4 for a three-object
cycle); where free space is scarce the greedy rule closes new cycles or runs out of
spots. With `prefer_free_goals=False` (the paper's literal rule, greedy buffers) step 1
draws among all pending objects, which wastes moves when it picks an object whose goal is
blocked while another goal is free.

Storage spots: `num_storage_samples` spots are laid out at once, on a lattice over the
table top (or drawn uniformly: `spot_layout`), with the occupant's fixed yaw; those whose
footprint leaves the table (minus `edge_margin`) or comes closer than `storage_clearance` to another object are dropped
(exact footprint tests, `envs.expert.geometry`), as are spots outside the Panda's
top-down reach (`storage_reach`). The spots are verified in batches of `settle_batch`
(`envs.expert.verifiers`: the physics settle of `envs.physics.settle` in data
generation), and the first valid one is executed. A goal move is verified the same way,
and it must also settle within `goal_tolerance` of the goal (an object that slides or
tips away from its goal is not counted as placed). The executed move takes the settled
positions of all objects as the new state, so the expert never relies on a placement the
simulator rejected. Moves the settle rejects (e.g. an object the Panda cannot reach
top-down) count as failed attempts, not as steps; the object is then skipped until some
move succeeds, and the expert gives up when every pending object was skipped or after
`max_failed_attempts` failures.

Lockstep: the expert is a coroutine that yields each batch of candidates it wants
verified. `solve` answers them with one problem's Verifier; `solve_batch` advances M
problems together and verifies every problem's request of a round in one BatchVerifier
call (scenes x candidates). For the same seeds both give the same results (the verifier
must judge a candidate the same whatever else is in the call, as the C settle does).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Generator, Sequence

import numpy as np

from envs.expert import buffers
from envs.expert.geometry import FootprintGeometry
from envs.expert.verifiers import (BatchVerifier, Verifier, batch_of,  # noqa: F401
                                   footprint_batch_verifier, footprint_verifier,
                                   settle_batch_verifier, settle_verifier)
from envs.world.problems import Problem, objects_overlap

BUFFER_CHOICES = ("lookahead", "greedy")


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Behaviour of the model-based expert (metres)."""

    goal_tolerance: float = 0.005  # an object is at its goal within this distance (paper: 5 mm)
    max_steps_per_object: int = 2  # step limit = this x n (paper: same limit as NeRP, 2 N)
    num_storage_samples: int = 1024  # storage spots drawn at once (lookahead: once per problem)
    spot_layout: str = "lattice"  # storage spots: a "lattice" over the table or "uniform" draws (buffers.sample_spots)
    settle_batch: int = 8  # candidate placements verified per settle call
    max_settle_batches: int = 4  # settle calls per storage move before it counts as failed
    storage_clearance: float = 0.01  # least footprint gap of a storage spot to other objects
    goal_clearance: float = 0.002  # a goal is occupied when another footprint is this close
    edge_margin: float = 0.02  # storage footprints stay this far inside the table edges
    storage_reach: tuple[float, float] = (0.30, 0.78)  # xy distance range of storage spots
    # from the Panda base at the world origin (m): its top-down reach, as in ProblemConfig
    avoid_goals: bool = True  # greedy buffers: try spots that block no pending goal first
    prefer_free_goals: bool = True  # pick among objects whose goal is free first (False: paper)
    max_failed_attempts: int = 8  # rejected moves tolerated before the expert gives up
    buffer_choice: str = "lookahead"  # "lookahead" (search, envs.expert.buffers) or "greedy"
    spots_per_group: int = 1  # lookahead: spots tried per group of spots blocking the same goals
    search_nodes: int = 200  # lookahead: A* expansions per parking decision (1: one step)
    search_time_budget: float = 10.0  # lookahead: seconds of search per problem; once
    # spent, decisions look one step ahead (results then depend on the machine; 0: no limit)

    def __post_init__(self):
        for name in ("num_storage_samples", "settle_batch", "max_settle_batches",
                     "max_steps_per_object", "search_nodes", "spots_per_group"):
            if getattr(self, name) < 1:
                raise ValueError(f"ExpertConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("goal_tolerance", "storage_clearance", "goal_clearance", "edge_margin",
                     "search_time_budget"):
            if getattr(self, name) < 0:
                raise ValueError(f"ExpertConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.storage_reach[0] < self.storage_reach[1]:
            raise ValueError(f"ExpertConfig.storage_reach must be 0 <= lo < hi, got "
                             f"{self.storage_reach}")
        if self.spot_layout not in buffers.SPOT_LAYOUTS:
            raise ValueError(f"ExpertConfig.spot_layout must be one of {buffers.SPOT_LAYOUTS}, "
                             f"got {self.spot_layout!r}")
        if self.buffer_choice not in BUFFER_CHOICES:
            raise ValueError(f"ExpertConfig.buffer_choice must be one of {BUFFER_CHOICES}, "
                             f"got {self.buffer_choice!r}")


@dataclasses.dataclass(frozen=True)
class ExpertResult:
    """One expert run. T = number of executed moves.

    Attributes:
      positions: f64[T+1,n,3] true bottom-centre positions before each move and at the end.
      moved: int32[T] the object moved at each step.
      to_goal: bool[T] True for a move to the object's goal, False for a storage move.
      goal_reached: bool[T] the moved object ended within goal_tolerance of its goal.
      options: bool[T,n] the objects the expert's rule could equally have moved at step t:
        the pending objects with a free goal when there are any (`prefer_free_goals`; it
        draws uniformly among them), else, with the lookahead, the objects whose parking
        starts a plan no longer (by the bound) than the one chosen, or, greedy, the
        occupants of pending goals; the moved object is always one of them.
      success: every object within goal_tolerance of its goal at the end.
      failed_attempts: moves the settle rejected (not executed).
    """

    positions: np.ndarray
    moved: np.ndarray
    to_goal: np.ndarray
    goal_reached: np.ndarray
    options: np.ndarray
    success: bool
    failed_attempts: int

    @property
    def num_steps(self) -> int:
        """T, the number of executed moves."""
        return int(len(self.moved))

    @property
    def deltas(self) -> np.ndarray:
        """f64[T,3] translation of the moved object at each step (m)."""
        t = np.arange(self.num_steps)
        return self.positions[t + 1, self.moved] - self.positions[t, self.moved]


def at_goal(problem: Problem, positions: np.ndarray, tolerance: float) -> np.ndarray:
    """bool[n]: object within `tolerance` (m, Euclidean) of its goal."""
    return np.linalg.norm(positions - problem.goal_pos, axis=-1) <= tolerance


def goal_occupants(problem: Problem, positions: np.ndarray, i: int, clearance: float
                   ) -> np.ndarray:
    """int[k] objects other than i whose footprint is within `clearance` of i's goal."""
    return np.array([j for j in range(problem.num_objects) if j != i and objects_overlap(
        problem.shapes[i], problem.goal_pos[i], problem.yaw[i], problem.shapes[j],
        positions[j], problem.yaw[j], margin=clearance)], dtype=np.int64)


def storage_candidates(problem: Problem, positions: np.ndarray, j: int,
                       rng: np.random.Generator, config: ExpertConfig,
                       geometry: FootprintGeometry | None = None) -> np.ndarray:
    """f64[K',3] feasible storage spots for object j, random order, best class first.

    Feasible: footprint inside the table shrunk by edge_margin, centre within
    storage_reach of the Panda base, and at least storage_clearance away from every
    other object's current footprint. With
    avoid_goals, spots clear of every other pending object's goal come first.
    `geometry` (the problem's FootprintGeometry) is built when None.
    """
    geometry = FootprintGeometry(problem) if geometry is None else geometry
    samples = buffers.sample_spots(problem, rng, config.num_storage_samples,
                                    config.spot_layout)
    spots, _ = buffers.feasible_spots(problem, geometry, positions, j, samples, config)
    if config.avoid_goals and len(spots):
        pending = ~at_goal(problem, positions, config.goal_tolerance)
        on_goal = buffers.blocked_goals(problem, geometry, j, spots, pending, config).any(1)
        spots = np.concatenate([spots[~on_goal], spots[on_goal]])
    return spots


def _try_placements(positions: np.ndarray, j: int, spots: np.ndarray, config: ExpertConfig,
                    goal=None) -> Generator:
    """Settles object j at the spots batch by batch; returns the first valid outcome or
    None. Yields each batch (positions f64[n,3], candidates f64[B,n,3], moved int[B]) and
    receives its verdict (settled f64[B,n,3], valid bool[B]).

    With `goal` f[3], an outcome is valid only if j settled within goal_tolerance of it.
    """
    for b in range(config.max_settle_batches):
        batch_spots = spots[b * config.settle_batch:(b + 1) * config.settle_batch]
        if len(batch_spots) == 0:
            return None
        batch = np.repeat(positions[None], len(batch_spots), axis=0)
        batch[:, j] = batch_spots
        settled, valid = yield positions, batch, np.full(len(batch_spots), j, np.int32)
        settled, valid = np.asarray(settled, np.float64), np.asarray(valid, bool)
        if goal is not None:
            valid = valid & (np.linalg.norm(settled[:, j] - goal, axis=-1)
                             <= config.goal_tolerance)
        ok = np.flatnonzero(valid)
        if len(ok):
            return np.asarray(settled[ok[0]], dtype=np.float64)
    return None


def _equal_choices(n: int, choices: list[int], free: list[int], occupants: dict,
                   prefer_free_goals: bool) -> np.ndarray:
    """bool[n]: every object the selection rule could move this step (see ExpertResult)."""
    mask = np.zeros(n, bool)
    if prefer_free_goals and free:
        mask[free] = True
        return mask
    for i in choices:
        if len(occupants[i]):
            mask[list(occupants[i])] = True
        else:
            mask[i] = True
    return mask


def _validated_start(problem: Problem, positions) -> np.ndarray:
    n = problem.num_objects
    current = np.array(problem.start_pos if positions is None else positions, np.float64)
    if current.shape != (n, 3) or not np.all(np.isfinite(current)):
        raise ValueError(f"positions must be finite with shape ({n}, 3), got {current.shape}")
    return current


def _rng(problem: Problem, seed: int | None) -> np.random.Generator:
    return np.random.default_rng([max(problem.seed, 0) if seed is None else seed, 0xE4])


def expert_steps(problem: Problem, config: ExpertConfig, rng: np.random.Generator,
                 current: np.ndarray) -> Generator:
    """The expert as a coroutine: yields every batch it needs verified, (positions before
    f64[n,3], candidates f64[B,n,3], moved int[B]), receives (settled f64[B,n,3], valid
    bool[B]) and returns its ExpertResult (see `solve`, `solve_batch`)."""
    n = problem.num_objects
    lookahead = config.buffer_choice == "lookahead" and config.prefer_free_goals
    geometry = FootprintGeometry(problem)
    samples = buffers.sample_spots(problem, rng, config.num_storage_samples,
                                    config.spot_layout) if lookahead \
        else None  # the lookahead's candidate spots, fixed for the problem
    trajectory, moved, to_goal, reached, options, failed = [current], [], [], [], [], 0
    rejected: set[int] = set()  # objects whose move failed in the current state
    search_seconds = 0.0
    while len(moved) < config.max_steps_per_object * n and failed <= config.max_failed_attempts:
        pending = [int(i) for i in np.flatnonzero(~at_goal(problem, current,
                                                           config.goal_tolerance))]
        choices = [i for i in pending if i not in rejected]
        if not choices:
            break
        occupants = {i: goal_occupants(problem, current, i, config.goal_clearance)
                     for i in choices}
        free = [i for i in choices if len(occupants[i]) == 0]
        if lookahead and not free:
            start = time.perf_counter()
            deadline = (start + config.search_time_budget - search_seconds
                        if config.search_time_budget else None)
            choice = buffers.plan_buffer_move(problem, geometry, current, samples, rng, config,
                                              exclude=rejected, max_nodes=config.search_nodes,
                                              deadline=deadline)
            search_seconds += time.perf_counter() - start
            if choice is None:  # no object that blocks a goal has a feasible spot
                failed += 1
                break
            i = j = choice.obj
            goal, spots, step_options, parked = None, choice.spots, choice.options, True
        else:
            i = int(rng.choice(free if config.prefer_free_goals and free else choices))
            step_options = _equal_choices(n, choices, free, occupants, config.prefer_free_goals)
            parked = bool(len(occupants[i]))
            if parked:
                j, goal = int(rng.choice(occupants[i])), None
                spots = storage_candidates(problem, current, j, rng, config, geometry)
            else:
                j, goal = i, problem.goal_pos[i]
                spots = goal[None]
        settled = yield from _try_placements(current, j, spots, config, goal)
        if settled is None:
            failed += 1
            rejected.add(i)
            continue
        rejected.clear()
        current = settled
        trajectory.append(current)
        moved.append(j)
        to_goal.append(not parked)
        options.append(step_options)
        reached.append(bool(np.linalg.norm(current[j] - problem.goal_pos[j])
                            <= config.goal_tolerance))
    return ExpertResult(
        positions=np.stack(trajectory), moved=np.array(moved, np.int32),
        to_goal=np.array(to_goal, bool), goal_reached=np.array(reached, bool),
        options=np.array(options, bool).reshape(len(moved), n),
        success=bool(np.all(at_goal(problem, current, config.goal_tolerance))),
        failed_attempts=failed)


def solve(problem: Problem, verify: Verifier, config: ExpertConfig = ExpertConfig(),
          seed: int | None = None, positions=None) -> ExpertResult:
    """Runs the expert on `problem` from `positions` (f[n,3], its start when None).

    Args:
      verify: checks batches of candidate placements (see `settle_verifier`).
      seed: seed of the expert's random choices (the problem's seed when None).
    """
    steps = expert_steps(problem, config, _rng(problem, seed), _validated_start(problem,
                                                                                 positions))
    try:
        request = next(steps)
        while True:
            request = steps.send(verify(*request))
    except StopIteration as done:
        return done.value


def solve_batch(problems: Sequence[Problem], verify_batch: BatchVerifier,
                config: ExpertConfig = ExpertConfig(), seeds: Sequence[int | None] | None = None,
                positions: Sequence | None = None, progress=None) -> list[ExpertResult]:
    """Runs the expert on M problems in lockstep: each round, every unfinished problem's
    next batch of candidates is verified in ONE `verify_batch` call (scenes x candidates).

    Args:
      verify_batch: see `settle_batch_verifier`, `footprint_batch_verifier`; it is called
        with the indices (into `problems`) of the problems asking this round.
      seeds: M seeds of the expert's random choices (each problem's seed when None).
      positions: M start arrangements f[n_m,3] (each problem's start when None).
      progress: an object with `update(k)` (e.g. tqdm), told of each finished problem.
    Returns:
      M ExpertResults, equal to `solve(problems[m], ..., seed=seeds[m])` for a verifier
      that judges each candidate on its own.
    """
    count = len(problems)
    seeds = [None] * count if seeds is None else list(seeds)
    starts = [None] * count if positions is None else list(positions)
    if len(seeds) != count or len(starts) != count:
        raise ValueError(f"solve_batch needs one seed and one start per problem; got "
                         f"{count} problems, {len(seeds)} seeds, {len(starts)} starts")
    steps = [expert_steps(p, config, _rng(p, s), _validated_start(p, x))
             for p, s, x in zip(problems, seeds, starts)]
    results: list = [None] * count
    requests = {}

    def advance(m, verdict=None):
        try:
            requests[m] = next(steps[m]) if verdict is None else steps[m].send(verdict)
        except StopIteration as done:
            requests.pop(m, None)
            results[m] = done.value
            if progress is not None:
                progress.update(1)

    for m in range(count):
        advance(m)
    while requests:
        asking = sorted(requests)
        verdicts = verify_batch(asking, *zip(*(requests[m] for m in asking)))
        if len(verdicts) != len(asking):
            raise ValueError(f"verify_batch answered {len(verdicts)} of {len(asking)} requests")
        for m, verdict in zip(asking, verdicts):
            advance(m, verdict)
    return results
