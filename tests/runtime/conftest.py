"""Real processes for runtime tests: started in their own process group, always killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from layers.transport.zenoh_bus import ZenohBus, free_port, wait_port
from tests.conftest import REPO

TEST_NODES = "ticker=tests.runtime.nodes:make_ticker,crasher=tests.runtime.nodes:make_crasher"


class Proc:
    """One ``python -m layers.cli ARGS`` child, output in ``log``."""

    def __init__(self, args: list[str], log: Path, env: dict[str, str]) -> None:
        self.args = args
        self.log = log
        with open(log, "wb") as out:
            self.popen = subprocess.Popen([sys.executable, "-m", "layers.cli", *args], cwd=REPO, env=env,
                                          stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                          start_new_session=True)

    @property
    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def wait(self, timeout_s: float) -> int:
        return self.popen.wait(timeout_s)

    def kill(self) -> None:
        self.signal(signal.SIGKILL)
        self.popen.wait()


@pytest.fixture
def spawn(tmp_path):
    """``spawn(*args)`` starts ``layers ARGS``; every child is killed at the end of the test."""
    procs: list[Proc] = []
    env = {**os.environ, "LAYERS_NODES": TEST_NODES, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)}

    def start(*args: str) -> Proc:
        proc = Proc(list(args), tmp_path / f"proc{len(procs)}-{args[0]}.log", env)
        procs.append(proc)
        return proc

    try:
        yield start
    finally:
        for proc in procs:
            proc.kill()


@pytest.fixture
def router(spawn) -> str:
    """A ``layers router`` on a free loopback port; its endpoint."""
    port = free_port()
    spawn("router", "--listen", f"tcp/127.0.0.1:{port}")
    if not wait_port(port, 15.0):
        raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def client(router):
    with ZenohBus("test", connect=[router]) as bus:
        yield bus


def children_of(pid: int) -> list[int]:
    """Processes started by launch ``pid`` (they carry LAYERS_PARENT_PID in their environment)."""
    found = []
    marker = f"LAYERS_PARENT_PID={pid}".encode()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if marker in (entry / "environ").read_bytes().split(b"\0"):
                    found.append(int(entry.name))
            except OSError:
                continue
    return found
