"""How the expert's candidate placements are checked: one problem, or many in one call.

A `Verifier` checks B candidate arrangements of one problem; a `BatchVerifier` checks the
candidates of several problems (scenes x candidates) in one call, which is what the
lockstep expert (`envs.expert.solver.solve_batch`) issues once per round. Each comes in a
physics-free form (exact footprints, for tests and dry runs) and a physics form (the
settle of `envs.physics.settle`).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from envs.world.problems import Problem, footprint_inside_table, objects_overlap

# Verifier: (positions before the move f64[n,3], candidate positions f64[B,n,3], moved
# object ids int[B]) -> (settled positions f64[B,n,3], valid bool[B]).
Verifier = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
# BatchVerifier: (problem indices int[R], R positions before f64[n_r,3], R candidates
# f64[B_r,n_r,3], R moved ids int[B_r]) -> R (settled f64[B_r,n_r,3], valid bool[B_r]).
BatchVerifier = Callable[[Sequence[int], Sequence[np.ndarray], Sequence[np.ndarray],
                          Sequence[np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]


def footprint_verifier(problem: Problem, clearance: float = 0.0) -> Verifier:
    """A physics-free Verifier: placements stay where they are put, valid when the moved
    object's footprint is inside the table and `clearance` (m) away from all others.

    Exact but static (no settling, no reachability): for tests and quick dry runs.
    """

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


def _settle_setup(settle_config, reach, cull_box):
    """(SettleConfig, reachability verifier, culling box) with their defaults filled in:
    the config's Panda top-down reach (envs.physics.reach) and the largest generated table
    (envs.physics.settle_model.problem_cull_box)."""
    from envs.physics import settle, settle_model

    config = settle.SettleConfig() if settle_config is None else settle_config
    return (config, config.reach() if reach is None else reach,
            settle_model.problem_cull_box() if cull_box is None else cull_box)


def settle_verifier(scene, settle_config=None, reach=None, cull_box=None) -> Verifier:
    """A Verifier running `envs.physics.settle.settle_placements` on `scene` (reach: its
    reachability verifier, cull_box: its culling box; None: the defaults of
    `_settle_setup`)."""
    from envs.physics import settle

    config, reach, cull_box = _settle_setup(settle_config, reach, cull_box)

    def verify(current, batch, moved):
        result = settle.settle_placements(scene, batch, config, moved=moved,
                                          current_positions=current, reach=reach,
                                          cull_box=cull_box)
        return np.asarray(result.positions, np.float64), np.asarray(result.valid, bool)

    return verify


def batch_of(verifiers: Sequence[Verifier]) -> BatchVerifier:
    """A BatchVerifier that calls problem r's own Verifier on its request (in turn)."""

    def verify_batch(indices, currents, candidates, moved):
        return [verifiers[i](c, b, m) for i, c, b, m in zip(indices, currents, candidates,
                                                            moved)]

    return verify_batch


def footprint_batch_verifier(problems: Sequence[Problem], clearance: float = 0.0
                             ) -> BatchVerifier:
    """`footprint_verifier` over many problems (pure geometry: no physics to batch)."""
    return batch_of([footprint_verifier(p, clearance) for p in problems])


def settle_batch_verifier(scenes: Sequence, settle_config=None, reach=None,
                          cull_box=None) -> BatchVerifier:
    """A BatchVerifier settling every request of a round in one
    `envs.physics.settle.settle_scenes` call per object count (MJX stacks scenes of one
    layout; the C backend runs each candidate with C MuJoCo); reach, cull_box as for
    `settle_verifier`."""
    from envs.physics import settle

    config, reach, cull_box = _settle_setup(settle_config, reach, cull_box)

    def verify_batch(indices, currents, candidates, moved):
        out: list = [None] * len(indices)
        by_count: dict[int, list[int]] = {}
        for r, i in enumerate(indices):
            by_count.setdefault(scenes[i].problem.num_objects, []).append(r)
        for rows in by_count.values():
            results = settle.settle_scenes([scenes[indices[r]] for r in rows],
                                           [candidates[r] for r in rows], config,
                                           moved=[moved[r] for r in rows],
                                           current_positions=[currents[r] for r in rows],
                                           reach=reach, cull_box=cull_box)
            for r, result in zip(rows, results):
                out[r] = (np.asarray(result.positions, np.float64),
                          np.asarray(result.valid, bool))
        return out

    return verify_batch
