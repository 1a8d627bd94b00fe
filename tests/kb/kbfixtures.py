"""Fixtures for kb tests: small scenarios written to a temporary directory, and a waiter copy.

A module of its own, not ``conftest.py``: tests elsewhere import ``conftest`` by name, and a
second ``conftest`` module here would shadow theirs. Test modules import the fixtures they use.
"""

from __future__ import annotations

import shutil
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
WAITER = REPO / "kb" / "waiter"

#: A 2-feature scenario: f1 in {a, b}, f2 in {x, y}; states ax, bx and the merged "y" state.
SMALL = """
[scenario]
name = "small"
discount = 0.9
initial = { ax = 1.0 }

[features]
f1 = ["a", "b"]
f2 = ["x", "y"]

[states]
ax = { f1 = "a", f2 = "x" }
bx = { f1 = "b", f2 = "x" }
y = { f1 = ["a", "b"], f2 = "y" }

[actions]
act1 = { program = "p1" }
act2 = { program = "p2", params = { k = 1 } }

[sources]
s1 = { categories = ["u", "v"] }
s2 = { categories = ["m", "n", "o"] }
"""


def _write_kb(root: Path, files: dict[str, str]) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (root / name).write_text(textwrap.dedent(text).lstrip(), encoding="utf-8")
    return root


@pytest.fixture(scope="session")
def write_kb():
    """write_kb(root, {file name: TOML text}) -> root, a scenario directory."""
    return _write_kb


@pytest.fixture(scope="session")
def small_text() -> str:
    return SMALL


@pytest.fixture(scope="session")
def waiter_dir() -> Path:
    if not WAITER.is_dir():
        pytest.skip(f"waiter scenario not found at {WAITER}")
    return WAITER


@pytest.fixture
def small(tmp_path: Path):
    """small(rules_text, **extra_files) -> directory of the small scenario with those rules."""

    def make(rules: str, scenario: str = SMALL, **extra: str) -> Path:
        return _write_kb(tmp_path / "small", {"scenario.toml": scenario, "model.toml": rules, **extra})

    return make


@pytest.fixture
def waiter_copy(tmp_path: Path):
    """waiter_copy(file, old, new) -> a copy of kb/waiter with one text replacement in one file."""
    if not WAITER.is_dir():
        pytest.skip(f"waiter scenario not found at {WAITER}")

    def make(file: str | None = None, old: str = "", new: str = "", count: int = 1) -> Path:
        root = tmp_path / "waiter"
        if root.exists():
            shutil.rmtree(root)
        shutil.copytree(WAITER, root)
        if file is not None:
            path = root / file
            text = path.read_text(encoding="utf-8")
            if old not in text:
                raise AssertionError(f"test setup: {old!r} not in {file}")
            path.write_text(text.replace(old, new, count), encoding="utf-8")
        return root

    return make
