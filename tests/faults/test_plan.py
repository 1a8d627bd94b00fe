"""Fault plans (layers/faults/plan.py): what names a fault, read from real TOML files."""

from __future__ import annotations

import pytest

from layers.faults import plan


def _write(tmp_path, text: str):
    path = tmp_path / "plan.toml"
    path.write_text(text)
    return path


def test_a_fault_id_that_is_not_one_key_chunk_names_its_line(tmp_path):
    path = _write(tmp_path, '[[faults]]\nat = 1\nkind = "blackout"\ntarget = "clock"\nid = "a/b"\n')
    with pytest.raises(plan.PlanError, match=r"plan\.toml:5: \[faults\.0\.id\] fault id 'a/b' must be one key chunk"):
        plan.load(path)
    path = _write(tmp_path, '[[faults]]\nat = 1\nkind = "kill"\ntarget = "filter"\nid = 7\n')
    with pytest.raises(plan.PlanError, match=r"\[faults\.0\.id\] expected a string, got 7"):
        plan.load(path)


def test_two_faults_of_one_id_are_refused(tmp_path):
    """Effect reports are latched per fault id: two faults of one id would share one report."""
    path = _write(tmp_path, '[[faults]]\nat = 1\nkind = "blackout"\ntarget = "clock"\nid = "x"\n\n'
                            '[[faults]]\nat = 2\nkind = "drop"\np = 0.5\ntarget = "clock"\nid = "x"\n')
    with pytest.raises(plan.PlanError, match=r"fault ids \['x'\] are given to more than one fault"):
        plan.load(path)
    named = _write(tmp_path, '[[faults]]\nat = 1\nkind = "blackout"\ntarget = "clock"\n\n'
                             '[[faults]]\nat = 2\nkind = "kill"\ntarget = "filter"\nid = "k"\n')
    assert [f.fault_id for f in plan.load(named).faults] == ["f0", "k"]
