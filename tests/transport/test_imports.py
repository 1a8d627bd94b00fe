"""Only layers/transport imports zenoh or mcap; the transport imports no other layer."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.test_layering import GROUND_FLOOR as BASE  # the package's ground floor: every layer may use it

REPO = Path(__file__).resolve().parents[2]
TRANSPORT_ONLY = {"zenoh", "mcap"}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_only_transport_imports_zenoh_or_mcap():
    offenders = []
    for root in ("layers", "sim"):
        for path in sorted((REPO / root).rglob("*.py")):
            if (REPO / "layers" / "transport") in path.parents:
                continue
            bad = {n for n in imported_modules(path) if n.split(".")[0] in TRANSPORT_ONLY}
            if bad:
                offenders.append(f"{path.relative_to(REPO)}: {sorted(bad)}")
    assert offenders == []


def test_transport_depends_on_no_other_layer():
    for path in sorted((REPO / "layers" / "transport").rglob("*.py")):
        for name in imported_modules(path):
            if (name.startswith("layers.") or name == "layers") and name not in BASE:
                assert name.startswith("layers.transport"), f"{path.name} imports {name}"
            assert not name.startswith("sim"), f"{path.name} imports {name}"
