"""The README's quick start is what CI runs; the tree keeps its architecture."""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _quick_start() -> list[str]:
    text = (REPO / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```\n(.*?)\n```", section, flags=re.S)


def test_quick_start_is_two_commands_and_ci_runs_the_second():
    commands = _quick_start()
    assert len(commands) == 2, commands
    assert all("\n" not in c for c in commands)
    assert commands[1] in (REPO / ".ci" / "run").read_text()
    assert "pip install -e ." in commands[0] and "layers " in commands[0]


def test_ci_installs_what_the_readme_says_the_tests_need():
    test_command = _quick_start()[1]
    ci = (REPO / ".ci" / "run").read_text()
    assert "'.[test,asr]'" in test_command          # the speech recogniser's tests run in CI
    assert "apt-get install -y -qq espeak-ng" in ci and "command -v espeak-ng" in ci
    assert "apt-get install -y espeak-ng" in (REPO / "README.md").read_text()


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_only_transport_imports_zenoh_or_mcap_and_cores_stay_pure():
    for path in (REPO / "layers").rglob("*.py"):
        rel = path.relative_to(REPO).as_posix()
        names = _imports(path)
        top = {n.split(".")[0] for n in names}
        if not rel.startswith("layers/transport/"):
            assert not top & {"zenoh", "mcap"}, f"{rel} imports zenoh or mcap"
        if rel.startswith("layers/pomdp/"):
            assert not any(n.startswith(("layers.transport", "layers.cli", "sim")) for n in names), rel
