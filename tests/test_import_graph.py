"""The package's import graph: no circle between modules, and the rooms (subpackages and top-level
modules) in one order, every import pointing down it.

Read from the source (every ``import`` statement, inside functions too; those under
``if TYPE_CHECKING:`` are for type checkers and do not run), so a lazy import cannot hide a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "geoprop_fk"

#: Lowest first: a room imports only rooms before it. The boards sit below both the calibration
#: tools and the simulator that renders them; the camera model below everything that projects.
ROOMS = (
    "exceptions",
    "cli_options",
    "atomic_files",
    "_gl",
    "assets",
    "boards",
    "markers",
    "kinematics",
    "camera",
    "viz",
    "nn",
    "data",
    "sim",
    "policy",
    "calibration",
    "training",
    "evaluation",
    "experiment",
    "main_job",
    "cli",
    "",  # the package's __init__
)


def module_name(path: Path) -> str:
    parts = ("geoprop_fk", *path.relative_to(PACKAGE).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """The package modules ``path`` imports at run time (``from x import name`` of a submodule
    counts as importing that submodule)."""
    tree = ast.parse(path.read_text())
    typing_only = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING"
        for n in ast.walk(node)
    }
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out |= {m for m in (target, *(f"{target}.{a.name}" for a in node.names)) if m in modules}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in modules}
    out.discard(name)
    return out


def graph() -> dict[str, set[str]]:
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(p) for p in paths}
    return {module_name(p): imports_of(p, modules) for p in paths}


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_every_room_is_placed() -> None:
    assert {room(m) for m in graph()} == set(ROOMS)


def test_no_module_imports_a_module_that_imports_it_back() -> None:
    edges = graph()
    # a package's __init__ re-exports its modules, and they import their siblings through it: leave
    # the __init__ files out; what is left must be acyclic
    leaves = {m: {t for t in ts if t in edges and not _is_package(t)} for m, ts in edges.items() if not _is_package(m)}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in sorted(leaves[m]):
            if state.get(t) == 1:
                cycles.append([*stack[stack.index(t) :], t])
            elif t not in state:
                visit(t, [*stack, t])
        state[m] = 2

    for m in sorted(leaves):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c) for c in cycles)


def _is_package(module: str) -> bool:
    return (PACKAGE.parent / module.replace(".", "/") / "__init__.py").is_file()


def test_every_import_points_down_the_rooms() -> None:
    rank = {r: i for i, r in enumerate(ROOMS)}
    upward = sorted(
        f"{m} -> {t}"
        for m, targets in graph().items()
        for t in targets
        if room(t) != room(m) and rank[room(t)] > rank[room(m)]
    )
    assert not upward, f"imports from a lower room to a higher one (order {ROOMS}): {upward}"


def test_the_checks_see_a_circle_and_an_upward_import(tmp_path: Path, monkeypatch) -> None:
    """The graph reader finds lazy imports inside functions and skips TYPE_CHECKING blocks."""
    pkg = tmp_path / "geoprop_fk"
    (pkg / "camera").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "camera" / "__init__.py").write_text("")
    (pkg / "camera" / "a.py").write_text("def f():\n    from .b import g\n")
    (pkg / "camera" / "b.py").write_text("from .a import f\nfrom typing import TYPE_CHECKING\n")
    (pkg / "camera" / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import f\n")
    (pkg / "exceptions.py").write_text("from .camera import a\n")
    monkeypatch.setattr(f"{__name__}.PACKAGE", pkg)
    edges = graph()
    assert edges["geoprop_fk.camera.a"] == {"geoprop_fk.camera.b"}
    assert edges["geoprop_fk.camera.b"] == {"geoprop_fk.camera.a"} and edges["geoprop_fk.camera.c"] == set()
    with pytest.raises(AssertionError, match="geoprop_fk.camera.a -> geoprop_fk.camera.b -> geoprop_fk.camera.a"):
        test_no_module_imports_a_module_that_imports_it_back()
    with pytest.raises(AssertionError, match="geoprop_fk.exceptions -> geoprop_fk.camera.a"):
        test_every_import_points_down_the_rooms()
