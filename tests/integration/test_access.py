"""Access control (kb/zenoh/README.md): the system launched with kb/zenoh/secure.json5 over TLS on
the loopback, and sessions that do not belong trying to drive the robot while it runs.

One launch serves the module (``layers secure`` writes the folder: a test CA and router
certificate made now, a random password per process). While it runs:

- a session with no credentials, one with the sequencer's name and a wrong password, one that
  speaks plain TCP, and one of a user the dictionary does not know cannot open at all;
- a session authenticated as ``speech`` (a real identity, the wrong one) publishes skill goals,
  a wildcard put over every key, a belief and a decision: the router drops them all;
- first, a session authenticated as ``sequencer`` publishes one goal, which the simulator
  answers (the control: the same goal from the right identity does reach it).

Every outcome is asserted from the recording and the launch's summary.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from layers.transport.access import read_dictionary, write_secure_dir
from layers.transport.messages import Belief, Clock, Decision, SkillGoal, SkillStatus
from layers.transport.recording import read_recording
from layers.transport.zenoh_bus import SessionError, ZenohBus, wait_for
from tests.conftest import REPO
from tests.integration.conftest import assert_gone, _pgid
from tests.runtime.conftest import children_of

SKILL = "MonitorHumanActivity"
GOAL_KEY = f"control/skill/{SKILL}/goal"


def _goal(goal_id: str) -> SkillGoal:
    return SkillGoal(stamp_ns=1, goal_id=goal_id, skill=SKILL, params={"duration_s": 0.5})


def _open(config: Path, endpoint: str, process: str) -> ZenohBus:
    return ZenohBus(process, mode="client", connect=[endpoint], config_file=config)


def _variant(config: Path, tmp: Path, name: str, replace: dict[str, str]) -> Path:
    """A copy of ``config`` (beside it, so its relative paths still hold) with text replaced."""
    text = config.read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    out = config.parent / f"{name}.json5"
    out.write_text(text)
    return out


def _intrude(config: Path, endpoint: str, tmp: Path) -> dict:
    """Every attempt of the module docstring; what each achieved."""
    users = read_dictionary(config.parent / "users.txt")
    out: dict[str, str] = {}
    with _open(config, endpoint, "sequencer") as sequencer:   # the control: the right identity, first
        answered, clocks = [], []
        sequencer.subscribe("clock", Clock, clocks.append)   # the simulator is alive before it subscribes:
        wait_for(lambda: bool(clocks), 20.0)                  # once it ticks, it has subscribed to goals
        sequencer.subscribe(f"control/skill/{SKILL}/status", SkillStatus,
                            lambda m: answered.append(m) if m.goal_id == "control-sequencer" else None)
        sequencer.publish(GOAL_KEY, _goal("control-sequencer"))
        wait_for(lambda: bool(answered), 20.0)
    out["control"] = "answered" if answered else "no answer"
    wrong_pw = tmp / "wrong-users.txt"
    wrong_pw.write_text(f"sequencer:{users['sequencer']}x\n")
    refused = {
        "no credentials": (_variant(config, tmp, "nocreds", {'usrpwd: { dictionary_file: "users.txt" }': "usrpwd: {}"}),
                           "sequencer"),
        "wrong password": (_variant(config, tmp, "wrongpw", {'dictionary_file: "users.txt"': f'dictionary_file: "{wrong_pw}"'}),
                           "sequencer"),
        "unknown user": (_variant(config, tmp, "mallory", {'usrpwd: { dictionary_file: "users.txt" }':
                                                           'usrpwd: { user: "mallory", password: "x" }'}), "mallory"),
    }
    for what, (path, process) in refused.items():
        try:
            bus = _open(path, endpoint, process)
        except SessionError:
            out[what] = "refused"
        else:
            try:
                bus.publish(GOAL_KEY, _goal(f"intruder-{what.replace(' ', '-')}"))
            finally:
                bus.close()
            out[what] = "opened"
    try:
        bus = _open(config, endpoint.replace("tls/", "tcp/"), "sequencer")
    except SessionError:
        out["plain tcp"] = "refused"
    else:
        bus.close()
        out["plain tcp"] = "opened"
    with _open(config, endpoint, "speech") as speech:      # authenticated, but not the sequencer
        for i in range(20):
            speech.publish(GOAL_KEY, _goal(f"intruder-speech-{i}"))
            speech.session.put(f"{speech.namespace}/**", json.dumps(
                {"stamp_ns": 1, "goal_id": f"intruder-wildcard-{i}", "skill": SKILL, "params": {"duration_s": 0.5}}))
            speech.publish("filter/belief", Belief(stamp_ns=10**18 + i, states=("x",), probs=(1.0,)))
            speech.publish("reasoner/decision", Decision(stamp_ns=10**18 + i, action="intruder", value=1.0,
                                                         belief_stamp_ns=0))
            time.sleep(0.05)
    return out


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """(summary text, intrusion outcomes, recording, launch stderr) of one secured launch."""
    tmp = tmp_path_factory.mktemp("access")
    config = write_secure_dir(tmp / "secure")
    record = tmp / "run.mcap"
    p = subprocess.Popen(
        [sys.executable, "-m", "layers.cli", "launch", "waiter", "--minutes", "2", "--rate", "4",
         "--zenoh-config", str(config), "--record", str(record), "--log-dir", str(tmp / "logs")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True)
    groups = {p.pid}
    lines: list[str] = []
    up = threading.Event()

    def read_stderr() -> None:
        for raw in p.stderr:
            line = raw.decode(errors="replace")
            lines.append(line)
            if "processes up" in line:
                up.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while not up.is_set() and p.poll() is None and time.monotonic() < deadline:
            groups.update(g for g in map(_pgid, children_of(p.pid)) if g is not None)
            time.sleep(0.1)
        assert up.is_set(), "".join(lines)[-3000:]
        endpoint = next(line.split(" on ")[-1].strip() for line in lines if line.startswith("launching"))
        assert endpoint.startswith("tls/127.0.0.1:")
        outcomes = _intrude(config, endpoint, tmp)
        out, _ = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
        reader.join(5)
    finally:
        for g in groups | set(children_of(p.pid)):
            try:
                os.killpg(g, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        p.wait()
    assert_gone(groups)
    assert p.returncode == 0, "".join(lines)[-3000:]
    return out.decode(), outcomes, record, "".join(lines)


def test_sessions_that_do_not_authenticate_are_refused(secured):
    _, outcomes, _, _ = secured
    assert outcomes == {"control": "answered", "no credentials": "refused", "wrong password": "refused",
                        "unknown user": "refused", "plain tcp": "refused"}


def test_the_wrong_identity_cannot_drive_the_robot_and_the_right_one_can(secured):
    _, _, record, _ = secured
    _, rows = read_recording(record)
    goals = [json.loads(d)["goal_id"] for _, k, d in rows if k.startswith("control/skill/") and k.endswith("/goal")]
    statuses = {json.loads(d)["goal_id"] for _, k, d in rows if k.startswith("control/skill/") and k.endswith("/status")}
    assert not [g for g in goals if g.startswith("intruder")]
    assert not [g for g in statuses if g.startswith("intruder")]
    assert "control-sequencer" in goals and "control-sequencer" in statuses   # the simulator got it
    beliefs = [json.loads(d) for _, k, d in rows if k == "filter/belief"]
    decisions = [json.loads(d) for _, k, d in rows if k == "reasoner/decision"]
    assert beliefs and all(b["stamp_ns"] < 10**18 for b in beliefs)
    assert decisions and all(d["action"] != "intruder" for d in decisions)
    assert not [k for _, k, _ in rows if "*" in k]                          # the wildcard put neither


def test_the_system_keeps_running(secured):
    summary, _, record, _ = secured
    assert summary.startswith("2.00 simulated minutes") and "event:" not in summary   # no process died
    clocks = [json.loads(d)["stamp_ns"] for _, k, d in read_recording(record)[1] if k == "clock"]
    assert clocks[-1] >= 119 * 10**9
    executed = [json.loads(d) for _, k, d in read_recording(record)[1] if k == "sequencer/executed"]
    assert len(executed) >= 10          # the sequencer kept running programs, goals kept flowing
