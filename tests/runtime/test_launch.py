"""`layers launch` on a subset of processes (test-only nodes): summary, recording, restarts, cleanup."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from layers.transport.recording import recording_info
from tests.conftest import REPO
from tests.runtime.conftest import TEST_NODES, children_of




class Launched:
    def __init__(self, args: list[str], tmp_path: Path) -> None:
        self.err = tmp_path / "launch.err"
        with open(self.err, "wb") as err:
            self.popen = subprocess.Popen(
                [sys.executable, "-m", "layers.cli", "launch", "none", *args, "--log-dir", str(tmp_path / "logs")],
                cwd=REPO, stdout=subprocess.PIPE, stderr=err, start_new_session=True,
                env={**os.environ, "LAYERS_NODES": TEST_NODES, "PYTHONPATH": str(REPO)})

    def finish(self, timeout_s: float = 60.0) -> tuple[int, str]:
        out, _ = self.popen.communicate(timeout=timeout_s)
        return self.popen.returncode, out.decode()

    def kill(self) -> None:
        for pid in children_of(self.popen.pid):
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            os.killpg(self.popen.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.popen.wait()


@pytest.fixture
def launch(tmp_path):
    started: list[Launched] = []

    def start(*args: str) -> Launched:
        started.append(Launched(list(args), tmp_path))
        return started[-1]

    try:
        yield start
    finally:
        for launched in started:
            launched.kill()


def test_launch_runs_records_and_summarises(launch, tmp_path):
    out = tmp_path / "run.mcap"
    run = launch("--nodes", "ticker", "--minutes", "0.05", "--rate", "5", "--record", str(out), "--json")
    code, stdout = run.finish()
    assert code == 0, run.err.read_text()
    s = json.loads(stdout)
    assert s["ended"] in ("simulated time reached 0.05 min", "ticker finished (status 0)")
    assert s["simulated_s"] == pytest.approx(3.0) and s["simulated_min"] == 0.05  # the last clock: 3 s
    assert s["decisions"] == 3 and s["programs"] == {"serve": {"succeeded": 3}}
    assert {n: p["exit"] for n, p in s["processes"].items()} == {"router": 0, "recorder": 0, "ticker": 0}
    assert s["processes"]["ticker"]["published"] == 66  # 60 clocks, 3 decisions, 3 executed
    channels = {c.topic: c.messages for c in recording_info(out).channels}
    assert channels["robot/clock"] == 60 and channels["robot/reasoner/decision"] == 3
    for p in s["processes"].values():
        with pytest.raises(ProcessLookupError):
            os.kill(p["pid"], 0)


def test_launch_restarts_a_process_that_dies(launch):
    run = launch("--nodes", "ticker,crasher", "--restart", "--minutes", "0.05", "--rate", "2", "--json")
    code, stdout = run.finish()
    s = json.loads(stdout)
    assert code == 1  # something died, even if restarted
    assert s["processes"]["crasher"]["restarts"] >= 1
    assert any(e.startswith("crasher exited with status 1") and e.endswith("restarted") for e in s["events"])


def test_launch_stops_everything_on_sigint_and_dies_with_its_children(launch, tmp_path):
    run = launch("--nodes", "ticker", "--minutes", "10", "--rate", "1")
    deadline = time.monotonic() + 30
    while "processes up" not in run.err.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    kids = children_of(run.popen.pid)
    assert len(kids) == 2  # router and ticker
    os.kill(run.popen.pid, signal.SIGINT)
    code, stdout = run.finish(30.0)
    assert "ended: interrupted" in stdout
    assert children_of(run.popen.pid) == []
    second = launch("--nodes", "ticker", "--minutes", "10", "--rate", "1")
    while "processes up" not in second.err.read_text() and time.monotonic() < deadline + 30:
        time.sleep(0.1)
    kids = children_of(second.popen.pid)
    assert len(kids) == 2
    second.popen.send_signal(signal.SIGKILL)  # launch dies without cleaning up: its children follow
    second.popen.wait()
    t0 = time.monotonic()
    while any(Path(f"/proc/{k}").exists() and b"zombie" not in Path(f"/proc/{k}/status").read_bytes().lower()
              for k in kids if Path(f"/proc/{k}").exists()) and time.monotonic() - t0 < 10:
        time.sleep(0.1)
    alive = [k for k in kids if Path(f"/proc/{k}").exists()
             and b"zombie" not in Path(f"/proc/{k}/status").read_bytes().lower()]
    assert alive == []


def test_a_sim_py_in_the_working_directory_does_not_replace_the_simulator(tmp_path):
    """A user's own sim.py (or layers.py) beside them must not be imported by launch or its children."""
    (tmp_path / "sim.py").write_text("raise SystemExit('the working directory shadowed the simulator')\n")
    script = Path(sys.executable).parent / "layers"
    assert script.is_file(), f"the installed `layers` command is missing at {script}"
    p = subprocess.run([str(script), "launch", "waiter", "--nodes", "sim", "--minutes", "0.02", "--rate", "max",
                        "--json", "--log-dir", str(tmp_path / "logs")], cwd=tmp_path, capture_output=True, text=True,
                       timeout=120, start_new_session=True)
    assert p.returncode == 0, p.stderr + "".join(f.read_text() for f in (tmp_path / "logs").glob("*.log"))
    s = json.loads(p.stdout)
    assert s["processes"]["sim"]["exit"] == 0 and s["simulated_s"] == pytest.approx(1.2)


