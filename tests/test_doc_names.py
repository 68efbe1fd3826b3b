"""Every dotted name of the project that README.md, docs/*.md and the docstrings mention in
backticks (`nerp_jax.plan`, `envs.world.mesh_shapes.load_mesh_shape`, ...) exists."""

import ast
import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nerp_jax", "envs", "eval", "train")
NAME = re.compile(r"`((?:%s)(?:\.[A-Za-z_]\w*)+)" % "|".join(PACKAGES))


def _has(obj, attr: str) -> bool:
    """Whether `attr` is an attribute of `obj`, or a field of a dataclass or NamedTuple."""
    fields = getattr(obj, "__dataclass_fields__", None) or getattr(obj, "_fields", ())
    return hasattr(obj, attr) or attr in fields or attr in getattr(obj, "__annotations__", {})


def resolves(dotted: str) -> bool:
    """Whether `dotted` names a module, or an attribute (chain) of the longest importable
    module prefix."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            if not _has(obj, attr):
                return False
            obj = getattr(obj, attr, None)
        return True
    return False


def _texts():
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        yield path.name, path.read_text()
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                     ast.AsyncFunctionDef)):
                    doc = ast.get_docstring(node)
                    if doc:
                        yield str(path.relative_to(ROOT)), doc


def test_every_mentioned_name_exists():
    missing = sorted({(where, name.rstrip(".")) for where, text in _texts()
                      for name in NAME.findall(text) if not resolves(name.rstrip("."))})
    assert not missing, missing


def test_the_resolver_tells_a_missing_name():
    assert resolves("envs.world.mesh_shapes.load_mesh_shape")
    assert not resolves("envs.world.objects.load_mesh_shape")
    assert not resolves("nerp_jax.no_such_module.thing")
