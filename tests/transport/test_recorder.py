"""MCAP recording and replay through a real file; every record validates against its schema."""

from __future__ import annotations

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from layers.transport import codec, messages as m, registry
from layers.transport.bus import MemoryBus
from layers.transport.recording import Recorder, record
from layers.transport.registry import STREAMS as ALL_STREAMS
from layers.transport.recording import RecordingError, read_recording, recording_info, run_metadata
from layers.transport.replay_bus import ReplayBus

STREAMS = [s for s in ALL_STREAMS if s.reply is None]  # pub/sub streams, not the queryable


def belief(stamp_ns: int, p: float) -> m.Belief:
    return m.Belief(stamp_ns=stamp_ns, states=("a", "b"), probs=(p, 1.0 - p))


@pytest.fixture
def recording(tmp_path, samples, example_key):
    """A file with every type once, a few clock ticks and beliefs, and two garbage payloads."""
    path = tmp_path / "run.mcap"
    bus = MemoryBus(namespace="lab/r1", process="sim")
    recorder, stop = record(bus, path)
    try:
        for s in STREAMS:
            bus.publish(example_key(s.pattern), samples[s.kind])
        for t in (100, 200, 300):
            bus.publish("clock", m.Clock(stamp_ns=t))
            bus.publish("filter/belief", belief(t, t / 1000))
        bus.publish_raw("filter/belief", b"garbage")
        bus.publish_raw("control/speech", b'{"stamp_ns":1,"utterances":["x"],"probs":[1.0]}')
    finally:
        stop()
    return path, recorder


def test_every_valid_message_is_written_and_garbage_counted(recording):
    path, recorder = recording
    assert recorder.written == len(STREAMS) + 6
    assert recorder.drops == {
        "filter/belief: Belief.$: invalid JSON": 1,
        "control/speech: Speech.utterances: must include 'silence'": 1,
    }


def test_file_layout_channels_schemas_and_compression(recording):
    path, _ = recording
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        assert "lab/r1/control/skill/drive/goal" in topics and "lab/r1/filter/belief" in topics
        assert len(topics) == len(STREAMS)
        assert all(c.message_encoding == "json" for c in topics.values())
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        assert len(summary.schemas) == len({s.kind for s in STREAMS})  # query-only types are not recorded
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        assert summary.statistics.message_count == len(STREAMS) + 6


def test_every_recorded_message_validates_against_its_channel_schema(recording):
    path, _ = recording
    count = 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            validator = jsonschema.Draft202012Validator(json.loads(schema.data))
            validator.validate(json.loads(message.data))
            assert channel.metadata["type"] == schema.name
            count += 1
    assert count == len(STREAMS) + 6


def test_log_time_is_simulated_clock_and_publish_time_the_stamp(recording):
    path, _ = recording
    with open(path, "rb") as f:
        rows = [(c.topic, msg.log_time, msg.publish_time) for _, c, msg in make_reader(f).iter_messages()]
    beliefs = [(lt, pt) for topic, lt, pt in rows if topic == "lab/r1/filter/belief"]
    # the first belief comes from the samples (stamp 50 ms) after the sample clock at 50 ms
    assert beliefs == [(50_000_000, 50_000_000), (50_000_000, 100), (50_000_000, 200), (50_000_000, 300)]


def test_replay_round_trip_in_log_time_order(recording, samples, example_key):
    path, _ = recording
    replay = ReplayBus(path)
    assert replay.namespace == "lab/r1"
    got = []
    for s in STREAMS:
        replay.subscribe(s.pattern, s.kind, got.append)
    assert replay.play() == len(STREAMS) + 6
    expected = [samples[s.kind] for s in STREAMS]
    for t in (100, 200, 300):
        expected += [m.Clock(stamp_ns=t), belief(t, t / 1000)]
    assert got == expected
    assert replay.pending == 0 and replay.diagnostics.rejected_total == 0


def test_replay_selected_keys_until_a_time_and_compare_with_recorded(tmp_path):
    path = tmp_path / "ticks.mcap"
    bus = MemoryBus()
    with Recorder(path, bus.namespace) as rec:
        rec.attach(bus)
        for t in (10, 20, 30):
            bus.publish("clock", m.Clock(stamp_ns=t))
            bus.publish("filter/belief", belief(t, 0.5))
    replay = ReplayBus(path, keys=("clock",))
    node = replay.peer("filter")  # the node under test republishes beliefs from the clock
    node.subscribe("clock", m.Clock, lambda c: node.publish("filter/belief", belief(c.stamp_ns, 0.5)))
    produced = []
    replay.subscribe("filter/belief", m.Belief, produced.append)
    assert replay.play(until_ns=20) == 2 and replay.now_ns == 20
    assert replay.play() == 1
    assert produced == [b for _, b in replay.recorded("filter/belief", m.Belief)]


def test_recorder_refuses_unknown_keys_and_after_close(tmp_path):
    rec = Recorder(tmp_path / "x.mcap")
    assert not rec.write("no/such/key", b"{}")
    rec.close()
    rec.close()
    assert not rec.write("clock", b'{"stamp_ns":1}')
    assert rec.drops == {"unknown key": 1, "closed": 1}
    ns, rows = read_recording(tmp_path / "x.mcap")
    assert ns == "robot" and rows == []


def test_an_oversized_payload_is_counted_unread_and_not_recorded(tmp_path):
    """Over its stream's bound a payload is refused as every subscriber refuses it, before it is
    decoded: the recording keeps only valid messages (its channels' schemas hold for each)."""
    rec = Recorder(tmp_path / "x.mcap")
    good = codec.encode(belief(1, 0.5))
    assert rec.write("filter/belief", good)
    assert not rec.write("filter/belief", good[:-1] + b" " * registry.BELIEF_BYTES + b"}")
    rec.close()
    assert rec.drops == {"filter/belief: Belief.$: payload too large": 1}
    assert [d for _, _, d in read_recording(tmp_path / "x.mcap")[1]] == [good]


def test_the_run_is_described_in_the_metadata_also_of_a_cut_off_file(tmp_path):
    path = tmp_path / "run.mcap"
    run = {"scenario": "waiter", "controller": "pomdp", "seed": "3"}
    with Recorder(path, "robot", run=run) as rec:
        rec.write("clock", b'{"stamp_ns":1}')
    assert run_metadata(path) == run and recording_info(path).run == run
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])      # no summary: read record by record
    assert run_metadata(cut) == run
    with pytest.raises(ValueError, match="run metadata 'namespace'"):
        Recorder(tmp_path / "bad.mcap", run={"namespace": "x"})


def test_reading_a_file_that_is_not_a_recording(tmp_path):
    with pytest.raises(RecordingError, match=r"nope.mcap: no such file"):
        ReplayBus(tmp_path / "nope.mcap")
    from mcap.writer import Writer
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(RecordingError, match="no 'layers' metadata record"):
        read_recording(path)
