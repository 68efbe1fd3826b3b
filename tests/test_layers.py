"""The package layers: dependencies point down (eval -> train -> envs -> nerp_jax), and no
module imports itself through others (no import circles), lazy imports included."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("nerp_jax", "envs", "train", "eval")
# which top-level packages each may import
ALLOWED = {"nerp_jax": {"nerp_jax"}, "envs": {"envs", "nerp_jax"},
           "train": {"train", "envs", "nerp_jax"}, "eval": {"eval", "train", "envs", "nerp_jax"}}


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
    """The checker itself: it finds a known edge (the closed loop's executors import the
    settle)."""
    assert "envs.physics.settle" in graph()["eval.executors"]