def test_speech_backend_reaches_the_speech_process_alone(tmp_path):
    from layers.runtime.launch import Launch, LaunchOptions

    runner = Launch(LaunchOptions(nodes=("speech", "activity"), log_dir=tmp_path,
                                  values={"speech_backend": "sphinx", "seed": 3}))
    speech, activity = runner._argv("speech"), runner._argv("activity")
    assert speech[speech.index("--speech-backend") + 1] == "sphinx" and "--seed" in speech
    assert "--speech-backend" not in activity and "--seed" in activity


def test_an_unknown_speech_backend_is_refused(capsys):
    from layers.cli import main

    with pytest.raises(SystemExit) as e:
        main(["launch", "waiter", "--speech-backend", "sphix", "--minutes", "0.01"])
    assert e.value.code == 2
    assert "invalid choice: 'sphix' (choose from 'calibrated', 'sphinx')" in capsys.readouterr().err

def test_a_watchdog_that_fired_is_a_fault_of_the_run():
    """The simulator's wait for a tick's answers and the sequencer's wait for a decision are
    watchdogs (wall clock) in lockstep: a count of either in a process's diagnostics is an event
    of the launch (its exit status 1), other rejections are not."""
    from layers.runtime.launch import watchdog_events
    from layers.transport.messages import Diagnostics

    diagnostics = {
        "sim": Diagnostics(stamp_ns=1, process="sim", rejected={"filter/belief: belief wait timeout": 2,
                                                                "control/skill/*/goal: skill name is not a key chunk": 1}),
        "sequencer": Diagnostics(stamp_ns=1, process="sequencer",
                                 rejected={"reasoner/decide: watchdog: no answer in lockstep": 1}),
        "filter": Diagnostics(stamp_ns=1, process="filter", rejected={"control/speech: unknown label": 4}),
    }
    events = watchdog_events(diagnostics)
    assert len(events) == 2
    assert events[0].startswith("sequencer: reasoner/decide: watchdog") and "(1x)" in events[0]
    assert events[1].startswith("sim: filter/belief: belief wait timeout (2x)")


def test_ticks_a_consumer_missed_free_running_are_in_the_summary():
    from layers.runtime.launch import format_summary, missed_ticks
    from layers.transport.messages import Diagnostics

    sim = Diagnostics(stamp_ns=1, process="sim", rejected={"filter/belief: missed a tick": 7,
                                                           "sequencer/status: missed a tick": 2,
                                                           "filter/belief: belief wait timeout": 1})
    assert missed_ticks({"sim": sim}) == {"filter/belief": 7, "sequencer/status": 2}
    assert missed_ticks({}) == {}
    summary = {"simulated_min": 1.0, "wall_s": 60.0, "real_time_factor": 1.0, "ended": "done", "decisions": 0,
               "programs_total": 0, "programs": {}, "processes": {}, "skipped": {}, "events": [],
               "missed_ticks": {"filter/belief": 7}, "recording": None, "log_dir": "/tmp"}
    assert "warning: 7 ticks had no filter/belief when the next was due" in format_summary(summary)
