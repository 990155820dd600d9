"""heliform_core stays pure: no sockets, event loops, Zenoh, mavutil or simulator imports in it."""

from __future__ import annotations

import ast
from pathlib import Path

FORBIDDEN = ("socket", "asyncio", "zenoh", "pymavlink.mavutil", "vehicle_sim", "selectors", "threading")


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def test_core_imports_nothing_io_bound() -> None:
    files = sorted(Path(__file__).resolve().parent.parent.joinpath("heliform_core").rglob("*.py"))
    assert files
    bad = {
        f"{p.name}: {name}"
        for p in files
        for name in _imports(p)
        if any(name == f or name.startswith(f + ".") for f in FORBIDDEN)
    }
    assert not bad, f"heliform_core imports I/O or simulator modules: {sorted(bad)}"
