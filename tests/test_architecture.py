"""The package's architecture, checked from its source (AST): layer order, no import cycle, no
function-level imports of the package's own modules or of required dependencies, no private names
imported across modules, no private attributes of other objects read, no ``assert`` for runtime checks,
no ``from x import *``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "shoulder_opt"

#: layer of each top-level module or subpackage: imports may only go to the same or a lower layer
LAYERS = {
    "errors": 0,
    "_validation": 0,
    "_plotting": 0,
    "status": 0,
    "geometry": 1,
    "actuators": 1,
    "hydraulics": 1,
    "so3": 2,
    "kinematics": 3,
    "dynamics": 3,
    "estimation": 4,
    "qp": 5,
    "allocation": 6,
    "trajectories": 7,
    "mpc": 8,
    "simulation": 9,
    "bench": 10,
    "studies": 10,
    "compilation": 10,
    "cli": 11,
}
#: the package root re-exports the public API; ``python -m shoulder_opt`` runs the CLI
TOP = {"__init__", "__main__"}
#: optional or heavy packages a function may import on first use (a guarded, lazy import)
LAZY_OK = {
    "matplotlib",
    "mujoco",
    "dask",
    "distributed",
    "pymoo",
    "optuna",
    "pandas",
    "pyarrow",
    "daqp",
    "piqp",
    "clarabel",
    "quadprog",
    "highspy",
    "qpsolvers",
    "cProfile",
    "pstats",
    "importlib",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _layer(module: str) -> int | None:
    parts = module.split(".")
    if len(parts) == 1:
        return None  # the package root
    head = parts[1]
    if head in TOP:
        return None
    return LAYERS[head]


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path):
    """Yield ``(target module, imported names, node, at_module_level)`` for every import."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    top_level = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, [], node, id(node) in top_level or _in_top_try(tree, node)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node, is_package)
            names = [a.name for a in node.names]
            yield target, names, node, id(node) in top_level or _in_top_try(tree, node)


def _in_top_try(tree: ast.Module, node: ast.AST) -> bool:
    """An import inside a module-level ``try`` / ``if`` (a guarded import) counts as module level."""
    for stmt in tree.body:
        if isinstance(stmt, (ast.Try, ast.If)):
            for sub in ast.walk(stmt):
                if sub is node:
                    return True
    return False


def _package_target(target: str, names: list[str]) -> list[str]:
    """The package modules an import refers to (``from shoulder_opt.x import y`` may import module y)."""
    out = []
    if target in MODULES:
        out.append(target)
    for name in names:
        if f"{target}.{name}" in MODULES:
            out.append(f"{target}.{name}")
    return out


def test_every_module_has_a_layer():
    missing = sorted({m.split(".")[1] for m in MODULES if "." in m} - set(LAYERS) - TOP)
    assert not missing, f"add these top-level modules to LAYERS: {missing}"


def test_imports_go_down_the_layers_only():
    bad = []
    for module, path in MODULES.items():
        own = _layer(module)
        if own is None:
            continue
        for target, names, node, _ in _imports(module, path):
            for dep in _package_target(target, names):
                layer = _layer(dep)
                if layer is not None and layer > own:
                    bad.append(f"{module} (layer {own}) imports {dep} (layer {layer}) at line {node.lineno}")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for module, path in MODULES.items():
        for target, names, _, _ in _imports(module, path):
            for dep in _package_target(target, names):
                if dep != module and not module.startswith(dep + "."):  # a package's own __init__
                    graph[module].add(dep)
    # Tarjan's strongly connected components
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_no_function_level_imports_except_optional_packages():
    bad = []
    for module, path in MODULES.items():
        for target, _, node, top in _imports(module, path):
            if top:
                continue
            root = target.split(".")[0]
            if root not in LAZY_OK:
                bad.append(f"{module}:{node.lineno} imports {target} inside a function")
    assert not bad, "\n".join(bad)


def test_no_private_names_imported_across_modules():
    bad = []
    for module, path in MODULES.items():
        for target, names, node, _ in _imports(module, path):
            if not target.startswith("shoulder_opt"):
                continue
            for name in names:
                if name.startswith("_") and not name.startswith("__") and f"{target}.{name}" not in MODULES:
                    bad.append(f"{module}:{node.lineno} imports private {target}.{name}")
    assert not bad, "\n".join(bad)


def test_no_private_attributes_of_other_objects():
    bad = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                owner = node.value
                if isinstance(owner, ast.Name) and owner.id in ("self", "cls"):
                    continue
                if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super":
                    continue
                bad.append(f"{module}:{node.lineno} reads {ast.unparse(node)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_assert_and_no_star_import(module):
    tree = ast.parse(MODULES[module].read_text())
    for node in ast.walk(tree):
        assert not isinstance(node, ast.Assert), f"{module}:{node.lineno}: assert used for a runtime check"
        if isinstance(node, ast.ImportFrom):
            assert all(a.name != "*" for a in node.names), f"{module}:{node.lineno}: from ... import *"


def _public_functions():
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
                yield module, node
            elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                for sub in node.body:
                    if isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef)) and (
                        not sub.name.startswith("_") or sub.name == "__init__"
                    ):
                        yield f"{module}.{node.name}", sub


def test_public_functions_are_annotated():
    bad = []
    for where, fn in _public_functions():
        args = fn.args.posonlyargs + fn.args.args + fn.args.kwonlyargs
        missing = [a.arg for a in args if a.annotation is None and a.arg not in ("self", "cls")]
        for extra in (fn.args.vararg, fn.args.kwarg):
            if extra is not None and extra.annotation is None:
                missing.append(extra.arg)
        if fn.returns is None:
            missing.append("return")
        if missing:
            bad.append(f"{where}.{fn.name}:{fn.lineno} lacks annotations for {missing}")
    assert not bad, f"{len(bad)} public functions not fully annotated:\n" + "\n".join(bad)
