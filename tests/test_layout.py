"""Imports run one way: no module of services/ imports from a higher floor than its own, the floors as
docs/layout.md lists them. Read with ast only (nothing is imported), so it takes a fraction of a second."""
import ast
import fnmatch
import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.pure  # in this process only: no subprocess, socket or judgment of time

ROOT = Path(__file__).resolve().parents[1]
SERVICES = ROOT / "services"
# Imports allowed to run back up (at most 2, each with its reason): none today.
BACK_UP: dict[tuple[str, str], str] = {}


def floors(page: Path = ROOT / "docs" / "layout.md") -> list[list[str]]:
    """The numbered list under "Which way imports run": per floor, lowest first, its names (`graph`, `plant/*`)."""
    text = page.read_text().split("## Which way imports run", 1)[1]
    items = re.findall(r"^\d+\. (.*(?:\n   .*)*)", text, re.M)
    return [re.findall(r"`([^`]+)`", item) for item in items]


FLOORS = floors()


def floor_of(module: str) -> int | None:
    """1-based floor of a module ("plant/core"): the highest floor with a name that matches it."""
    found = [i + 1 for i, names in enumerate(FLOORS) for name in names if fnmatch.fnmatchcase(module, name)]
    return max(found) if found else None


def modules() -> dict[str, Path]:
    return {p.relative_to(SERVICES).with_suffix("").as_posix(): p for p in SERVICES.rglob("*.py")}


MODULES = modules()


def _target(dotted: str) -> str | None:
    """The module of services/ that `services.a.b[.name]` names (a package's __init__ for a package)."""
    parts = dotted.split(".")[1:]
    while parts:
        name = "/".join(parts)
        for candidate in (name, name + "/__init__"):
            if candidate in MODULES:
                return candidate
        parts = parts[:-1]
    return "__init__"


def imports(module: str, source: str):
    """(line, module imported) for every import of services/ in `source`, functions' bodies included."""
    package = ["services", *module.split("/")[:-1]]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name == "services" or name.startswith("services."):
                target = _target(name)
                if target != module:
                    yield node.lineno, target


def up(module: str, source: str) -> list[str]:
    """The imports of `module` that run up to a higher floor, as "module:line -> target (floor a -> b)"."""
    mine = floor_of(module)
    return [f"{module}:{line} -> {target} (floor {mine} -> {floor_of(target)})"
            for line, target in imports(module, source)
            if (floor_of(target) or 0) > mine and (module, target) not in BACK_UP]


def test_the_floors_are_read_from_the_page():
    assert len(FLOORS) == 6 and "graph" in FLOORS[0] and "plant/*" in FLOORS[1] and "launch" in FLOORS[5]
    assert len(BACK_UP) <= 2


def test_every_module_has_a_floor():
    assert [m for m in MODULES if floor_of(m) is None] == [], "place it in docs/layout.md's floors"


def test_no_import_runs_up_a_floor():
    found = [line for m, p in sorted(MODULES.items()) for line in up(m, p.read_text())]
    assert found == [], "\n".join(found)


@pytest.mark.parametrize("module, source", [
    ("plant/core", "from services import launch\n"),
    ("ground/rct", "def f():\n    import services.compose\n"),
    ("schedule", "from services.mesh.shell import Shell\n"),
    ("onboard/core", "from ..inprocess import run\n"),
])
def test_an_import_from_above_is_caught(module, source):
    assert up(module, source), source
