"""The link faults' core (pure) and the injector on a MemoryBus: what each kind does to a stream."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings, strategies as st

from layers.transport import codec
from layers.transport.bus import MemoryBus
from layers.transport.fault_injector import EFFECTS, FaultInjector, Unwaited, effect_key, inject_key, touched
from layers.transport.link_faults import FaultSpecError, LinkFault, LinkFaults
from layers.transport.messages import Clock, FaultEvent, Speech

MS = 1_000_000


def speech(t_ms: int) -> bytes:
    return codec.encode(Speech(stamp_ns=t_ms * MS, utterances=("silence", "want"), probs=(0.25, 0.75)))


def run(fault: LinkFault, n: int = 20, key: str = "control/speech", process: str = "speech") -> list[bytes]:
    lf = LinkFaults(process)
    lf.add(fault)
    out = []
    for i in range(n):
        out += [d for k, d in lf.outgoing(key, i * 50 * MS, speech(i * 50))]
    return out


def stamps(payloads: list[bytes]) -> list[int]:
    return [json.loads(p)["stamp_ns"] // MS for p in payloads]


def test_blackout_drops_the_window_only():
    out = run(LinkFault("b", "blackout", "control/*", start_ns=200 * MS, end_ns=500 * MS))
    assert stamps(out) == [0, 50, 100, 150] + list(range(500, 1000, 50))


def test_drop_with_p_one_is_a_blackout_and_p_zero_changes_nothing():
    assert stamps(run(LinkFault("d", "drop", "control/speech", p=0.0))) == list(range(0, 1000, 50))
    assert run(LinkFault("d", "drop", "control/speech", p=1.0)) == []


def test_a_fault_on_another_key_or_on_faults_keys_changes_nothing():
    assert len(run(LinkFault("x", "blackout", "control/activity"))) == 20
    assert len(run(LinkFault("x", "blackout", "**"), key="faults/effect/speech/x")) == 20


def test_delay_releases_when_the_publisher_reaches_the_time():
    # 120 ms: the payload of t is sent with the first publication stamped >= t + 120
    out = run(LinkFault("d", "delay", "control/speech", delay_ns=120 * MS))
    assert stamps(out) == list(range(0, 1000 - 150, 50))       # the last three are still held
    lf = LinkFaults("speech")
    lf.add(LinkFault("d", "delay", "control/speech", delay_ns=120 * MS))
    assert lf.outgoing("control/speech", 0, speech(0)) == []
    assert lf.outgoing("clock", 100 * MS, b"{}") == [("clock", b"{}")]
    assert lf.outgoing("clock", 120 * MS, b"{}") == [("control/speech", speech(0)), ("clock", b"{}")]


def test_duplicate_and_reorder():
    assert stamps(run(LinkFault("d", "duplicate", "control/speech", p=1.0), n=3)) == [0, 0, 50, 50, 100, 100]
    # each payload held, then sent after the next one: pairs swapped
    assert stamps(run(LinkFault("r", "reorder", "control/speech", p=1.0), n=6)) == [50, 0, 150, 100, 250, 200]


def test_freeze_repeats_the_first_value_with_fresh_stamps():
    lf = LinkFaults("sim")
    lf.add(LinkFault("f", "freeze", "control/speech", start_ns=100 * MS))
    sent = []
    for i, p in enumerate((0.1, 0.2, 0.3, 0.4)):
        data = codec.encode(Speech(stamp_ns=i * 100 * MS, utterances=("silence", "want"), probs=(1 - p, p)))
        sent += [codec.decode(d, Speech) for _, d in lf.outgoing("control/speech", i * 100 * MS, data)]
    assert [m.stamp_ns // MS for m in sent] == [0, 100, 200, 300]
    assert [m.probs[1] for m in sent] == pytest.approx([0.1, 0.2, 0.2, 0.2])


def test_clock_offset_shifts_every_stamp_of_the_process():
    out = run(LinkFault("c", "clock_offset", "speech", offset_ns=-100 * MS), n=4)
    assert stamps(out) == [0, 0, 0, 50]
    assert len(run(LinkFault("c", "clock_offset", "filter", offset_ns=5 * MS), n=4)) == 4


@settings(max_examples=60, deadline=None)
@given(p=st.floats(0.0, 1.0), seed=st.integers(0, 1000))
def test_faults_are_reproducible_from_their_seed(p, seed):
    f = LinkFault("x", "drop", "control/speech", p=p, seed=seed)
    assert run(f, 40) == run(f, 40)
    assert len(run(f, 40)) <= 40


def test_invalid_faults_are_named():
    with pytest.raises(FaultSpecError, match="kind 'dorp' is not a link fault; did you mean 'drop'"):
        LinkFault("a", "dorp", "x")
    with pytest.raises(FaultSpecError, match="p = 1.5, expected a probability"):
        LinkFault("a", "drop", "x", p=1.5)
    with pytest.raises(FaultSpecError, match="end_ns = 5 is not after start_ns = 10"):
        LinkFault("a", "drop", "x", start_ns=10, end_ns=5)
    with pytest.raises(FaultSpecError, match="unknown parameters"):
        LinkFault.from_event(FaultEvent(stamp_ns=0, kind="drop", target="x", params={"id": "a", "rate": 2}))


def test_an_event_round_trips():
    f = LinkFault("j", "delay", "control/**", start_ns=5, end_ns=90, delay_ns=7, jitter_ns=2, seed=3)
    assert LinkFault.from_event(f.event(5)) == f


def test_the_injector_on_a_memory_bus():
    """A fault injected on the bus applies to a peer's publications; its effect is reported."""
    bus = MemoryBus(process="inject")
    pub = bus.peer("speech")
    FaultInjector(pub).attach()
    got, effects = [], []
    bus.subscribe("control/speech", Speech, got.append)
    keys = []
    bus.subscribe(EFFECTS, FaultEvent, effects.append)
    bus.subscribe_raw(EFFECTS, lambda k, _: keys.append(k))
    fault = LinkFault("b1", "blackout", "control/speech", start_ns=100 * MS, end_ns=200 * MS)
    bus.publish(inject_key("b1"), fault.event(0))
    for i in range(6):
        pub.publish("control/speech", codec.decode(speech(i * 50), Speech))
    bus.publish(inject_key("b1"), fault.event(300 * MS, active=False))
    assert [m.stamp_ns // MS for m in got] == [0, 50, 200, 250]
    assert [(e.active, e.params["affected"]) for e in effects] == [(True, 1), (False, 2)]
    assert effects[1].params["keys"] == "control/speech=2" and effects[1].params["process"] == "speech"
    assert keys == ["faults/effect/speech/b1"] * 2       # one key per process and fault
    assert pub.diagnostics.published["control/speech"] == 6   # the node published them all


def test_the_injector_counts_an_invalid_fault_and_goes_on():
    bus = MemoryBus(process="inject")
    pub = bus.peer("sim")
    FaultInjector(pub).attach()
    bus.publish(inject_key("x"), FaultEvent(stamp_ns=0, kind="drop", target="clock", params={"p": "all"}))
    assert pub.diagnostics.rejected == {"faults/inject/*: invalid fault": 1}
    got = []
    bus.subscribe("clock", Clock, got.append)
    pub.publish("clock", Clock(stamp_ns=1))
    assert len(got) == 1


def test_a_late_injector_receives_the_active_fault():
    """The faults keys are latched: a process that starts during a fault applies it at once."""
    bus = MemoryBus(process="inject")
    bus.publish(inject_key("b"), LinkFault("b", "blackout", "clock").event(0))
    late = bus.peer("sim")
    FaultInjector(late).attach()
    got = []
    bus.subscribe("clock", Clock, got.append)
    late.publish("clock", Clock(stamp_ns=1))
    assert got == []


def test_what_a_fault_effect_says_is_not_to_be_waited_for():
    keys = ("control/speech", "control/activity", "filter/belief")
    delay = FaultEvent(stamp_ns=0, kind="delay", target="control/*", params={"id": "d", "process": "speech"})
    offset = FaultEvent(stamp_ns=0, kind="clock_offset", target="speech",
                        params={"id": "o", "process": "speech", "keys": "control/speech=1"})
    dup = FaultEvent(stamp_ns=0, kind="duplicate", target="control/**", params={"id": "u", "process": "speech"})
    assert touched(delay, keys) == ("control/speech", "control/activity")
    assert touched(offset, keys) == ("control/speech",)
    assert touched(dup, keys) == ()                 # a duplicate loses nothing
    u = Unwaited(keys)
    assert u.on_effect(offset) and "control/speech" in u and "control/activity" not in u
    assert not u.on_effect(dup) and not u.on_effect(offset)
    ended = FaultEvent(stamp_ns=9, kind="clock_offset", target="speech", active=False,
                       params={"id": "o", "process": "speech", "keys": "control/speech=40"})
    assert u.on_effect(ended) and "control/speech" not in u and u.faults == {}
    with pytest.raises(ValueError, match="no string 'id'"):
        u.on_effect(FaultEvent(stamp_ns=0, kind="drop", target="filter/belief"))
    bus = MemoryBus(process="filter")         # in a process: counted, nothing changes
    assert not u.take(FaultEvent(stamp_ns=0, kind="drop", target="filter/belief"), bus.diagnostics)
    assert bus.diagnostics.rejected == {"faults/effect/*/*: fault effect without its id": 1} and u.faults == {}


def test_the_start_of_an_effect_names_the_key_it_touched():
    bus = MemoryBus(process="inject")
    pub = bus.peer("speech")
    FaultInjector(pub).attach()
    effects = []
    bus.subscribe(EFFECTS, FaultEvent, effects.append)
    fault = LinkFault("c1", "clock_offset", "speech", start_ns=0, offset_ns=-100 * MS)
    bus.publish(inject_key("c1"), fault.event(0))
    pub.publish("control/speech", codec.decode(speech(50), Speech))
    assert effects[0].active and effects[0].params["keys"] == "control/speech=1"


@pytest.mark.parametrize("fault_id", ["a/b", "*", "**", "x$y", "a b", "@x", "", "q?"])
def test_a_fault_id_is_one_key_chunk(fault_id):
    """Its injection and effect keys name it in one chunk; '@x' would be a Zenoh verbatim chunk,
    which the subscribers' wildcards (faults/effect/*/*) never match."""
    with pytest.raises(FaultSpecError, match="fault id .* must be one key chunk"):
        LinkFault(fault_id, "blackout", "clock")
    with pytest.raises(FaultSpecError, match="must be one key chunk"):
        effect_key("sim", fault_id)
    with pytest.raises(FaultSpecError, match="must be one key chunk"):
        inject_key(fault_id)
    assert effect_key("sim", "f-1.2_x@y") == "faults/effect/sim/f-1.2_x@y"


def test_an_injection_event_without_its_id_is_refused():
    with pytest.raises(FaultSpecError, match="blackout fault on 'control/\\*\\*': no string 'id' parameter"):
        LinkFault.from_event(FaultEvent(stamp_ns=0, kind="blackout", target="control/**"))
