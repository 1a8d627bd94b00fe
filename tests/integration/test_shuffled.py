"""The processes started one by one with ``layers run``, in a shuffled order, on one router.

No process may depend on another being up first: the simulator (at ``--rate 5``, so that it
does not finish before the others are up) may tick before the filter exists, the reasoner may
be queried before it is up, the recorder may join late. Once all are up, the system behaves as
under ``layers launch``: beliefs at 20 Hz of simulated time, decisions and programs, valid
messages on schema'd channels.
"""

from __future__ import annotations

import random
import signal
import threading
import time

import pytest

from layers.transport.messages import Clock
from tests.integration.conftest import (TICK_HZ, assert_gone, belief_rate_hz, check_schemas, layers, stamps)

PROCESSES = ("recorder", "filter", "reasoner", "sequencer", "speech", "activity", "sim")
SEED = 7
RUN_WALL_S = 4.0  # after every process is up: about 20 simulated seconds at --rate 5


def _flags(name: str, record) -> list[str]:
    if name == "recorder":
        return ["--out", str(record)]
    own = {"sim": ["--rate", "5", "--seed", "3"], "filter": ["--controller", "fpomdp"],
           "reasoner": ["--controller", "fpomdp"], "sequencer": ["--controller", "fpomdp"]}
    return own.get(name, []) + ["--scenario", "waiter"]


def test_processes_started_in_a_shuffled_order(spawn, router, client, tmp_path):
    order = list(PROCESSES)
    random.Random(SEED).shuffle(order)
    record = tmp_path / "shuffled.mcap"
    alive: set[str] = set()
    cond = threading.Condition()
    now = {"ns": 0}

    def on_alive(name: str, up: bool) -> None:
        with cond:
            (alive.add if up else alive.discard)(name)
            cond.notify_all()

    def on_clock(m: Clock) -> None:
        now["ns"] = max(now["ns"], m.stamp_ns)

    client.watch_alive(on_alive)
    client.subscribe("clock", Clock, on_clock)
    procs = {}
    for name in order:
        procs[name] = spawn("run", name, *_flags(name, record), "--connect", router)
        deadline = time.monotonic() + 60
        with cond:
            while name not in alive and procs[name].popen.poll() is None and time.monotonic() < deadline:
                cond.wait(0.1)
        assert name in alive or procs[name].popen.poll() is not None, f"{name} did not come up in 60 s"
        assert procs[name].popen.poll() is None, f"{name} exited:\n{procs[name].output[-2000:]}"
    up_ns = now["ns"]
    time.sleep(RUN_WALL_S)
    groups = [p.popen.pid for p in procs.values()]
    # the simulator first (no more ticks, so nothing publishes while the others close), the
    # recorder last (it records everything until then)
    for name in ["sim"] + [n for n in PROCESSES if n not in ("sim", "recorder")] + ["recorder"]:
        procs[name].signal(signal.SIGTERM)
        assert procs[name].wait(15) in (0, -signal.SIGTERM), f"{name}:\n{procs[name].output[-2000:]}"
    assert_gone(groups)

    rate, n, span_s = belief_rate_hz(record, after_ns=up_ns)
    print(f"order {order}: all up at {up_ns / 1e9:.1f} s simulated, then {n} beliefs in {span_s:.1f} s")
    assert span_s > 5.0, f"only {span_s:.1f} simulated seconds after all were up (order {order})"
    assert rate == pytest.approx(TICK_HZ, rel=0.05), (order, n, span_s)
    assert [t for t in stamps(record, "reasoner/decision") if t > up_ns], f"no decision (order {order})"
    assert [t for t in stamps(record, "sequencer/executed") if t > up_ns], f"no program ran (order {order})"
    check_schemas(record)
    if order.index("recorder") < order.index("sim") and order.index("filter") < order.index("sim"):
        done = layers("replay", str(record), "--check")  # the recording has the filter's every input
        assert done.returncode == 0, done.stdout + done.stderr[-2000:]
