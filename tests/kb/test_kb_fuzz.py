"""Fuzzing the knowledge base (tests/fuzzing.py): mutated scenario files, loaded and compiled
(``kb.load``, hierarchy included, and ``kb.compile_model``), give a model or a :class:`KbError` naming a
file of the scenario, never another exception or a hang.

The small scenario of kbfixtures takes many examples (each loads in milliseconds); the waiter
takes a few per run (a second each), one mutated file at a time."""

from __future__ import annotations

import shutil
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from layers import kb
from layers.kb import KbError
from tests.fuzzing import FUZZ, clear_error, mutated
from tests.kb.kbfixtures import SMALL, WAITER

TOML_TOKENS = ("=", "[", "]", "{", "}", "\"", "'", ",", "#", "[[rules]]", "[states]", "nan", "inf", "-inf",
               "-1", "0", "1e999", "2.0", "true", "\"\"", "[]", "{}", "\"*\"", "\"tabel_A\"", "\n[scenario]\n",
               "discount = 1.5", "op = \"scal\"", "p = -0.5", "\"\\u0000\"", "1979-05-27", "0x10")
RULES = """
[[rules]]
action = "act1"
source = "s1"
feature = "f1"
op = "observe"
p = { a = { u = 0.8, v = 0.2 }, b = { u = 0.3, v = 0.7 } }
"""
FILES = sorted(p.name for p in WAITER.glob("*.toml") if p.name not in ("programs.toml", "world.toml",
                                                                        "speech_sphinx.toml"))


def _load(root: Path) -> None:
    kb.compile_model(kb.load(root))     # the hierarchy, if any, is loaded with the scenario


@FUZZ
@given(st.sampled_from(("scenario.toml", "model.toml")), st.data())
def test_mutated_small_scenarios_give_a_model_or_a_clear_error(tmp_path_factory, which, data):
    root = tmp_path_factory.mktemp("small")
    texts = {"scenario.toml": SMALL, "model.toml": RULES}
    texts[which] = data.draw(mutated(texts[which], TOML_TOKENS))
    for name, text in texts.items():
        (root / name).write_text(text, encoding="utf-8")
    clear_error(lambda: _load(root), KbError, str(root))


@settings(FUZZ, max_examples=10)
@given(st.sampled_from(FILES), st.data())
def test_mutated_waiter_files_give_a_model_or_a_clear_error(tmp_path_factory, name, data):
    root = tmp_path_factory.mktemp("waiter")
    for p in WAITER.glob("*.toml"):
        shutil.copyfile(p, root / p.name)
    path = root / name
    path.write_text(data.draw(mutated(path.read_text(encoding="utf-8"), TOML_TOKENS)), encoding="utf-8")
    clear_error(lambda: _load(root), KbError, str(root))


@settings(FUZZ, max_examples=40)
@given(st.binary(max_size=200))
def test_binary_garbage_gives_a_clear_error(tmp_path_factory, data):
    root = tmp_path_factory.mktemp("garbage")
    (root / "scenario.toml").write_bytes(data)
    (root / "model.toml").write_text(RULES)
    clear_error(lambda: _load(root), KbError, str(root))


def test_a_scenario_that_is_not_utf8_is_listed_and_named(tmp_path):
    bad = tmp_path / "latin"
    bad.mkdir()
    (bad / "scenario.toml").write_bytes(b'[scenario]\ndescription = "caf\xe9"\n')
    other = tmp_path / "odd"
    other.mkdir()
    (other / "scenario.toml").write_text("scenario = 5\n")
    found = {f.name: f.description for f in kb.scenarios({"LAYERS_KB": str(tmp_path)})}
    assert found["latin"].startswith("(scenario.toml does not parse") and found["odd"] == ""
    e = clear_error(lambda: kb.load(bad), KbError, str(bad / "scenario.toml"))
    assert "not UTF-8 text: byte 0xe9 at offset 29" in str(e) and ":2:" in str(e)
