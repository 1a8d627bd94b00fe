"""Fuzzing the recording readers (tests/fuzzing.py): ``read_recording``, ``recording_info``
(``layers info``), ``run_metadata`` and a replay on truncated and corrupted copies of
recordings/reference-waiter.mcap and on MCAP files of foreign schemas; each gives its result or a
:class:`RecordingError` naming the file, never another exception or a hang."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.writer import Writer

from layers.cli import main
from layers.runtime.commands import info_dict
from layers.transport.recording import RecordingError, read_recording, recording_info, run_metadata
from layers.transport.replay_bus import ReplayBus
from tests.fuzzing import FUZZ, clear_error, corrupted_bytes

REFERENCE = Path(__file__).resolve().parents[2] / "recordings" / "reference-waiter.mcap"
DATA = REFERENCE.read_bytes()


def _every_reader(path: Path) -> None:
    for read in (read_recording, recording_info, run_metadata, info_dict):
        clear_error(lambda: read(path), RecordingError, str(path))
    clear_error(lambda: ReplayBus(path).play(), RecordingError, str(path))


@FUZZ
@given(st.integers(0, len(DATA) - 1))
def test_truncated_recordings_give_what_was_written_or_a_clear_error(tmp_path_factory, n):
    path = tmp_path_factory.mktemp("mcap") / "cut.mcap"
    path.write_bytes(DATA[:n])
    _every_reader(path)


@FUZZ
@given(corrupted_bytes(DATA))
def test_corrupted_recordings_give_a_clear_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("mcap") / "bad.mcap"
    path.write_bytes(data)
    _every_reader(path)


def _foreign(path: Path, *, schema_encoding="jsonschema", message_encoding="json", topic="robot/clock",
             data=b'{"stamp_ns": 1, "rate": 0.0}', metadata: dict | None = {"namespace": "robot"},
             schema=b"{}") -> Path:
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="foreign")
        sid = w.register_schema(name="foreign.Thing", encoding=schema_encoding, data=schema)
        cid = w.register_channel(topic=topic, message_encoding=message_encoding, schema_id=sid)
        w.add_message(channel_id=cid, log_time=1, publish_time=1, data=data)
        if metadata is not None:
            w.add_metadata("layers", metadata)
        w.finish()
    return path


FOREIGN = {
    "protobuf": dict(schema_encoding="protobuf", message_encoding="protobuf", data=b"\x08\x01"),
    "ros2msg": dict(schema_encoding="ros2msg", message_encoding="cdr", schema=b"int32 x", data=b"\x00\x01\x00\x00"),
    "no layers metadata": dict(metadata=None),
    "topic outside the namespace": dict(topic="elsewhere/clock"),
    "unknown key": dict(topic="robot/not/a/key"),
    "wildcard topic": dict(topic="robot/**"),
    "payload not json": dict(data=b"\xff\xfe not json"),
    "payload of another type": dict(data=b'{"stamp_ns": 1, "states": ["a"], "probs": [1.0]}'),
    "empty namespace": dict(metadata={"namespace": ""}),
    "namespace with a wildcard": dict(metadata={"namespace": "robot/*"}),
}


@pytest.mark.parametrize("case", sorted(FOREIGN))
def test_foreign_recordings_give_a_clear_error(tmp_path, case):
    _every_reader(_foreign(tmp_path / "foreign.mcap", **FOREIGN[case]))


def test_layers_info_prints_one_line_for_a_bad_file(tmp_path, capsys):
    path = tmp_path / "half.mcap"
    path.write_bytes(DATA[:10])
    code = main(["info", str(path)])
    err = capsys.readouterr().err
    assert code != 0 and str(path) in err and "Traceback" not in err
