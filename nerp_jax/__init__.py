"""NeRP-JAX: neural rearrangement planning for unknown objects (the robot-side library).

Segmented per-object clouds in (`Observation`), a pick-and-place action out (`plan`).
This package never imports mujoco: it runs on real camera data. Importing it turns on
JAX's persistent compilation cache in the user's cache directory (`nerp_jax.compile_cache`).
"""

from nerp_jax.compile_cache import enable_default_cache

from nerp_jax.alignment import align, object_features
from nerp_jax.baselines import (BaselineConfig, heuristic_plan, plan_baseline,
                                plan_baseline_batch, random_plan)
from nerp_jax.config import PlanConfig
from nerp_jax.graph import SceneGraph, node_features, scene_graph, scene_graph_from_nodes
from nerp_jax.models import CollisionNet, ModelConfig, NeRPCore, init_params
from nerp_jax.planner import check_inputs, plan, plan_batch
from nerp_jax.types import Observation, PlanResult, make_observation

COMPILE_CACHE_DIR = enable_default_cache()

__all__ = [
    "BaselineConfig", "CollisionNet", "ModelConfig", "NeRPCore", "Observation",
    "PlanConfig", "PlanResult", "SceneGraph", "align", "check_inputs", "heuristic_plan",
    "init_params", "make_observation", "node_features", "object_features", "plan",
    "plan_baseline", "plan_baseline_batch", "plan_batch", "random_plan", "scene_graph",
    "scene_graph_from_nodes",
]
