"""The packages form a strict layering (docs/architecture.md, "Packages and their dependencies"):
no module imports a package above its own, every package it imports is declared in its
package.xml, the node framework (amb_driver.framework) imports nothing else of amb_driver, and no
module a node process loads at start-up imports python-control (it costs a node about 2.5 s of
start-up and drags in scipy.signal and matplotlib).

The imports are read from the sources with ``ast``, every import statement anywhere in a module
(inside functions too) for the layering, and the module-level ones for what a node loads."""

from __future__ import annotations

import ast
import os
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

WORKSPACE = Path(os.environ["AMB_WORKSPACE"])

#: Each package's layer: a module may import packages of its own layer or below. rectifier_control
#: reuses the all-pass and peak-filter design of ch. 3 (amb_control.allpass, the filter of eq. 3.12
#: and eq. 8.18-8.19) and identification's frequency response, so it sits above amb_control, beside
#: nothing; amb_bringup orchestrates everything and is on top.
LAYERS = {"amb_msgs": 0, "amb_driver": 1, "amb_ident": 2, "amb_control": 3, "rectifier_control": 4,
          "amb_bringup": 5}
PYTHON_PACKAGES = [name for name in LAYERS if name != "amb_msgs"]
FRAMEWORK = "amb_driver.framework"
#: What the framework may use of amb_driver besides itself: the package's error types.
FRAMEWORK_MAY_USE = ("amb_driver.errors",)
#: Modules that never import python-control at module level, with everything they import so.
NO_CONTROL = "control"


def package_sources(root: Path = WORKSPACE / "src") -> dict[str, str]:
    """Module name -> source text of every module of the Python packages."""
    sources = {}
    for package in PYTHON_PACKAGES:
        base = root / package / package
        for path in sorted(base.rglob("*.py")):
            parts = path.relative_to(base.parent).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            sources[name] = path.read_text()
    return sources


def imports(module: str, source: str, *, module_level_only: bool = False) -> Iterator[tuple[str, int]]:
    """(imported module, line) for every import statement in ``source``. ``module_level_only``
    skips imports inside functions and classes (what importing the module does not execute). The
    house writes absolute imports only; a relative one is reported as the module itself, so the
    checks below cannot be escaped by one."""
    tree = ast.parse(source)
    for node in _flatten(tree.body) if module_level_only else ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = f"relative import in {module}" if node.level else node.module or ""
            yield target, node.lineno
            for alias in node.names:  # `from amb_driver import rig` imports amb_driver.rig
                yield f"{target}.{alias.name}", node.lineno


def _flatten(body: list[ast.stmt]) -> Iterator[ast.stmt]:
    """The statements importing a module runs: its body, into if/try/with blocks, not into
    functions or classes, and not into ``if TYPE_CHECKING:``."""
    for stmt in body:
        if isinstance(stmt, ast.If):
            if isinstance(stmt.test, ast.Name) and stmt.test.id == "TYPE_CHECKING":
                continue
            yield from _flatten(stmt.body + stmt.orelse)
        elif isinstance(stmt, ast.Try):
            yield from _flatten(stmt.body + stmt.orelse + stmt.finalbody
                                + [s for h in stmt.handlers for s in h.body])
        elif isinstance(stmt, ast.With):
            yield from _flatten(stmt.body)
        else:
            yield stmt


def top(name: str) -> str:
    return name.split(".")[0]


def _first_per_line(found: Iterator[tuple[str, int]]) -> Iterator[tuple[str, int]]:
    """One import per statement line: ``from a.b import c, d`` is one finding, not three."""
    seen = set()
    for target, line in found:
        if line not in seen:
            seen.add(line)
            yield target, line


def within(name: str, prefixes: tuple[str, ...]) -> bool:
    """Whether ``name`` is one of ``prefixes`` or inside one."""
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def layering_violations(sources: Mapping[str, str]) -> list[str]:
    """Every import of a package above the importer's layer, and every import of the framework
    reaching into the rest of amb_driver; one finding per import statement."""
    problems: dict[tuple[str, int], str] = {}
    for module, source in sources.items():
        own = top(module)
        for target, line in imports(module, source):
            other = top(target)
            if other in LAYERS and LAYERS[other] > LAYERS[own]:
                problems.setdefault((module, line), f"{module}:{line}: imports {target} ({other} is above {own})")
            if within(module, (FRAMEWORK,)) and other == "amb_driver" and target != "amb_driver" \
                    and not within(target, (FRAMEWORK,) + FRAMEWORK_MAY_USE):
                problems.setdefault((module, line), f"{module}:{line}: the node framework imports {target}")
    return list(problems.values())


