"""Fuzzing the .POMDP reader (tests/fuzzing.py): mutated models give a model or a
:class:`CassandraError` naming the file and line, never another exception or a hang."""

from __future__ import annotations

from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from layers.pomdp.cassandra import CassandraError, parse, read
from tests.fuzzing import FUZZ, clear_error, corrupted_bytes, mutated

MODELS = Path(__file__).resolve().parents[2] / "kb" / "models"
TIGER = (MODELS / "tiger.pomdp").read_text()
DOCKING = (MODELS / "docking.pomdp").read_text()


@FUZZ
@given(st.one_of(mutated(TIGER), mutated(DOCKING)))
def test_mutated_models_give_a_model_or_a_clear_error(text):
    clear_error(lambda: parse(text, "fuzz.POMDP"), CassandraError, "fuzz.POMDP")


@FUZZ
@given(st.text(max_size=300))
def test_arbitrary_text_gives_a_clear_error(text):
    clear_error(lambda: parse(text, "fuzz.POMDP"), CassandraError, "fuzz.POMDP")


@FUZZ
@given(corrupted_bytes(TIGER.encode()))
def test_corrupted_files_give_a_clear_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("pomdp") / "bad.POMDP"
    path.write_bytes(data)
    clear_error(lambda: read(path), CassandraError, "bad.POMDP")
