"""`layers replay` over a real router: order, content and simulated timing."""

from __future__ import annotations

import threading
import time

import pytest

from layers.runtime.process import serve
from layers.runtime.replay_node import ReplayNode
from layers.transport import codec, messages as m
from layers.transport.bus import MemoryBus
from layers.transport.recording import Recorder, RecordingError, part_path
from layers.transport.zenoh_bus import wait_for

STEP_NS = 50_000_000


def make_recording(path, n: int = 21, with_clock: bool = True, parts: int = 1) -> list[tuple[str, bytes]]:
    """``n`` clock ticks 50 ms apart (1 s of simulated time for 21), a skill status after each;
    in ``parts`` files named as the recorder names the parts of a split recording."""
    rows = []
    for part in range(parts):
        rows += _write(part_path(path, part), range(part * n // parts, (part + 1) * n // parts), with_clock)
    return rows


def _write(path, ticks, with_clock: bool) -> list[tuple[str, bytes]]:
    rows = []
    with Recorder(path) as rec:
        for i in ticks:
            t = i * STEP_NS
            items = [("clock", codec.encode(m.Clock(stamp_ns=t)))] if with_clock else []
            items.append(("control/skill/drive/status", codec.encode(
                m.SkillStatus(stamp_ns=t, goal_id=f"g{i}", skill="drive", state="running"))))
            for key, data in items:
                rec.write(key, data, log_time_ns=t)
                rows.append((key, data))
    return rows


def collect(client):
    got: list[tuple[float, str, bytes]] = []
    lock = threading.Lock()

    def on(key: str, data: bytes) -> None:
        with lock:
            got.append((time.monotonic(), key, data))

    client.subscribe_raw("control/**", on)
    client.subscribe_raw("clock", on)
    return got


@pytest.mark.parametrize("rate, parts", [("max", 1), ("2", 1), ("max", 3)])
def test_replay_republishes_with_the_recorded_timing(spawn, router, client, tmp_path, rate, parts):
    """Also a split recording (rec.mcap, rec-001.mcap, rec-002.mcap) named by its first file."""
    path = tmp_path / "rec.mcap"
    rows = make_recording(path, parts=parts)
    got = collect(client)
    proc = spawn("replay", str(path), "--rate", rate, "--connect", router)
    assert proc.wait(30.0) == 0, proc.output
    assert wait_for(lambda: len(got) >= len(rows), 5.0), (len(got), proc.output)
    for key in ("clock", "control/skill/drive/status"):  # Zenoh keeps order per key (priorities differ)
        assert [d for _, k, d in got if k == key] == [d for k, d in rows if k == key]
    if rate != "max":
        span = got[-1][0] - got[0][0]
        assert span >= 1.0 / 2 * 0.95  # 1 s simulated at 2x: at least 0.5 s of wall time
    assert "replayed 42 of 42 messages" in proc.output


def test_several_files_play_as_one_recording_of_one_namespace(tmp_path):
    make_recording(tmp_path / "a.mcap", n=4, parts=2)
    node = ReplayNode([tmp_path / "a-001.mcap", tmp_path / "a.mcap"], rate=None)   # merged in log-time order
    assert [t for t, _, _ in node.rows] == sorted(t for t, _, _ in node.rows) and len(node.rows) == 8
    with Recorder(tmp_path / "other.mcap", "elsewhere") as rec:
        rec.write("clock", codec.encode(m.Clock(stamp_ns=0)), log_time_ns=0)
    with pytest.raises(RecordingError, match="other.mcap: namespace 'elsewhere', but .*a.mcap has 'robot'"):
        ReplayNode([tmp_path / "a.mcap", tmp_path / "other.mcap"])


def test_replay_node_selects_remaps_and_makes_a_clock(tmp_path):
    path = tmp_path / "noclock.mcap"
    make_recording(path, n=5, with_clock=False)
    node = ReplayNode(path, rate=None, start_s=0.1, remap=[("control/skill/drive", "control/skill/walk")])
    bus = MemoryBus()
    seen: list[tuple[str, int]] = []
    bus.subscribe_raw("**", lambda k, d: seen.append((k, codec.decode(d, m.Clock if k == "clock" else m.SkillStatus).stamp_ns)))
    node.run(bus.peer("replay"), threading.Event())
    assert seen == [("clock", 100_000_000), ("control/skill/walk/status", 100_000_000),
                    ("clock", 150_000_000), ("control/skill/walk/status", 150_000_000),
                    ("clock", 200_000_000), ("control/skill/walk/status", 200_000_000)]
    with pytest.raises(ValueError, match="carries Decision, but 'control/skill/drive/status' carries SkillStatus"):
        ReplayNode(path, remap=[("control/skill/drive/status", "reasoner/decision")])


def test_replay_control_pause_and_step(tmp_path):
    path = tmp_path / "rec.mcap"
    make_recording(path, n=3)
    node = ReplayNode(path, rate=None, paused=True)
    bus = MemoryBus()
    seen: list[str] = []
    bus.subscribe_raw("control/**", lambda k, d: seen.append(k))
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(bus.peer("replay"), stop))
    thread.start()
    try:
        assert wait_for(lambda: node.state().state == "paused", 2.0)
        time.sleep(0.1)
        assert node.played == 0
        node._on_control(m.Control(stamp_ns=0, command="step", count=2))  # one clock, one status
        assert wait_for(lambda: node.played == 2, 2.0)
        assert seen == ["control/skill/drive/status"]
        node._on_control(m.Control(stamp_ns=0, command="resume"))
        thread.join(5.0)
    finally:
        stop.set()
        thread.join(5.0)
    assert node.played == 6 and node.state().state == "finished"


def test_replay_is_declared_alive_only_once_its_control_answers(tmp_path):
    """A client that waits for ``replay`` to be alive and then queries its control must find the
    queryable (over Zenoh, a query sent before it is declared gets no reply at all)."""
    path = tmp_path / "rec.mcap"
    make_recording(path, n=5)
    bus = MemoryBus(process="replay")
    declare = bus.queryable

    def slow_queryable(*args, **kwargs):            # a loaded machine: the declaration comes late
        time.sleep(0.3)
        return declare(*args, **kwargs)

    bus.queryable = slow_queryable
    states: list[str] = []

    def on_alive(name: str, alive: bool) -> None:
        if alive:
            states.append(bus.query("replay/control", m.Control(stamp_ns=0, command="status", count=1),
                                    m.ControlState, 1.0).state)

    bus.watch_alive(on_alive)
    stop = threading.Event()
    threading.Timer(0.8, stop.set).start()
    assert serve(ReplayNode(path, rate=None, paused=True), bus, stop, diagnostics_period_s=10.0) is True
    assert states == ["paused"]


def test_replay_control_over_zenoh(spawn, router, client, tmp_path):
    path = tmp_path / "rec.mcap"
    rows = make_recording(path, n=5)
    got = collect(client)
    proc = spawn("replay", str(path), "--rate", "max", "--paused", "--connect", router)
    assert wait_for(lambda: "replay" in client.alive(), 15.0), proc.output

    def control(command: str, count: int = 1) -> m.ControlState:
        return client.query("replay/control", m.Control(stamp_ns=0, command=command, count=count), m.ControlState, 5.0)

    assert control("status").state == "paused"
    reply = control("step", 3)
    assert wait_for(lambda: len(got) == 3, 5.0)
    assert control("status").detail["played"] == 3 and reply.state == "paused"
    control("resume")
    assert proc.wait(15.0) == 0, proc.output
    assert wait_for(lambda: len(got) == len(rows), 5.0)


def test_ros2_bag_play_spellings_mean_ours():
    from layers.cli import build_parser

    parse = build_parser().parse_args
    ours = parse(["replay", "r.mcap", "--rate", "2", "--loop", "--start", "30", "--duration", "60", "--paused",
                  "--remap", "filter/belief=test/belief"])
    ros2 = parse(["replay", "r.mcap", "-r", "2", "-l", "--start-offset", "30", "--playback-duration", "60", "-p",
                  "--remap", "filter/belief:=test/belief"])
    assert vars(ours) == vars(ros2)
    assert (ros2.rate, ros2.loop, ros2.start, ros2.duration, ros2.paused, ros2.remap) == (
        2.0, True, 30.0, 60.0, True, [("filter/belief", "test/belief")])
    assert parse(["replay", "r.mcap", "--start-paused"]).paused


def test_replay_control_from_the_command_line(spawn, router, client, tmp_path):
    path = tmp_path / "rec.mcap"
    rows = make_recording(path, n=5)
    got = collect(client)
    proc = spawn("replay", str(path), "-r", "max", "-p", "--connect", router)
    assert wait_for(lambda: "replay" in client.alive(), 15.0), proc.output

    def control(*args: str) -> str:
        c = spawn("replay", "--control", *args, "--connect", router)
        assert c.wait(30.0) == 0, c.output
        return c.output

    assert control("status").startswith(f"replay: paused (path {path}, played 0, total 10, loops 0")
    assert control("step", "--count", "3").startswith("replay: paused")
    assert wait_for(lambda: len(got) == 3, 5.0)
    assert "played 3" in control("status")
    control("resume")
    assert proc.wait(15.0) == 0, proc.output
    assert wait_for(lambda: len(got) == len(rows), 5.0)


def test_replay_control_with_nothing_to_answer_says_so(spawn, router):
    c = spawn("replay", "--control", "pause", "--connect", router, "--namespace", "nobody")
    assert c.wait(30.0) != 0
    assert "--control pause: nothing answered on nobody/replay/control within 5 s" in c.output
    c = spawn("replay", "--connect", router)
    assert c.wait(30.0) != 0 and "replay: FILE.mcap is required (or --control CMD" in c.output
