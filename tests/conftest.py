"""Test tiers. The default run (`python -m pytest -q`) leaves out three marked tiers:

- `slow`: tests that take minutes on a 2-core CPU (`pytest -m slow`);
- `mjx`: tests that compile MJX programs of mesh scenes (minutes on a CPU);
- `gpu`: what to run on a machine with a GPU (`pytest -m gpu`); every `mjx` test is in it.

`pytest -m "slow or mjx or gpu"` runs all of them.
"""

from __future__ import annotations

import pytest

TIERS = {
    "slow": "takes minutes on a 2-core CPU; left out of the default run",
    "mjx": "compiles MJX programs of mesh scenes; left out of the default run",
    "gpu": "meant for the GPU machine (includes every mjx test); left out of the default run",
}


def pytest_configure(config):
    for name, text in TIERS.items():
        config.addinivalue_line("markers", f"{name}: {text}")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("mjx") is not None:
            item.add_marker(pytest.mark.gpu)
