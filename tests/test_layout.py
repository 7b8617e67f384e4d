"""The package's layers: each subpackage imports only the layers below it (as its ``__init__``
says), there are no import cycles between modules, and the 0.1 flat module names still import."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "kamambare"

#: layer → the layers (and top-level modules) it may import
ALLOWED = {
    "robot": {"robot", "errors", "progress"},
    "mechanics": {"mechanics", "robot", "errors", "progress"},
    "optimise": {"optimise", "mechanics", "robot", "errors", "progress"},
    "gait": {"gait", "optimise", "mechanics", "robot", "errors", "parallel", "progress"},
    "output": {"output", "optimise", "robot", "errors", "parallel", "progress", "__version__"},
    "check": {"check", "output", "mechanics", "robot", "errors", "progress"},
    "sweep": {"sweep", "gait", "output", "robot", "errors", "parallel", "progress"},
}


def _module_name(path: Path, pkg: Path = PKG) -> str:
    rel = path.relative_to(pkg.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, pkg: Path = PKG) -> set[str]:
    """Absolute names of the kamambare modules that ``path`` imports (at any depth)."""
    name = _module_name(path, pkg)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("kamambare"):
                if node.module:  # "from .. import x" imports x, not the package's own names
                    out.add(mod)
                out.update(f"{mod}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("kamambare"))
    return out


def _modules(pkg: Path = PKG) -> dict[str, Path]:
    return {_module_name(p, pkg): p for p in pkg.rglob("*.py")}


def layer_violations(pkg: Path = PKG) -> list[str]:
    """Every import of a layer module that reaches a layer it may not import."""
    bad = []
    for name, path in _modules(pkg).items():
        parts = name.split(".")
        if len(parts) < 3 or parts[1] not in ALLOWED:
            continue
        for imp in _imports(path, pkg):
            ip = imp.split(".")
            target = ip[1] if len(ip) > 1 else "__init__"
            if target not in ALLOWED[parts[1]]:
                bad.append(f"{name} imports {imp}")
    return sorted(bad)


def test_each_layer_imports_only_the_layers_below_it():
    bad = layer_violations()
    assert not bad, "\n".join(bad)


def test_the_layer_check_can_fail(tmp_path):
    """The same check on a copy of two layers where a robot module imports the gait layer."""
    fake = tmp_path / "kamambare"
    for layer in ("robot", "gait"):
        (fake / layer).mkdir(parents=True)
        (fake / layer / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "gait" / "planner.py").write_text("from ..robot.model import x\n")
    (fake / "robot" / "model.py").write_text("from ..gait.planner import plan_cycle\nx = 1\n")
    assert layer_violations(fake) == ["kamambare.robot.model imports kamambare.gait.planner",
                                      "kamambare.robot.model imports kamambare.gait.planner.plan_cycle"]


def test_no_import_cycles_between_modules():
    mods = _modules()
    graph = {n: {i for i in _imports(p) if i in mods and i != n} for n, p in mods.items()}
    # a package's __init__ re-exporting its own submodules is not a cycle of concern
    for n in graph:
        graph[n] = {m for m in graph[n] if not (m.startswith(n + ".") or n.startswith(m + "."))}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(n: str, stack: list[str]) -> bool:
        state[n] = 1
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycle.extend(stack[stack.index(m):] + [m])
                return True
            if m not in state and visit(m, stack + [m]):
                return True
        state[n] = 2
        return False

    for n in sorted(graph):
        if n not in state and visit(n, [n]):
            break
    assert not cycle, " → ".join(cycle)


def test_every_layer_says_what_it_may_import():
    for layer in ALLOWED:
        doc = ast.get_docstring(ast.parse((PKG / layer / "__init__.py").read_text())) or ""
        assert "May import" in doc, layer


@pytest.mark.parametrize("old, new", [("kamambare.scenario", "kamambare.gait.scenario"),
                                      ("kamambare.model", "kamambare.robot.model"),
                                      ("kamambare.coupled", "kamambare.optimise.coupled")])
def test_the_flat_names_of_0_1_still_import(old, new):
    code = (f"import warnings; warnings.simplefilter('error', DeprecationWarning)\n"
            f"try:\n    import {old}\nexcept DeprecationWarning as w:\n    print('warned', w)\n"
            f"warnings.simplefilter('ignore')\nimport {old} as a, {new} as b\n"
            f"assert a is b, (a, b)\nassert b.__spec__.name == '{new}', b.__spec__.name\nprint('same')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert f"moved to {new}" in out and "same" in out


def test_every_subpackage_goes_into_the_wheel():
    """pyproject.toml lists the packages by name: a subpackage left out is missing from the wheel and
    the sdist's install (kamambare.check was: `kamambare simulate` then failed with ModuleNotFoundError
    in a wheel install while every test from the checkout passed)."""
    import tomllib

    listed = set(tomllib.loads((PKG.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    subpackages = {_module_name(p.parent / "__init__.py") for p in PKG.rglob("__init__.py")}
    assert subpackages - listed == set()
