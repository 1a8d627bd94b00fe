"""The recorder node: on MemoryBus (selection, control, split) and as a real process."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from layers.runtime.recorder_node import RecorderNode
from layers.transport import messages as m
from layers.transport.bus import MemoryBus, QueryError
from layers.transport.recording import read_recording, recording_info
from layers.transport.zenoh_bus import wait_for
from tests.conftest import REPO


def status(i: int) -> m.SkillStatus:
    return m.SkillStatus(stamp_ns=i, goal_id=f"g{i}", skill="drive", state="running")


class Running:
    """A RecorderNode running in a thread on a MemoryBus peer."""

    def __init__(self, node: RecorderNode, bus: MemoryBus) -> None:
        self.node, self.stop = node, threading.Event()
        self.thread = threading.Thread(target=node.run, args=(bus.peer("recorder"), self.stop))
        self.thread.start()
        assert wait_for(lambda: bool(node.parts), 5.0)

    def control(self, bus: MemoryBus, command: str) -> m.ControlState:
        return bus.query("recorder/control", m.Control(stamp_ns=0, command=command), m.ControlState, 1.0)

    def drained(self) -> bool:
        return wait_for(lambda: not self.node._queue, 5.0)

    def finish(self) -> None:
        self.stop.set()
        self.thread.join(5.0)


def test_include_exclude_pause_split(tmp_path):
    bus = MemoryBus(strict=True)
    node = RecorderNode(tmp_path / "run.mcap", include=("clock", "control/**"), exclude=("control/speech",))
    rec = Running(node, bus)
    try:
        bus.publish("clock", m.Clock(stamp_ns=10))
        bus.publish("control/skill/drive/status", status(1))
        bus.publish("filter/belief", m.Belief(stamp_ns=2, states=("a",), probs=(1.0,)))  # not included
        bus.publish("control/speech", m.Speech(stamp_ns=3, utterances=(m.SILENCE,), probs=(1.0,)))  # excluded
        assert rec.drained()
        assert rec.control(bus, "pause").state == "paused"
        bus.publish("control/skill/drive/status", status(2))  # discarded while paused
        assert rec.control(bus, "resume").state == "recording"
        assert rec.control(bus, "split").detail["part"] == 0  # takes effect at the next flush
        assert wait_for(lambda: node._recorder is None, 5.0)  # the next part opens with the next message
        bus.publish("control/skill/drive/status", status(3))
        bus.publish_raw("control/skill/drive/status", b'{"stamp_ns": -1}')  # refused by the codec
        assert rec.drained()
        state = rec.control(bus, "status")
        with pytest.raises(QueryError, match="'step' is a replay command"):
            rec.control(bus, "step")
    finally:
        rec.finish()
    assert state.detail == {"path": str(tmp_path / "run-001.mcap"), "part": 1, "written": 3, "queued": 0,
                            "dropped": 1, "paused_discarded": 1}
    assert node.parts == [tmp_path / "run.mcap", tmp_path / "run-001.mcap"]
    first = read_recording(node.parts[0])[1]
    assert [k for _, k, _ in first] == ["clock", "control/skill/drive/status"]
    second = read_recording(node.parts[1])[1]
    assert [(k, json.loads(d)["goal_id"]) for _, k, d in second] == [("control/skill/drive/status", "g3")]
    assert node.drops == {"control/skill/drive/status: SkillStatus.goal_id: missing required field": 1}


def test_split_by_size(tmp_path):
    bus = MemoryBus()
    node = RecorderNode(tmp_path / "big.mcap", split_size_mb=0.001, flush_interval_s=0.01)
    rec = Running(node, bus)
    try:
        for i in range(6):
            for j in range(100):
                bus.publish("control/skill/drive/status", status(i * 100 + j))
            assert rec.drained()
            time.sleep(0.05)
    finally:
        rec.finish()
    assert len(node.parts) >= 2
    assert sum(len(read_recording(p)[1]) for p in node.parts) == 600


def test_bad_split_flag(tmp_path):
    with pytest.raises(ValueError, match="--split-size: expected a positive number, got -1"):
        RecorderNode(tmp_path / "x.mcap", split_size_mb=-1)
    with pytest.raises(ValueError, match="folder .* does not exist"):
        RecorderNode(tmp_path / "nowhere" / "x.mcap")


def test_record_and_info_over_a_real_router(spawn, router, client, tmp_path):
    out = tmp_path / "out.mcap"
    recorder = spawn("record", str(out), "--exclude", "diagnostics/*", "--meta", "scenario=waiter", "--connect", router)
    assert wait_for(lambda: "recorder" in client.alive(), 15.0), recorder.output
    for i in range(30):
        client.publish("clock", m.Clock(stamp_ns=i * 100_000_000))
        client.publish("control/skill/drive/status", status(i))
    client.publish("diagnostics/test", m.Diagnostics(stamp_ns=0, process="test"))

    def written() -> int:
        reply = client.query("recorder/control", m.Control(stamp_ns=0, command="status"), m.ControlState, 2.0)
        return reply.detail["written"]

    assert wait_for(lambda: written() == 60, 10.0)
    recorder.signal(signal.SIGTERM)
    assert recorder.wait(10.0) == 0
    assert "recorded 60 messages" in recorder.output
    info = recording_info(out)
    assert info.indexed and info.messages == 60
    result = subprocess.run([sys.executable, "-m", "layers.cli", "info", str(out), "--json"], cwd=REPO,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr
    d = json.loads(result.stdout)
    assert {c["topic"]: (c["schema"], c["messages"]) for c in d["channels"]} == {
        "robot/clock": ("layers.Clock", 30), "robot/control/skill/drive/status": ("layers.SkillStatus", 30)}
    assert d["duration_s"] == pytest.approx(2.9)
    assert d["channels"][0]["rate_hz"] == pytest.approx(30 / 2.9)
    assert d["run"] == {"scenario": "waiter"}


def test_sigkill_loses_at_most_the_last_second(spawn, router, client, tmp_path):
    out = tmp_path / "killed.mcap"
    recorder = spawn("record", str(out), "--connect", router)
    assert wait_for(lambda: "recorder" in client.alive(), 15.0), recorder.output
    sent: list[tuple[float, int]] = []
    t_end = time.monotonic() + 2.5
    i = 0
    while time.monotonic() < t_end:
        client.publish("control/skill/drive/status", status(i))
        sent.append((time.monotonic(), i))
        i += 1
        time.sleep(0.002)
    recorder.kill()  # SIGKILL: no summary, no footer
    killed_at = time.monotonic()
    rows = read_recording(out)[1]
    got = {json.loads(d)["stamp_ns"] for _, k, d in rows if k.startswith("control/")}
    early = {j for t, j in sent if t < killed_at - 1.0}
    assert early and early <= got
    assert not recording_info(out).indexed


def test_split_by_simulated_duration(tmp_path):
    bus = MemoryBus()
    node = RecorderNode(tmp_path / "sim.mcap", split_duration_s=1.0, flush_interval_s=0.01)
    rec = Running(node, bus)
    try:
        for t_s in (0.5, 1.0, 1.4, 1.6, 2.0, 2.5, 3.0):  # a part holds one simulated second or a bit more
            bus.publish("clock", m.Clock(stamp_ns=int(t_s * 1e9)))
            assert rec.drained()
            time.sleep(0.05)  # a flush (where splits happen) between two ticks
    finally:
        rec.finish()
    parts = [[t for t, _, _ in read_recording(p)[1]] for p in node.parts]
    assert parts == [[500_000_000, 1_000_000_000, 1_400_000_000, 1_600_000_000],
                     [2_000_000_000, 2_500_000_000, 3_000_000_000]]


def test_ros2_bag_record_spellings_mean_ours(tmp_path):
    from layers.runtime import processes, recorder_node

    parse = processes.parser("recorder").parse_args
    out = str(tmp_path / "x.mcap")
    ours = recorder_node.make_node(parse(["--out", out, "--split-size", "2", "--split-duration", "5"]))
    ros2 = recorder_node.make_node(parse(["-o", out, "-b", "2000000", "-d", "5"]))
    assert (ours.path, ours.split_size_bytes, ours.split_duration_ns) == (
        ros2.path, ros2.split_size_bytes, ros2.split_duration_ns) == (tmp_path / "x.mcap", 2_000_000, 5_000_000_000)
    assert recorder_node.make_node(parse(["--output", out, "--max-bag-duration", "7"])).split_duration_ns == 7 * 10**9
    with pytest.raises(ValueError, match="--split-size and -b/--max-bag-size say the same; give one"):
        recorder_node.make_node(parse(["-o", out, "--split-size", "2", "-b", "2000000"]))


def test_record_control_split_from_the_command_line(spawn, router, client, tmp_path):
    out = tmp_path / "out.mcap"
    recorder = spawn("record", "-o", str(out), "--connect", router)
    assert wait_for(lambda: "recorder" in client.alive(), 15.0), recorder.output
    client.publish("clock", m.Clock(stamp_ns=0))
    c = spawn("record", "--control", "split", "--connect", router)
    assert c.wait(30.0) == 0, c.output
    assert c.output.startswith(f"recorder: recording (path {out}, part 0, ")

    def part() -> int:
        return client.query("recorder/control", m.Control(stamp_ns=0, command="status"), m.ControlState, 2.0).detail["part"]

    client.publish("clock", m.Clock(stamp_ns=100_000_000))   # the next part begins with its first message
    assert wait_for(lambda: part() == 1, 10.0)
    c = spawn("record", "x.mcap", "--control", "step", "--connect", router)
    assert c.wait(30.0) != 0 and "invalid choice: 'step'" in c.output
    recorder.signal(signal.SIGTERM)
    assert recorder.wait(10.0) == 0
    assert (tmp_path / "out-001.mcap").is_file()
