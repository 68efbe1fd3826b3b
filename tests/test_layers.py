"""The package layers: dependencies point down (eval -> train -> envs -> nerp_jax), the
floors inside envs point down too (robot -> expert -> physics -> world -> sim), the rooms
of eval keep to themselves (the loop imports neither the bench nor the reports), and no
module imports itself through others (no import circles), lazy imports included."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("nerp_jax", "envs", "train", "eval")
# which top-level packages each may import
ALLOWED = {"nerp_jax": {"nerp_jax"}, "envs": {"envs", "nerp_jax"},
           "train": {"train", "envs", "nerp_jax"}, "eval": {"eval", "train", "envs", "nerp_jax"}}
# the floors inside envs, lowest first: each imports only itself and those before it
ENVS_FLOORS = ("sim", "world", "physics", "expert", "robot")
ENVS_UTILITIES = ("envs.cli",)  # modules of envs that import no envs floor; anyone may import them
# the rooms of eval and which rooms each may import: the bench and the reports use the loop
EVAL_ROOMS = {"loop": {"loop"}, "bench": {"bench", "loop"}, "reports": {"reports", "loop"}}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def imports(path: Path, known: dict[str, Path]) -> set[str]:
    """Project modules that `path` imports (anywhere in the file)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                found.add(name)
    return found


def graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports. A module's own packages are left out: a
    submodule always runs its package's __init__ first, which is not a circle of ours."""
    known = modules()
    return {name: {dep for dep in imports(path, known)
                   if dep != name and not name.startswith(dep + ".")}
            for name, path in known.items()}


def test_layers_point_down():
    wrong = [f"{a} imports {b}" for a, deps in graph().items() for b in deps
             if b.split(".")[0] not in ALLOWED[a.split(".")[0]]]
    assert not wrong, wrong


def envs_floor(module: str) -> str | None:
    """The envs floor of `module` (None: not a module of an envs floor)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "envs" and parts[1] in ENVS_FLOORS else None


def test_envs_floors_point_down():
    modules = graph()
    assert {p.name for p in (ROOT / "envs").iterdir() if p.is_dir() and (p / "__init__.py").exists()
            } == set(ENVS_FLOORS), "a subpackage of envs not in ENVS_FLOORS"
    wrong = []
    for a, deps in modules.items():
        if a.split(".")[0] != "envs":
            continue
        for b in deps:
            if b.split(".")[0] != "envs" or b == "envs" or b in ENVS_UTILITIES:
                continue
            below = ENVS_FLOORS[:ENVS_FLOORS.index(envs_floor(a)) + 1] if envs_floor(a) else ()
            if envs_floor(b) not in below:
                wrong.append(f"{a} imports {b}")
    assert not wrong, wrong


def test_envs_utilities_import_no_floor():
    g = graph()
    wrong = [f"{u} imports {b}" for u in ENVS_UTILITIES for b in g[u] if envs_floor(b)]
    assert not wrong, wrong


def eval_room(module: str) -> str | None:
    """The eval room of `module` (None: not a module of an eval room)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "eval" and parts[1] in EVAL_ROOMS else None


def test_eval_rooms_keep_to_themselves():
    assert {p.name for p in (ROOT / "eval").iterdir() if p.is_dir() and (p / "__init__.py").exists()
            } == set(EVAL_ROOMS), "a subpackage of eval not in EVAL_ROOMS"
    wrong = [f"{a} imports {b}" for a, deps in graph().items() if eval_room(a) for b in deps
             if b.split(".")[0] == "eval" and eval_room(b) not in EVAL_ROOMS[eval_room(a)]]
    assert not wrong, wrong


def test_no_import_circles():
    g = graph()
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for dep in sorted(g[node]):
            if state.get(dep) == "open":
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep, stack + [dep])
        state[node] = "done"

    for node in sorted(g):
        if node not in state:
            visit(node, [node])
    assert not cycles, cycles


def test_graph_sees_imports():
    """The checker itself: it finds known edges (the settle runs on the world runner, which
    builds on the sim floor's runner, and the camera casts rays with the sim floor's MJX)."""
    g = graph()
    assert "envs.physics.world" in g["envs.physics.settle"]
    assert "envs.sim.runner" in g["envs.physics.world"]
    assert "envs.sim.mjx_import" in g["envs.world.camera"]
    assert "eval.loop.metrics" in g["eval.reports.results_files"]
