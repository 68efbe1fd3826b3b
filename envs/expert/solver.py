"""The model-based expert of NeRP: the teacher of the demonstrations and a baseline.

It knows the ground truth (object ids, meshes, poses) and repeats, until every object is
within `goal_tolerance` of its goal or `max_steps_per_object * n` moves were made:

1. pick, uniformly at random, an object i that is not at its goal;
2. if i's goal footprint is occupied by other objects (exact convex footprint test,
   `envs.world.problems.objects_overlap`), pick one occupant j at random and move it to a
   random feasible storage spot; otherwise move i to its goal.

With `prefer_free_goals` (the default) step 1 draws among the pending objects whose goal
is free whenever there is one, so a blocker is parked only when every pending goal is
occupied: on a dependency graph made of disjoint cycles (the derangement problems of
`envs.world.problems`) this takes exactly n + #cycles moves, the optimum of `envs.expert.plan_length`
(e.g. 4 for a three-object cycle). `prefer_free_goals=False` is the paper's literal rule,
which wastes moves when it picks an object whose goal is blocked while another goal is
free.

Storage spots: `num_storage_samples` spots are drawn at once, uniformly over the table
top, with the occupant's fixed yaw; those whose footprint leaves the table (minus
`edge_margin`) or comes closer than `storage_clearance` to another object are dropped
(exact footprint tests, after a vectorised bounding-circle prefilter), as are spots
outside the Panda's top-down reach (`storage_reach`). With
`avoid_goals`, spots that would block a pending goal are tried last. The survivors are
verified in batches of `settle_batch` with the physics settle (`envs.physics.settle`), and the
first valid one is executed. A goal move is verified the same way, and it must also
settle within `goal_tolerance` of the goal (an object that slides or tips away from its
goal is not counted as placed). The executed move
takes the settled positions of all objects as the new state, so the expert never
relies on a placement the simulator rejected. Moves the settle rejects (e.g. an object
the Panda cannot reach top-down) count as failed attempts, not as steps; the object
picked is then skipped until some move succeeds, and the expert gives up when every
pending object was skipped or after `max_failed_attempts` failures.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from envs.world.problems import Problem, objects_overlap, placed_footprint

# Verifier: (positions before the move f64[n,3], candidate positions f64[B,n,3], moved
# object ids int[B]) -> (settled positions f64[B,n,3], valid bool[B]).
Verifier = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Behaviour of the model-based expert (metres)."""

    goal_tolerance: float = 0.005  # an object is at its goal within this distance (paper: 5 mm)
    max_steps_per_object: int = 2  # step limit = this x n (paper: same limit as NeRP, 2 N)
    num_storage_samples: int = 256  # storage spots drawn at once per storage move
    settle_batch: int = 8  # candidate placements verified per settle call
    max_settle_batches: int = 4  # settle calls per storage move before it counts as failed
    storage_clearance: float = 0.01  # least footprint gap of a storage spot to other objects
    goal_clearance: float = 0.002  # a goal is occupied when another footprint is this close
    edge_margin: float = 0.02  # storage footprints stay this far inside the table edges
    storage_reach: tuple[float, float] = (0.30, 0.78)  # xy distance range of storage spots
    # from the Panda base at the world origin (m): its top-down reach, as in ProblemConfig
    avoid_goals: bool = True  # try storage spots that block no pending goal first
    prefer_free_goals: bool = True  # pick among objects whose goal is free first (False: paper)
    max_failed_attempts: int = 8  # rejected moves tolerated before the expert gives up

    def __post_init__(self):
        for name in ("num_storage_samples", "settle_batch", "max_settle_batches",
                     "max_steps_per_object"):
            if getattr(self, name) < 1:
                raise ValueError(f"ExpertConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("goal_tolerance", "storage_clearance", "goal_clearance", "edge_margin"):
            if getattr(self, name) < 0:
                raise ValueError(f"ExpertConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.storage_reach[0] < self.storage_reach[1]:
            raise ValueError(f"ExpertConfig.storage_reach must be 0 <= lo < hi, got "
                             f"{self.storage_reach}")


@dataclasses.dataclass(frozen=True)
class ExpertResult:
    """One expert run. T = number of executed moves.

    Attributes:
      positions: f64[T+1,n,3] true bottom-centre positions before each move and at the end.
      moved: int32[T] the object moved at each step.
      to_goal: bool[T] True for a move to the object's goal, False for a storage move.
      goal_reached: bool[T] the moved object ended within goal_tolerance of its goal.
      options: bool[T,n] the objects the expert's rule could equally have moved at step t
        (it draws uniformly among them): the pending objects with a free goal when there
        are any (`prefer_free_goals`), else the occupants of pending goals; the moved
        object is always one of them.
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


def _blocked(problem: Problem, j: int, spots: np.ndarray, others: list[tuple[int, np.ndarray]],
             clearance: float) -> np.ndarray:
    """bool[K]: object j at each spot comes within `clearance` of any (k, pos_k) in others."""
    shape_j, yaw_j = problem.shapes[j], problem.yaw[j]
    blocked = np.zeros(len(spots), dtype=bool)
    for k, pos_k in others:
        reach = shape_j.footprint_radius + problem.shapes[k].footprint_radius + clearance
        close = np.flatnonzero(np.linalg.norm(spots[:, :2] - pos_k[:2], axis=1) <= reach)
        for c in close[~blocked[close]]:  # exact test only where the circles meet
            blocked[c] = objects_overlap(shape_j, spots[c], yaw_j, problem.shapes[k], pos_k,
                                         problem.yaw[k], margin=clearance)
    return blocked


def storage_candidates(problem: Problem, positions: np.ndarray, j: int,
                       rng: np.random.Generator, config: ExpertConfig) -> np.ndarray:
    """f64[K',3] feasible storage spots for object j, random order, best class first.

    Feasible: footprint inside the table shrunk by edge_margin, centre within
    storage_reach of the Panda base, and at least storage_clearance away from every
    other object's current footprint. With
    avoid_goals, spots clear of every other pending object's goal come first.
    """
    n, half, centre = problem.num_objects, problem.table_half_extents, problem.table_center
    xy = centre + rng.uniform(-1.0, 1.0, (config.num_storage_samples, 2)) * half
    spots = np.concatenate([xy, np.full((len(xy), 1), problem.table_height)], axis=1)
    foot = placed_footprint(problem.shapes[j], np.zeros(3), problem.yaw[j])  # [V,2] at origin
    limit = half - config.edge_margin
    inside = np.all(np.abs(xy[:, None, :] + foot[None] - centre) <= limit, axis=(1, 2))
    reach = np.linalg.norm(xy, axis=1)
    lo, hi = config.storage_reach
    spots = spots[inside & (reach >= lo) & (reach <= hi)]
    others = [(k, positions[k]) for k in range(n) if k != j]
    spots = spots[~_blocked(problem, j, spots, others, config.storage_clearance)]
    if config.avoid_goals and len(spots):
        pending = ~at_goal(problem, positions, config.goal_tolerance)
        goals = [(k, problem.goal_pos[k]) for k in range(n) if k != j and pending[k]]
        on_goal = _blocked(problem, j, spots, goals, config.goal_clearance)
        spots = np.concatenate([spots[~on_goal], spots[on_goal]])
    return spots


def _try_placements(positions: np.ndarray, j: int, spots: np.ndarray, verify: Verifier,
                    config: ExpertConfig, goal=None):
    """Settles object j at the spots batch by batch; the first valid outcome or None.

    With `goal` f[3], an outcome is valid only if j settled within goal_tolerance of it.
    """
    for b in range(config.max_settle_batches):
        batch_spots = spots[b * config.settle_batch:(b + 1) * config.settle_batch]
        if len(batch_spots) == 0:
            return None
        batch = np.repeat(positions[None], len(batch_spots), axis=0)
        batch[:, j] = batch_spots
        settled, valid = verify(positions, batch, np.full(len(batch_spots), j, np.int32))
        if goal is not None:
            valid = valid & (np.linalg.norm(settled[:, j] - goal, axis=-1)
                             <= config.goal_tolerance)
        ok = np.flatnonzero(valid)
        if len(ok):
            return np.asarray(settled[ok[0]], dtype=np.float64)
    return None


def footprint_verifier(problem: Problem, clearance: float = 0.0) -> Verifier:
    """A physics-free Verifier: placements stay where they are put, valid when the moved
    object's footprint is inside the table and `clearance` (m) away from all others.

    Exact but static (no settling, no reachability): for tests and quick dry runs.
    """
    from envs.world.problems import footprint_inside_table

    def verify(current, batch, moved):
        del current  # static placements: the arrangement before the move does not matter
        valid = np.zeros(len(batch), dtype=bool)
        for b, (positions, j) in enumerate(zip(batch, moved)):
            valid[b] = footprint_inside_table(
                problem.table_center, problem.table_half_extents, problem.shapes[j],
                positions[j], problem.yaw[j]) and not any(
                objects_overlap(problem.shapes[j], positions[j], problem.yaw[j],
                                problem.shapes[k], positions[k], problem.yaw[k], clearance)
                for k in range(problem.num_objects) if k != j)
        return np.asarray(batch, np.float64), valid

    return verify


def settle_verifier(scene, settle_config=None) -> Verifier:
    """A Verifier running `envs.physics.settle.settle_placements` on `scene`."""
    from envs.physics import settle

    config = settle.SettleConfig() if settle_config is None else settle_config

    def verify(current, batch, moved):
        result = settle.settle_placements(scene, batch, config, moved=moved,
                                          current_positions=current)
        return np.asarray(result.positions, np.float64), np.asarray(result.valid, bool)

    return verify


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


def solve(problem: Problem, verify: Verifier, config: ExpertConfig = ExpertConfig(),
          seed: int | None = None, positions=None) -> ExpertResult:
    """Runs the expert on `problem` from `positions` (its start when None).

    Args:
      verify: checks batches of candidate placements (see `settle_verifier`).
      seed: seed of the expert's random choices (the problem's seed when None).
    """
    n = problem.num_objects
    current = np.array(problem.start_pos if positions is None else positions, np.float64)
    if current.shape != (n, 3) or not np.all(np.isfinite(current)):
        raise ValueError(f"positions must be finite with shape ({n}, 3), got {current.shape}")
    rng = np.random.default_rng([max(problem.seed, 0) if seed is None else seed, 0xE4])
    trajectory, moved, to_goal, reached, options, failed = [current], [], [], [], [], 0
    rejected: set[int] = set()  # objects whose move failed in the current state
    while len(moved) < config.max_steps_per_object * n and failed <= config.max_failed_attempts:
        pending = [int(i) for i in np.flatnonzero(~at_goal(problem, current,
                                                           config.goal_tolerance))]
        choices = [i for i in pending if i not in rejected]
        if not choices:
            break
        occupants = {i: goal_occupants(problem, current, i, config.goal_clearance)
                     for i in choices}
        free = [i for i in choices if len(occupants[i]) == 0]
        i = int(rng.choice(free if config.prefer_free_goals and free else choices))
        step_options = _equal_choices(n, choices, free, occupants, config.prefer_free_goals)
        if len(occupants[i]):
            j, goal = int(rng.choice(occupants[i])), None
            spots = storage_candidates(problem, current, j, rng, config)
        else:
            j, goal = i, problem.goal_pos[i]
            spots = goal[None]
        settled = _try_placements(current, j, spots, verify, config, goal)
        if settled is None:
            failed += 1
            rejected.add(i)
            continue
        rejected.clear()
        current = settled
        trajectory.append(current)
        moved.append(j)
        to_goal.append(j == i)
        options.append(step_options)
        reached.append(bool(np.linalg.norm(current[j] - problem.goal_pos[j])
                            <= config.goal_tolerance))
    return ExpertResult(
        positions=np.stack(trajectory), moved=np.array(moved, np.int32),
        to_goal=np.array(to_goal, bool), goal_reached=np.array(reached, bool),
        options=np.array(options, bool).reshape(len(moved), n),
        success=bool(np.all(at_goal(problem, current, config.goal_tolerance))),
        failed_attempts=failed)
