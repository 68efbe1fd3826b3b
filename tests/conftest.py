"""Test tiers. The default run (`python -m pytest -q`) leaves out three marked tiers:

- `slow`: tests that take minutes on a 2-core CPU (`pytest -m slow`);
- `mjx`: tests that compile MJX programs of small scenes on the CPU (about a minute; CI
  runs them after the slow tier, `pytest -m mjx`);
- `gpu`: what to run on a machine with a GPU (`pytest -m gpu`): the MJX programs of Panda
  scenes (a quarter hour and more of compiling each on a 2-core CPU) and the full-size
  runs, marked `gpu`, and every `mjx` test.

`pytest -m "slow or mjx or gpu"` runs all of them.
"""

from __future__ import annotations

import jax
import pytest

TIERS = {
    "slow": "takes minutes on a 2-core CPU; left out of the default run",
    "mjx": "compiles MJX programs of small scenes (CPU, about a minute); left out of the default run",
    "gpu": "meant for the GPU machine (includes every mjx test); left out of the default run",
}


def pytest_configure(config):
    for name, text in TIERS.items():
        config.addinivalue_line("markers", f"{name}: {text}")


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drops every compiled program after each test module. XLA:CPU maps a few memory
    regions per loaded program, and the default run compiles thousands: one process
    holding them all passes the kernel's limit of memory maps (vm.max_map_count, 65530),
    and the next compile or cache load then dies with SIGSEGV inside XLA."""
    yield
    jax.clear_caches()


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("mjx") is not None:
            item.add_marker(pytest.mark.gpu)
