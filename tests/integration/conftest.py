"""The whole system as real processes over a real router on the loopback: helpers and fixtures.

Every process a test starts runs in its own session (process group); the fixtures kill every
group at the end, and :func:`assert_gone` checks that none of them is left.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from layers.transport import codec, keyexpr, registry
from layers.transport.recording import read_recording
from tests.conftest import REPO
from tests.runtime.conftest import children_of, client, router, spawn  # noqa: F401  (fixtures used here)

REFERENCE = REPO / "recordings" / "reference-waiter.mcap"
TICK_HZ = 20.0


def group_alive(pgid: int) -> bool:
    """True if process group ``pgid`` still has a member (a zombie counts as gone)."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                return True
    return False


def assert_gone(pgids, timeout_s: float = 5.0) -> None:
    """Every process group in ``pgids`` has ended (waits up to ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    left = [g for g in pgids if group_alive(g)]
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = [g for g in left if group_alive(g)]
    assert not left, f"process groups still alive: {left}"




def layers(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """``layers ARGS`` to completion, in its own process group (killed if it overruns)."""
    p = subprocess.Popen([sys.executable, "-m", "layers.cli", *args], cwd=REPO, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout_s)
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, out.decode(), err.decode())


def launch(record: Path, log_dir: Path, *flags: str, timeout_s: float = 90.0) -> tuple[dict, list[int]]:
    """``layers launch waiter FLAGS --record RECORD --json``; its summary and the process groups it
    started (all killed, and checked gone, before this returns)."""
    p = subprocess.Popen([sys.executable, "-m", "layers.cli", "launch", "waiter", *flags, "--record", str(record),
                          "--json", "--log-dir", str(log_dir)], cwd=REPO, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True)
    groups = {p.pid}
    try:
        deadline = time.monotonic() + timeout_s
        while p.poll() is None and time.monotonic() < deadline:
            groups.update(g for g in map(_pgid, children_of(p.pid)) if g is not None)
            time.sleep(0.2)
        out, err = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        for g in groups | {c for c in children_of(p.pid)}:
            try:
                os.killpg(g, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        p.wait()
    assert_gone(groups)
    assert p.returncode == 0, f"launch exited with {p.returncode}:\n{err.decode()[-3000:]}"
    return json.loads(out.decode().strip().splitlines()[-1]), sorted(groups)


def _pgid(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None


def stamps(path: Path, key: str) -> list[int]:
    """``stamp_ns`` of every message recorded on keys matching relative ``key``, in log order."""
    _, rows = read_recording(path)
    return [json.loads(data)["stamp_ns"] for _, k, data in rows if keyexpr.includes(key, k)]


def belief_rate_hz(path: Path, after_ns: int = -1) -> tuple[float, int, float]:
    """(beliefs per simulated second, beliefs, simulated seconds) over the clock's span after ``after_ns``."""
    clocks = [t for t in stamps(path, "clock") if t > after_ns]
    beliefs = [t for t in stamps(path, "filter/belief") if clocks and clocks[0] <= t <= clocks[-1]]
    span_s = (clocks[-1] - clocks[0]) / 1e9 if clocks else 0.0
    return (len(beliefs) - 1) / span_s if span_s > 0 else 0.0, len(beliefs), span_s


def check_schemas(path: Path) -> dict[str, int]:
    """Every channel of ``path`` carries its type's JSON Schema and every message validates
    against it (an AssertionError names the first that does not); messages per channel."""
    namespace, _ = read_recording(path)
    validators: dict[int, jsonschema.protocols.Validator] = {}
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            assert schema is not None, f"channel '{channel.topic}' has no schema"
            kind = registry.type_for(registry.relative_key(namespace, channel.topic))
            assert (schema.name, schema.encoding) == (codec.schema_name(kind), "jsonschema"), channel.topic
            doc = json.loads(schema.data)
            assert doc == codec.json_schema(kind), f"'{channel.topic}': the schema is not {kind.__name__}'s"
            cls = jsonschema.validators.validator_for(doc)
            cls.check_schema(doc)
            validators[cid] = cls(doc)
            assert channel.message_encoding == "json"
        for _, channel, message in reader.iter_messages():
            errors = list(validators[channel.id].iter_errors(json.loads(message.data)))
            assert not errors, f"'{channel.topic}' at {message.log_time}: {errors[0].message}"
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def _live_children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                out.append(int(entry.name))
    return out


@pytest.fixture(autouse=True)
def nothing_outlives_the_test():
    """After each test (and after the fixtures that started processes are torn down: this one
    is set up first), no process started by this pytest process is still running."""
    yield
    deadline = time.monotonic() + 5.0
    left = _live_children(os.getpid())
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = _live_children(os.getpid())
    assert not left, f"processes left running by the test: {left}"
