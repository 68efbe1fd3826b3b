"""The shipped model (nerp_jax/default_model) keeps its parameter tree and its outputs.

`default_model_outputs.npz` beside this file holds fixed inputs and the outputs the
networks gave on them when the model was exported: a scene of 8 slots (2 of them
padding) and three cloud pairs (overlapping, touching, apart), plus the parameter tree
as "path shape" strings.
"""

from pathlib import Path

import jax
import numpy as np
import pytest

from nerp_jax.checkpoint import load_model
from nerp_jax.graph import scene_graph_from_nodes
from nerp_jax.models import CollisionNet, NeRPCore, init_params

FIXTURE = Path(__file__).with_name("default_model_outputs.npz")


@pytest.fixture(scope="module")
def shipped():
    params, config = load_model()
    return params, config, dict(np.load(FIXTURE))


def _tree(params):
    return sorted(f"{jax.tree_util.keystr(path)} {tuple(leaf.shape)}"
                  for path, leaf in jax.tree_util.tree_leaves_with_path(params))


def test_parameter_tree_unchanged(shipped):
    params, config, recorded = shipped
    assert _tree(params) == recorded["parameter_tree"].tolist()
    fresh = jax.eval_shape(lambda k: init_params(k, config), jax.random.PRNGKey(0))
    assert _tree(fresh) == recorded["parameter_tree"].tolist()


def test_core_outputs_unchanged(shipped):
    params, config, recorded = shipped
    core = NeRPCore(config)
    nodes, mask = recorded["nodes"], recorded["mask"]
    encoded = core.apply(params["core"], scene_graph_from_nodes(nodes, mask),
                         method=NeRPCore.encode)
    z = encoded.nodes["embedding"]
    select = core.apply(params["core"], z, method=NeRPCore.select_logits)
    delta = core.apply(params["core"], z, True, method=NeRPCore.propose)
    goal = core.apply(params["core"], z, delta, method=NeRPCore.goal_logits)
    for name, value in (("z", z), ("select_logits", select), ("delta", delta),
                        ("goal_logits", goal)):
        np.testing.assert_allclose(np.asarray(value), recorded[name], rtol=1e-4, atol=1e-4,
                                   err_msg=name)


@pytest.mark.parametrize("aggregation", ["dense", "segment"])
def test_collision_outputs_unchanged(shipped, aggregation):
    params, config, recorded = shipped
    net = CollisionNet(config, aggregation=aggregation)
    logits = jax.jit(jax.vmap(lambda a, b: net.apply(params["collision"], a, b)))(
        recorded["points_a"], recorded["points_b"])
    np.testing.assert_allclose(np.asarray(logits), recorded["collision_logits"],
                               rtol=1e-4, atol=1e-3)
