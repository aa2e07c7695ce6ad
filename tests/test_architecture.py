"""The house's rules, checked on the source: imports flow one way through the layers, no import
cycle (deferred imports included), and no module reaches into another's underscore names."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "robkinet"

#: module prefix → layer; a module may import only from its own layer or lower ones (the
#: longest matching prefix decides). docs/architecture.md draws the same picture.
LAYERS = {
    "robkinet._version": 0, "robkinet.errors": 0, "robkinet.validation": 0,
    "robkinet.checkpoint": 0, "robkinet.shipped": 0, "robkinet.nn": 0, "robkinet.config": 0,
    "robkinet.metrics": 0,
    "robkinet.kinematics": 1, "robkinet.kinematics.kernels": 1,
    "robkinet.robots": 2, "robkinet.collision": 2, "robkinet.shapes": 2,
    "robkinet.scenarios": 3, "robkinet.refine": 3,
    "robkinet.methods": 4, "robkinet.methods.lean": 4,
    "robkinet.training": 5, "robkinet.pretrained": 5, "robkinet.export": 5,
    "robkinet.experiments": 6, "robkinet.plots": 6,
    "robkinet.cli": 7, "robkinet.demo": 7, "robkinet.view": 7,
    "robkinet": 8,
}
#: private attributes of third-party objects that robkinet must touch, with the reason
FOREIGN_PRIVATE = {
    "_last_obs", "_n_updates", "_episode_num",  # stable-baselines3 DDPG state saved for resume
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(module: str, path: Path, node: ast.ImportFrom) -> list[str]:
    if node.level:
        pkg = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        base = ".".join(pkg[: len(pkg) - node.level + 1] + ([node.module] if node.module else []))
    else:
        base = node.module or ""
    if not base.startswith("robkinet"):
        return []
    targets = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES]
    return targets or [base]


def import_graph() -> dict[str, set[str]]:
    """module → the robkinet modules it imports anywhere in its body (deferred ones too)."""
    graph = {}
    for module, path in MODULES.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                deps.update(_resolve(module, path, node))
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("robkinet"))
        graph[module] = {d for d in deps if d != module}
    return graph


def layer(module: str) -> int:
    best = max((p for p in LAYERS if module == p or module.startswith(p + ".")), key=len)
    return LAYERS[best]


def test_every_module_has_a_layer():
    assert all(layer(m) is not None for m in MODULES)


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return [f"{m} (layer {layer(m)}) imports {d} (layer {layer(d)})"
            for m, deps in sorted(graph.items()) for d in sorted(deps) if layer(d) > layer(m)]


def find_cycles(graph: dict[str, set[str]]) -> list[str]:
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return cycles


def underscore_uses(source: str) -> list[str]:
    """``"LINE .name"`` for every attribute ``obj._name`` whose ``obj`` is not ``self``, ``cls``
    or ``super()`` (a dunder or a listed third-party private is fine)."""
    hits = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Attribute):
            continue
        name = node.attr
        if not name.startswith("_") or name.startswith("__") or name in FOREIGN_PRIVATE:
            continue
        owner = node.value
        if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
            continue
        if isinstance(owner, ast.Call) and getattr(owner.func, "id", None) == "super":
            continue
        hits.append(f"{node.lineno} .{name}")
    return hits


def test_imports_flow_down_the_layers_only():
    assert upward_imports(import_graph()) == []


def test_no_import_cycle():
    assert find_cycles(import_graph()) == []


@pytest.mark.parametrize("path", sorted(MODULES.values()), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_uses_another_objects_underscore_names(path):
    assert underscore_uses(path.read_text()) == []


def test_the_checks_can_fail():
    """Each rule sees what it is meant to see on a planted violation."""
    assert upward_imports({"robkinet.kinematics.chains": {"robkinet.cli"}}) != []
    assert find_cycles({"robkinet.a": {"robkinet.b"}, "robkinet.b": {"robkinet.a"}}) != []
    src = "def f(chain):\n    from robkinet.cli import main\n    return chain._forward(1), self._ok\n"
    assert underscore_uses(src) == ["3 ._forward"]