def undeclared_dependencies(sources: Mapping[str, str], root: Path = WORKSPACE / "src") -> list[str]:
    """Every project package a module imports that its package.xml does not declare."""
    declared = {}
    for package in PYTHON_PACKAGES:
        manifest = parse_package(str(root / package / "package.xml"))
        declared[package] = {d.name for d in manifest.exec_depends + manifest.build_depends}
    problems = []
    for module, source in sources.items():
        own = top(module)
        for target, line in _first_per_line(imports(module, source)):
            other = top(target)
            if other in LAYERS and other != own and other not in declared[own]:
                problems.append(f"{module}:{line}: imports {other}, not declared in {own}/package.xml")
    return problems


def loads_python_control(sources: Mapping[str, str], start: str) -> list[str] | None:
    """The chain of module-level imports by which importing ``start`` imports python-control, or
    None if it does not."""
    chains = {start: [start]}
    todo = [start]
    while todo:
        module = todo.pop()
        for target, _ in imports(module, sources[module], module_level_only=True):
            if top(target) == NO_CONTROL:
                return chains[module] + [target]
            # importing a.b.c runs a, a.b and a.b.c
            parts = target.split(".")
            for i in range(1, len(parts) + 1):
                name = ".".join(parts[:i])
                if name in sources and name not in chains:
                    chains[name] = chains[module] + [name]
                    todo.append(name)
    return None


def node_modules(sources: Mapping[str, str]) -> list[str]:
    """Every module a node process starts from: those in a ``nodes`` subpackage, and the
    framework (every node imports it)."""
    return [m for m in sources if ".nodes." in m or within(m, (FRAMEWORK,))]


def test_no_package_imports_a_package_above_it():
    assert layering_violations(package_sources()) == []


def test_an_added_upward_import_is_caught():
    """The check fails on what it is meant to catch: an import of amb_control added to a driver
    module (inside a function, where it hid before), of amb_bringup added to amb_ident, and a
    framework module reaching into the plant."""
    sources = dict(package_sources())
    sources["amb_driver.backends"] += "\n\ndef _late():\n    from amb_control.lqgi import file_sha256\n"
    sources["amb_ident.hoarx"] += "\nimport amb_bringup.scenario\n"
    sources["amb_driver.framework.qos"] += "\nfrom amb_driver import simulator\n"
    problems = layering_violations(sources)
    assert any(p.startswith("amb_driver.backends:") and "amb_control.lqgi" in p for p in problems), problems
    assert any(p.startswith("amb_ident.hoarx:") and "amb_bringup" in p for p in problems), problems
    assert any(p.startswith("amb_driver.framework.qos:") and "amb_driver.simulator" in p for p in problems)
    assert len(problems) == 3, problems


def test_every_imported_package_is_declared_in_package_xml():
    assert undeclared_dependencies(package_sources()) == []


def test_an_undeclared_import_is_caught():
    sources = dict(package_sources())
    sources["amb_ident.hoarx"] += "\nimport rectifier_control.circuit\n"
    problems = undeclared_dependencies(sources)
    assert problems and all("rectifier_control" in p for p in problems), problems


def test_manifests_declare_no_package_above_their_own():
    """What colcon sees: each manifest's project dependencies are strictly below its package, so
    the graph has no cycle."""
    for package in PYTHON_PACKAGES:
        manifest = parse_package(str(WORKSPACE / "src" / package / "package.xml"))
        for dep in manifest.exec_depends + manifest.build_depends:
            if dep.name in LAYERS:
                assert LAYERS[dep.name] < LAYERS[package], f"{package} declares {dep.name}"


@pytest.mark.parametrize("module", node_modules(package_sources()))
def test_no_node_process_loads_python_control(module):
    sources = package_sources()
    chain = loads_python_control(sources, module)
    assert chain is None, " -> ".join(chain)


def test_a_node_importing_python_control_is_caught():
    sources = dict(package_sources())
    sources["amb_driver.framework.wire"] = "import control\n" + sources["amb_driver.framework.wire"]
    chain = loads_python_control(sources, "amb_control.nodes.addon_node")
    assert chain is not None and chain[-1] == "control" and "amb_driver.framework.wire" in chain


def test_the_house_writes_absolute_imports():
    relative = [f"{m}:{line}" for m, s in package_sources().items() for target, line in imports(m, s)
                if target.startswith("relative import")]
    assert relative == []
