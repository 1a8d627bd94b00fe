"""run_process and `layers run`: signals, liveliness, diagnostics, clear errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from layers.cli import main
from layers.runtime import processes
from layers.transport import messages as m
from layers.transport.bus import MemoryBus
from layers.transport.node import Driver, Node
from layers.runtime.process import NodeFailed, serve
from layers.transport.zenoh_bus import wait_for
from tests.conftest import REPO


def layers(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "layers.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60, env={**os.environ, **(env or {})})


def test_sigterm_stops_within_a_second_and_the_token_goes(spawn, router, client):
    events: list[tuple[str, bool]] = []
    client.watch_alive(lambda name, alive: events.append((name, alive)))
    diagnostics: list[m.Diagnostics] = []
    client.subscribe("diagnostics/ticker", m.Diagnostics, diagnostics.append)
    proc = spawn("run", "ticker", "--idle", "--connect", router)
    assert wait_for(lambda: ("ticker", True) in events, 15.0), proc.output
    assert wait_for(lambda: len(diagnostics) >= 1, 5.0)  # about once a second
    t0 = time.monotonic()
    proc.signal(signal.SIGTERM)
    code = proc.wait(5.0)
    elapsed = time.monotonic() - t0
    assert code == 0, proc.output
    assert elapsed < 2.0, f"took {elapsed:.2f} s"  # target 1 s; slack for a loaded machine
    assert wait_for(lambda: ("ticker", False) in events, 5.0)
    assert "ticker" not in client.alive()
    assert diagnostics[0].process == "ticker"


def test_a_node_that_raises_exits_with_status_1(spawn, router):
    proc = spawn("run", "crasher", "--connect", router)
    assert proc.wait(20.0) == 1
    assert "crashing on purpose" in proc.output


def test_unknown_and_unwritten_processes_fail_with_one_line(capsys, monkeypatch):
    assert main(["run", "filtr"]) == 2
    assert capsys.readouterr().err == ("layers run: unknown process 'filtr'; did you mean 'filter'? (processes: "
                                       "activity, filter, reasoner, recorder, sequencer, sim, speech, viz)\n")
    monkeypatch.setenv("LAYERS_NODES", "ghost=tests.runtime.not_written:make_node")
    assert main(["run", "ghost"]) == 2
    assert capsys.readouterr().err == ("layers run: process 'ghost' is not available: "
                                       "tests.runtime.not_written is not installed/written yet\n")


def test_router_is_refused_off_the_loopback_format(capsys):
    assert main(["router", "--listen", "nonsense"]) == 2
    assert "is not of the form 'tcp/127.0.0.1:7447'" in capsys.readouterr().err


def test_replay_of_a_missing_file_is_one_line(capsys, tmp_path):
    assert main(["replay", str(tmp_path / "none.mcap")]) == 2
    assert capsys.readouterr().err == f"layers replay: {tmp_path / 'none.mcap'}: no such file\n"


def test_registry_entries(monkeypatch):
    assert set(processes.NODES) >= {"sim", "speech", "activity", "filter", "reasoner", "sequencer", "recorder"}
    assert processes.available("recorder")
    monkeypatch.setenv(processes.ENV, "broken")
    with pytest.raises(processes.NodeUnavailable, match="entry 'broken' is not of the form name=module:factory"):
        processes.processes()
    monkeypatch.setenv(processes.ENV, "t=tests.runtime.nodes:no_factory")
    with pytest.raises(processes.NodeUnavailable, match="tests.runtime.nodes has no 'no_factory' yet"):
        processes.factory("t")


class _Raises:
    name = "bad"

    def run(self, bus, stop):
        raise KeyError("boom")


class _Declares:
    name = "good"

    def __init__(self):
        self.saw: set[str] = set()

    def run(self, bus, stop):
        wait_for(lambda: bool(bus.alive()), 2.0)
        self.saw = bus.alive()
        stop.wait()


def test_serve_declares_the_token_and_reports_errors():
    bus = MemoryBus(process="good")
    node, stop = _Declares(), threading.Event()
    timer = threading.Timer(0.2, stop.set)
    timer.start()
    assert serve(node, bus, stop, diagnostics_period_s=10.0) is True
    assert node.saw == {"good"} and bus.alive() == set()
    with pytest.raises(NodeFailed, match="process 'bad': KeyError: 'boom'"):
        serve(_Raises(), MemoryBus(process="bad"), threading.Event())


class _TwoPhase(Node):
    name = "two"

    def __init__(self):
        self.log: list[str] = []

    def start(self, bus):
        self.log.append(f"start alive={sorted(bus.alive())}")

    def close(self):
        self.log.append("close")


def test_serve_declares_a_two_phase_node_alive_after_start():
    bus = MemoryBus(process="two")
    seen: list[tuple[str, bool]] = []
    bus.watch_alive(lambda name, alive: seen.append((name, alive)))
    node, stop = _TwoPhase(), threading.Event()
    threading.Timer(0.2, stop.set).start()
    assert serve(node, bus, stop, diagnostics_period_s=10.0) is True
    assert node.log == ["start alive=[]", "close"]
    assert seen == [("two", True), ("two", False)]


class _SlowDriver(Driver):
    """A driver whose start takes a while before it subscribes (loading a world)."""

    name = "sim"

    def __init__(self):
        self.subscribed = threading.Event()
        self.steps = 0

    def start(self, bus):
        time.sleep(0.3)
        bus.subscribe("control/skill/*/goal", m.SkillGoal, lambda g: None)
        self.subscribed.set()

    def step(self):
        self.steps += 1
        time.sleep(0.01)
        return self.steps < 20


def test_serve_declares_a_driver_alive_only_once_it_has_subscribed():
    bus = MemoryBus(process="sim")
    node = _SlowDriver()
    alive_before_subscribed: list[bool] = []
    bus.watch_alive(lambda name, alive: alive and alive_before_subscribed.append(not node.subscribed.is_set()))
    assert serve(node, bus, threading.Event(), diagnostics_period_s=10.0) is True
    assert alive_before_subscribed == [False] and node.steps == 20


def test_a_process_past_its_stop_deadline_says_where_its_threads_are_and_exits_1():
    """The deadline after SIGTERM (a shutdown that hangs) dumps every thread's stack to the
    process's log (launch's SIGKILL comes later), so a slow stop says where it was."""
    code = ("import threading, time\n"
            "from layers.runtime.process import _overdue\n"
            "def stuck_in_close():\n    time.sleep(30)\n"
            "threading.Thread(target=stuck_in_close, daemon=True).start()\n"
            "time.sleep(0.2)\n_overdue(3.0)\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=30)
    assert done.returncode == 1
    assert "not stopped 3 s after the signal; its threads:" in done.stderr
    assert "stuck_in_close" in done.stderr
