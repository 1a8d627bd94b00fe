"""The filter's schedule: inputs go to the tick their stamp falls in, in stamp order."""

from __future__ import annotations

import pytest

from layers.filter.schedule import PERIODIC, Schedule

LOC, FT, SPEECH, ACT = PERIODIC
T = 50


def _all_periodic(s: Schedule, t: int) -> list:
    out = []
    for key in PERIODIC:
        out += s.add(key, t, f"{key}@{t}")
    return out


def test_a_tick_waits_for_every_periodic_stream_stamped_up_to_it():
    s = Schedule()
    assert s.clock(T) == []  # nothing measured yet
    assert s.add(LOC, T, "loc") == [] and s.add(FT, T, "ft") == [] and s.add(ACT, T, "act") == []
    ticks = s.add(SPEECH, T, "speech")
    assert [t.stamp_ns for t in ticks] == [T]
    assert [k for k, _ in ticks[0].inputs] == [LOC, FT, SPEECH, ACT] and ticks[0].missing == ()


def test_inputs_are_applied_in_stamp_then_stream_order_whatever_their_arrival():
    s = Schedule()
    s.add("sequencer/executed", T - 10, "executed")
    s.add(ACT, T - 20, "activity")
    s.add(ACT, T, "activity at T")
    s.add(SPEECH, T, "speech")
    s.add(FT, T, "ft")
    s.add(LOC, T, "loc")
    ticks = s.clock(T)
    assert [p for _, p in ticks[0].inputs] == ["activity", "executed", "loc", "ft", "speech", "activity at T"]


def test_sporadic_inputs_count_from_the_tick_after_their_stamp():
    s = Schedule()
    s.add("sequencer/executed", T, "executed at T")
    _all_periodic(s, T)
    (first,) = s.clock(T)
    assert "executed at T" not in [p for _, p in first.inputs]
    _all_periodic(s, 2 * T)
    (second,) = s.clock(2 * T)
    assert [p for _, p in second.inputs][0] == "executed at T"


def test_a_newer_clock_forces_a_waiting_tick_and_the_silent_stream_is_not_waited_for_until_heard():
    s = Schedule()
    s.add(LOC, T, "loc")
    s.add(FT, T, "ft")
    s.add(ACT, T, "act")
    assert s.clock(T) == []  # waits for speech
    s.add(LOC, 2 * T, "loc2")
    s.add(FT, 2 * T, "ft2")
    s.add(ACT, 2 * T, "act2")
    forced, second = s.clock(2 * T)
    assert (forced.stamp_ns, forced.missing) == (T, (SPEECH,))
    assert [p for _, p in forced.inputs] == ["loc", "ft", "act"]
    assert second.stamp_ns == 2 * T and second.missing == ()
    s.add(LOC, 3 * T, "loc3")
    s.add(ACT, 3 * T, "act3")
    s.add(SPEECH, 3 * T, "speech3")  # heard again: waited for again
    assert s.clock(3 * T) == []
    (third,) = s.add(FT, 3 * T, "ft3")
    assert [p for _, p in third.inputs] == ["loc3", "ft3", "speech3", "act3"]


def test_the_clock_must_advance_and_keys_must_be_inputs():
    s = Schedule()
    s.clock(T)
    with pytest.raises(ValueError, match="clock 50 is not after 50"):
        s.clock(T)
    with pytest.raises(ValueError, match="'filter/belief' is not a filter input"):
        s.add("filter/belief", T, None)


def test_a_stream_under_a_fault_is_not_waited_for_until_the_fault_is_over_and_it_is_heard():
    s = Schedule()
    s.add(LOC, T, "loc")
    s.add(FT, T, "ft")
    s.add(ACT, T, "act")
    assert s.clock(T) == []                       # in lockstep no newer clock would come
    (first,) = s.unwait([SPEECH, "control/skill/x/goal"])
    assert first.stamp_ns == T and first.missing == ()
    # a held report arriving late does not make the stream expected again while the fault lasts
    s.add(SPEECH, T, "speech late")
    for key in (LOC, FT, ACT):
        s.add(key, 2 * T, f"{key}2")
    (second,) = s.clock(2 * T)
    assert [p for _, p in second.inputs] == ["speech late", f"{LOC}2", f"{FT}2", f"{ACT}2"]
    assert s.unwait([]) == []
    s.add(SPEECH, 3 * T, "speech3")               # heard again after the fault: waited for again
    for key in (LOC, FT, ACT):
        s.add(key, 4 * T, f"{key}4")
    assert s.clock(4 * T) == [] and s.clock(4 * T + 1)[0].missing == (SPEECH,)


def test_a_fault_on_no_periodic_stream_changes_nothing():
    s = Schedule()
    assert s.unwait(["filter/belief"]) == [] and s.unwaited == frozenset()
    assert s.expected == set(PERIODIC)
