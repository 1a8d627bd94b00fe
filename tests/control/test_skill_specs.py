"""The skills and their states are listed once, in layers/control/skills.py; the rest agrees."""

from __future__ import annotations

from typing import get_args

import pytest

from layers.control.skills import OUTCOMES, SKILLS, Param, SkillError, SkillSpec, SkillState
from layers.filter import tracker
from layers.sequencer import executive
from layers.sequencer.tick import SkillEvent, State
from layers.transport import messages
from sim import skills as sim_skills


def test_the_outcomes_are_the_terminal_skill_states():
    assert OUTCOMES == ("succeeded", "failed", "aborted")
    assert tracker.OUTCOMES is OUTCOMES
    assert set(executive.OUTCOME.values()) == set(OUTCOMES)


def test_the_wire_says_what_the_control_layer_says():
    """The transport imports no layer, so its literal types are checked against SkillState here."""
    assert get_args(messages.SkillState) == tuple(s.value for s in SkillState)
    assert messages.TERMINAL_SKILL_STATES == frozenset(OUTCOMES)
    assert get_args(messages.Outcome) == OUTCOMES
    assert get_args(messages.SequencerState) == tuple(executive.NODE_STATE[s] for s in State)


def test_a_skill_event_takes_a_skill_state():
    assert SkillEvent("g", "aborted").terminal and not SkillEvent("g", "running").terminal
    with pytest.raises(ValueError, match=r"skill event for 'g': status 'done', expected one of \('accepted', "):
        SkillEvent("g", "done")


def test_the_simulated_robot_implements_every_skill_as_specified():
    assert sorted(s.name for s in sim_skills.SKILLS) == sorted(SKILLS)
    for impl in sim_skills.SKILLS:
        spec = SKILLS[impl.name]
        assert impl.resources == spec.resources
        params = impl.params if isinstance(impl.params, tuple) and impl.params else None
        if params is not None:  # built per world for DriveToPos and PlaceObject (their choices)
            assert [(p.name, p.kind) for p in params] == [(p.name, p.kind) for p in spec.params]


def test_a_robot_narrows_the_parameters_to_its_world():
    spec = SkillSpec("Beep", (Param("tone", str), Param("volume", float, 0.5)), frozenset({"voice"}))
    assert (spec.required, spec.optional) == (("tone",), ("volume",))
    narrowed = spec.robot_params({"tone": ("a", "b")}, {"tone": "a"})
    assert narrowed == (Param("tone", str, "a", ("a", "b")), Param("volume", float, 0.5))
    with pytest.raises(SkillError, match="skill Beep: no parameter 'volum'; did you mean 'volume'"):
        spec.robot_params(defaults={"volum": 1.0})
