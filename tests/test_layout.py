"""The package's layout rules (docs/architecture.md), read from the code's own imports.

Every import counts, those under ``TYPE_CHECKING`` and inside functions too: they are design
dependencies all the same.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

SNAPD = Path(__file__).resolve().parents[1] / "snapd"

# Each unit may import only units of a lower rank (and itself): the list in docs/architecture.md.
RANK = {
    "snapd": 0,
    "errors": 0,
    "logs": 1,
    "collector": 1,
    "domain": 1,
    "estimator": 2,
    "config": 3,
    "wire": 3,
    "rounds": 4,
    "formats": 4,
    "store": 5,
    "sim": 5,
    "http": 6,
    "daemon": 7,
    "cli": 8,
    "__main__": 9,
}
# Libraries that would tie a unit to the event loop or the web server.
FORBIDDEN = {
    "estimator": {"asyncio", "aiohttp", "serial", "serial_asyncio", "pydantic", "sqlite3"},
    "sim": {"aiohttp"},
    "wire": {"aiohttp", "numpy", "scipy"},
    "formats": {"numpy", "scipy", "aiohttp", "asyncio"},
    "domain": {"numpy", "scipy", "aiohttp", "asyncio", "pydantic", "sqlite3"},
}
# Packages with a face (``__init__`` with ``__all__``): other units import only the face.
FACES = {"wire", "rounds", "formats", "store", "sim", "daemon", "estimator"}


def module_name(path: Path) -> str:
    parts = ("snapd", *path.relative_to(SNAPD).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in SNAPD.rglob("*.py")}


def unit(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "snapd"


def imports(path: Path) -> Iterator[tuple[str, int]]:
    """Every module this file imports, with its line: ``from a import b`` is ``a.b`` when that
    is a module, else ``a``."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                full = f"{node.module}.{alias.name}"
                yield (full if full in MODULES else node.module), node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno


def graph() -> dict[str, set[str]]:
    return {
        name: {dep for dep, _ in imports(path) if dep in MODULES and dep != name}
        for name, path in MODULES.items()
    }


def test_every_unit_has_a_rank() -> None:
    assert {unit(m) for m in MODULES} <= set(RANK), "a new top-level module or package needs a place"


def test_imports_point_one_way() -> None:
    wrong = []
    for name, path in MODULES.items():
        for dep, line in imports(path):
            if dep.startswith("snapd") and dep in MODULES:
                u, v = unit(name), unit(dep)
                if u != v and RANK[v] >= RANK[u]:
                    wrong.append(f"{path.relative_to(SNAPD.parent)}:{line} {u} imports {v}")
    assert wrong == []


@pytest.mark.parametrize("owner", sorted(FORBIDDEN))
def test_units_stay_free_of_what_they_must_not_know(owner: str) -> None:
    wrong = [
        f"{path.relative_to(SNAPD.parent)}:{line} imports {dep}"
        for name, path in MODULES.items()
        if unit(name) == owner
        for dep, line in imports(path)
        if dep.split(".")[0] in FORBIDDEN[owner]
    ]
    assert wrong == []


def face_names(package: str) -> set[str]:
    """The names a package's ``__init__`` lists in ``__all__`` (modules it offers included)."""
    tree = ast.parse((SNAPD / package / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets
        ):
            return {ast.literal_eval(e) for e in ast.walk(node.value) if isinstance(e, ast.Constant)}
    raise AssertionError(f"snapd/{package}/__init__.py has no __all__")


def test_other_units_import_a_package_only_through_its_face() -> None:
    offered = {face: face_names(face) for face in FACES}
    wrong = []
    for name, path in MODULES.items():
        for dep, line in imports(path):
            v = unit(dep) if dep.startswith("snapd.") else ""
            if v in FACES and unit(name) != v and dep != f"snapd.{v}":
                if dep.count(".") == 2 and dep.rsplit(".", 1)[1] in offered[v]:
                    continue  # a module the face offers as a namespace (``from snapd.wire import frames``)
                wrong.append(f"{path.relative_to(SNAPD.parent)}:{line} imports {dep}")
    assert wrong == []


def test_no_import_circles() -> None:
    """Tarjan's strongly connected components of the module graph: each must be one module."""
    edges = graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert circles == []


def test_the_top_level_holds_a_handful_of_plain_modules() -> None:
    plain = sorted(p.name for p in SNAPD.glob("*.py"))
    assert len(plain) < 10, plain


def test_no_wait_uses_asyncio_wait_for() -> None:
    # On Python 3.11, asyncio.wait_for loses a cancel that arrives in the step its awaitable
    # completes (fixed in 3.12 by building it on asyncio.timeout): a stop then waits for ever.
    users = [
        str(path.relative_to(SNAPD))
        for path in sorted(SNAPD.rglob("*.py"))
        if "asyncio.wait_for(" in path.read_text(encoding="utf-8")
    ]
    assert users == [], f"use `async with asyncio.timeout(...)` instead of asyncio.wait_for in {users}"


TESTS = Path(__file__).resolve().parent
# A deadline given as a bare number: asyncio.timeout(5), wait_for(x, 5), timeout=5, timeout_s: float
# = 5, monotonic() + 5. Each must go through tests.timeouts.scaled, so that SNAPD_TEST_TIMEOUT_SCALE
# stretches every one of them on a busy machine.
_BARE_DEADLINE = (
    r"asyncio\.timeout\(\d|monotonic\(\) \+ \d|(?<![\w])timeout=\d|(?<![\w])timeout_s: float = \d|"
    r"\bwait_(for|until|round)\(.*(?<![\w])timeout_s=\d|_round_ended\(.*(?<![\w])timeout_s=\d|"
    r"\bwait_for\((?:[^(),\n]|\([^()\n]*\))*,\s*\d[\d_.]*\)"
)


def test_every_deadline_in_the_tests_scales() -> None:
    import re

    bare = re.compile(_BARE_DEADLINE)
    found = [
        f"{path.relative_to(TESTS)}:{number}: {line.strip()}"
        for path in sorted(TESTS.rglob("*.py"))
        if path.name != "test_layout.py"
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if bare.search(line) and "not a deadline" not in line
    ]
    assert found == [], "wrap these in tests.timeouts.scaled(...):\n" + "\n".join(found)
