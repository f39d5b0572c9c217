"""The layers of docs/architecture.md, read off the source: what each library package may import of ours,
and the size limits that keep modules readable in one sitting."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pg_torchrl"

# package (or module) -> the parts of pg_torchrl it may import; the first matching prefix rules
ALLOWED = [
    ("value.functional", ("_checks",)),
    ("objectives.functional", ("_checks",)),
    ("value", ("value", "_checks")),
    ("objectives", ("objectives", "value", "_defaults", "_checks")),
    ("optim", ("optim", "_checks")),
    ("updates", ("updates", "objectives", "value", "optim", "data", "_defaults", "_checks")),
    ("models", ("_sampling", "_checks")),
    ("_sampling", ()),
    ("data", ("_checks",)),
    ("envs", ("envs", "value.functional", "_checks", "_env_ids")),
    ("testing", ("testing",)),
    ("_defaults", ()),
    ("_checks", ()),
    ("_env_ids", ()),
    ("app", None),  # the application reads the whole library
    ("", ()),  # pg_torchrl/__init__.py: lazy re-exports only, through importlib
]


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        name = ".".join(p for p in parts if p != "__init__")
        yield name, path


def _ours(tree: ast.AST, name: str, path: Path) -> set[str]:
    """The pg_torchrl modules ``tree`` imports (without the package prefix), relative imports resolved."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("pg_torchrl")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")[: len(name.split(".")) - node.level + (path.name == "__init__.py")]
                module = ".".join(["pg_torchrl", *base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            if module.startswith("pg_torchrl"):
                found.add(module)
    return {m.removeprefix("pg_torchrl").lstrip(".") for m in found} - {""}


def _rule(name: str):
    for prefix, allowed in ALLOWED:
        if name == prefix or name.startswith(prefix + ".") or prefix == "":
            return prefix, allowed
    raise AssertionError(name)


@pytest.mark.parametrize("name, path", list(_modules()), ids=[n or "pg_torchrl" for n, _ in _modules()])
def test_each_module_imports_only_its_layer(name, path):
    prefix, allowed = _rule(name)
    if allowed is None:
        return
    imported = _ours(ast.parse(path.read_text()), name, path)
    bad = sorted(m for m in imported if not any(m == a or m.startswith(a + ".") for a in allowed))
    assert not bad, f"pg_torchrl.{name} ({prefix or 'top level'} layer) imports {bad}; allowed: {allowed}"


def test_the_rules_see_an_upward_import():
    tree = ast.parse("from pg_torchrl.app.config import ConfigError\nimport pg_torchrl.models")
    assert _ours(tree, "objectives.ppo", PACKAGE / "objectives" / "ppo.py") == {"app.config", "models"}


@pytest.mark.parametrize("name, path", list(_modules()), ids=[n or "pg_torchrl" for n, _ in _modules()])
def test_modules_and_classes_stay_readable(name, path):
    source = path.read_text()
    assert len(source.splitlines()) <= 400, f"{path.relative_to(PACKAGE.parent)}: {len(source.splitlines())} lines"
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ClassDef):
            size = node.end_lineno - node.lineno + 1
            assert size <= 150, f"{path.relative_to(PACKAGE.parent)}: class {node.name} is {size} lines"
