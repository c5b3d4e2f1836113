"""The layers read like the data flow (docs/architecture.md, "Layers"): every import in the tree, the ones inside
functions included, points down or sideways within its layer, never up.

    top (CLI, trials, the virtual world, studies) ─▶ anything below
    web ─▶ gcs, core          service (offboard/service/) ─▶ gcs, core          sim_bridge ─▶ gcs, core
    gcs (the MAVLink ground layer: links, microservices, mission items, frames, modes) ─▶ core
    core (offboard/model, controllers, compensators, estimators, references, types) ─▶ core only
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gcs", "sim_bridge", "web", "offboard")
CORE = ("offboard.model", "offboard.controllers", "offboard.compensators", "offboard.estimators", "offboard.inner_loop",
        "offboard.references", "offboard.types", "offboard.numba_cache")
SERVICE = ("offboard.service",)
ALLOWED = {
    "core": {"core"},
    "gcs": {"gcs", "core"},
    "sim_bridge": {"sim_bridge", "gcs", "core"},
    "service": {"service", "gcs", "core"},
    "web": {"web", "gcs", "core"},
    "top": {"top", "service", "sim_bridge", "web", "gcs", "core"},
}


def _within(module: str, prefixes) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def layer_of(module: str) -> str | None:
    """The layer of one of our modules (None: not ours)."""
    if module == "offboard" or _within(module, CORE):
        return "core"
    if _within(module, SERVICE):
        return "service"
    for pkg in ("gcs", "sim_bridge", "web"):
        if _within(module, (pkg,)):
            return pkg
    if _within(module, ("offboard",)):
        return "top"
    return None


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import statement in the file, at any depth."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = _module_name(path)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:                      # relative: resolve against this module's package
                base = me.split(".")[: -node.level] if path.name != "__init__.py" else me.split(".")[
                    : len(me.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
    return out


def _sources():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def violations() -> list[str]:
    bad = []
    for path in _sources():
        me = _module_name(path)
        mine = layer_of(me)
        for line, mod in imports_of(path):
            theirs = layer_of(mod)
            if theirs is not None and theirs not in ALLOWED[mine]:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {mine} module {me} imports {mod} ({theirs})")
    return bad


def test_every_import_points_down_the_layers():
    bad = violations()
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


@pytest.mark.parametrize(("module", "layer"), [
    ("offboard.controllers.registry", "core"), ("offboard.types", "core"), ("offboard", "core"),
    ("gcs.modes", "gcs"), ("sim_bridge.vehicle", "sim_bridge"), ("web.server", "web"),
    ("offboard.service", "service"), ("offboard.cli", "top"), ("numpy", None),
])
def test_the_layer_table(module, layer):
    assert layer_of(module) == layer


def test_the_checker_sees_an_import_inside_a_function(tmp_path, monkeypatch):
    """A lazy import is an import: the check parses every statement, not only the module's top."""
    pkg = tmp_path / "offboard" / "model"
    pkg.mkdir(parents=True)
    f = pkg / "bad.py"
    f.write_text("def f():\n    from sim_bridge.simulate import simulate\n    return simulate\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path, raising=False)
    assert imports_of(f) == [(2, "sim_bridge.simulate")]
