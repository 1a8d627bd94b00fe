"""The registry: key expression -> message type and QoS."""

from __future__ import annotations

import pytest

from layers.transport import foxglove as fx
from layers.transport import messages as m
from layers.transport import registry as reg
from layers.transport.keyexpr import KeyExprError


def test_every_message_type_has_a_stream():
    kinds = {s.kind for s in reg.STREAMS} | {s.reply for s in reg.STREAMS if s.reply}
    assert kinds == set(m.ALL_TYPES) | set(fx.SCHEMAS)


@pytest.mark.parametrize(
    "key, kind",
    [
        ("clock", m.Clock),
        ("control/localization", m.Localization),
        ("control/skill/drive/goal", m.SkillGoal),
        ("control/skill/*/goal", m.SkillGoal),
        ("control/skill/grasp/status", m.SkillStatus),
        ("filter/belief", m.Belief),
        ("reasoner/decide", m.DecideRequest),
        ("sim/truth/utterance", m.TruthUtterance),
        ("faults/drop/control/speech", m.FaultEvent),
        ("faults/**", m.FaultEvent),
        ("diagnostics/filter", m.Diagnostics),
    ],
)
def test_type_for(key, kind):
    assert reg.type_for(key) is kind


def test_queryable_stream_names_its_reply():
    s = reg.stream_for("reasoner/decide")
    assert (s.kind, s.reply) == (m.DecideRequest, m.Decision)


def test_qos_measurements_drop_commands_block():
    for key in ("control/localization", "control/speech", "control/activity", "control/force_torque"):
        q = reg.qos_for(key)
        assert not q.block and not q.reliable
    for key in ("control/skill/drive/goal", "reasoner/decision", "sequencer/executed", "reasoner/decide"):
        q = reg.qos_for(key)
        assert q.block and q.reliable and q.priority == "interactive_high"
    for key in ("clock", "filter/belief", "filter/features"):
        assert reg.qos_for(key).latched


@pytest.mark.parametrize(
    "key, match",
    [
        ("control/localisation", r"key 'control/localisation' is not a key of the registry; did you mean 'control/localization'\?"),
        ("filter/beleif", r"did you mean 'filter/belief'\?"),
        ("control/skill/drive/gaol", r"did you mean 'control/skill/\*/goal'\?"),
        ("control/skill/**", r"spans streams of different types"),
        ("nothing/like/this/at/all", r"is not a key of the registry$"),
    ],
)
def test_unknown_keys_suggest_the_closest(key, match):
    with pytest.raises(reg.UnknownKey, match=match):
        reg.type_for(key)


def test_full_and_relative_keys():
    assert reg.full_key("robot", "control/skill/drive/goal") == "robot/control/skill/drive/goal"
    assert reg.full_key("lab/r2", "clock") == "lab/r2/clock"
    assert reg.relative_key("lab/r2", "lab/r2/filter/belief") == "filter/belief"
    with pytest.raises(reg.UnknownKey, match="not under namespace 'robot'"):
        reg.relative_key("robot", "other/clock")
    with pytest.raises(KeyExprError, match="must not contain wildcards"):
        reg.full_key("robot/*", "clock")
    with pytest.raises(KeyExprError, match="must not start or end"):
        reg.full_key("robot", "/clock")


def test_streams_do_not_overlap(example_key):
    for s in reg.STREAMS:
        assert reg.stream_for(example_key(s.pattern)) is s


def test_process_names_are_one_chunk():
    assert reg.check_process("filter") == "filter"
    with pytest.raises(KeyExprError, match="process name 'a/b' must be one key chunk"):
        reg.check_process("a/b")
    with pytest.raises(KeyExprError, match="process name '\\*' must be one key chunk"):
        reg.check_process("*")
