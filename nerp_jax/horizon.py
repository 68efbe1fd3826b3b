"""The planning horizon: how many imagined steps a problem of K objects is given.

The paper gives a simulated scene of K objects a budget of 2K steps and a real robot K+1
("NeRP Planning Algorithm"). Every place that needs the rule calls `horizon_steps`.
"""

from __future__ import annotations

HORIZON_MODES = ("2K", "K+1")


def check_horizon_mode(mode: str) -> str:
    """Returns `mode` if it is one of HORIZON_MODES, else raises ValueError."""
    if mode not in HORIZON_MODES:
        raise ValueError(f"horizon mode must be one of {HORIZON_MODES}, got {mode!r}")
    return mode


def horizon_steps(mode: str, num_objects):
    """Steps allowed for `num_objects` objects under `mode` ("2K": 2K, "K+1": K+1).

    `num_objects` may be a Python int (a static scan length over N slots) or an integer
    jax/numpy array (a problem's own count inside jitted code); the result has its type.
    """
    check_horizon_mode(mode)
    return 2 * num_objects if mode == "2K" else num_objects + 1


def steps_per_object(mode: str) -> int:
    """Moves the budget allows each object on average: 2 for "2K", 1 for "K+1"."""
    return 2 if check_horizon_mode(mode) == "2K" else 1
