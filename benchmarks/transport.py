"""Transport figures over a real router on loopback (printed, not asserted).

1. Recorder throughput: this process publishes N payloads of about 200 bytes (a reliable,
   blocking stream) as fast as it can to a ``layers record`` process through a ``layers router``;
   reported: messages/s from the first publish until the recorder has written them all, and the
   payloads it lost (published - written).
2. Latency: a publisher process sends stamped messages at a fixed rate; this process subscribes
   and measures wall-clock receive - send (one host, one clock): median and p99.
3. Shutdown: wall time from SIGTERM to exit of a ``layers run`` process.

    python benchmarks/transport.py [--messages 100000] [--latency-messages 2000] [--latency-rate 500]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from layers.transport import codec, messages as m  # noqa: E402
from layers.transport.replay import recording_info  # noqa: E402
from layers.transport.zenoh_bus import ZenohBus, free_port, wait_for  # noqa: E402

KEY = "control/skill/bench/status"


def payload(i: int) -> bytes:
    msg = m.SkillStatus(stamp_ns=i, goal_id=f"goal-{i:08d}", skill="bench", state="running", reason="x" * 110)
    return codec.encode(msg)


def spawn(args: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True, env={**os.environ, **(env or {})})


def kill(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait()


def wait_port(port: int) -> None:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(port)


def recorder_throughput(n: int, tmp: Path, endpoint: str) -> dict:
    out = tmp / "bench.mcap"
    rec = spawn(["-m", "layers.cli", "record", str(out), "--include", "control/**", "--connect", endpoint],
                tmp / "recorder.log")
    try:
        with ZenohBus("bench", connect=[endpoint]) as bus:
            if not wait_for(lambda: "recorder" in bus.alive(), 20.0):
                raise RuntimeError((tmp / "recorder.log").read_text())
            data = [payload(i) for i in range(n)]
            size = sum(map(len, data)) / n

            def status() -> m.ControlState:
                return bus.query("recorder/control", m.Control(stamp_ns=0, command="status"), m.ControlState, 5.0)

            t0 = time.perf_counter()
            for d in data:
                bus.publish_raw(KEY, d)
            t_pub = time.perf_counter() - t0
            wait_for(lambda: status().detail["written"] >= n, 120.0, poll_s=0.02)
            t_all = time.perf_counter() - t0
            state = status()
        rec.send_signal(signal.SIGTERM)
        rec.wait(20)
        info = recording_info(out)
        return {"messages": n, "payload_bytes": round(size), "publish_s": round(t_pub, 3),
                "recorded_s": round(t_all, 3), "msgs_per_s": round(n / t_all), "publish_msgs_per_s": round(n / t_pub),
                "written": state.detail["written"], "dropped": state.detail["dropped"], "in_file": info.messages}
    finally:
        kill(rec)


PUBLISHER = """
import sys, time
from layers.transport import messages as m
from layers.transport.zenoh_bus import ZenohBus, wait_for
endpoint, n, rate = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
with ZenohBus("pinger", connect=[endpoint]) as bus:
    time.sleep(1.0)  # let the subscriber's interest reach us
    t0 = time.perf_counter()
    for i in range(n):
        delay = t0 + i / rate - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        bus.publish("control/skill/ping/status", m.SkillStatus(stamp_ns=time.time_ns(), goal_id=str(i), skill="ping", state="running"))
    time.sleep(0.5)
"""


def latency(n: int, rate: float, tmp: Path, endpoint: str) -> dict:
    lat: list[int] = []
    with ZenohBus("pong", connect=[endpoint]) as bus:
        bus.subscribe("control/skill/ping/status", m.SkillStatus, lambda s: lat.append(time.time_ns() - s.stamp_ns))
        pub = spawn(["-c", PUBLISHER, endpoint, str(n), str(rate)], tmp / "pinger.log")
        try:
            pub.wait(60 + n / rate)
        finally:
            kill(pub)
    a = np.array(lat) / 1e6
    return {"messages": n, "received": len(lat), "rate_hz": rate, "median_ms": round(float(np.median(a)), 3),
            "p99_ms": round(float(np.percentile(a, 99)), 3), "max_ms": round(float(a.max()), 3)}


def shutdown(tmp: Path, endpoint: str, trials: int = 3) -> dict:
    times = []
    for i in range(trials):
        out = tmp / f"stop{i}.mcap"
        with ZenohBus("watch", connect=[endpoint]) as bus:
            p = spawn(["-m", "layers.cli", "record", str(out), "--connect", endpoint], tmp / f"stop{i}.log")
            try:
                wait_for(lambda: "recorder" in bus.alive(), 20.0)
                t0 = time.perf_counter()
                p.send_signal(signal.SIGTERM)
                p.wait(10)
                times.append(time.perf_counter() - t0)
            finally:
                kill(p)
    return {"trials": trials, "sigterm_to_exit_s": [round(t, 3) for t in times]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=100_000)
    ap.add_argument("--latency-messages", type=int, default=2000)
    ap.add_argument("--latency-rate", type=float, default=500.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="layers-bench-") as d:
        tmp = Path(d)
        router = spawn(["-m", "layers.cli", "router", "--listen", endpoint], tmp / "router.log")
        try:
            wait_port(port)
            results = {"recorder": recorder_throughput(args.messages, tmp, endpoint),
                       "latency": latency(args.latency_messages, args.latency_rate, tmp, endpoint),
                       "shutdown": shutdown(tmp, endpoint)}
        finally:
            kill(router)
    if args.json:
        print(json.dumps(results))
        return
    r, lat, sd = results["recorder"], results["latency"], results["shutdown"]
    print(f"recorder: {r['messages']} messages of {r['payload_bytes']} B recorded in {r['recorded_s']} s "
          f"= {r['msgs_per_s']} msg/s (publisher alone {r['publish_msgs_per_s']} msg/s); "
          f"written {r['written']}, dropped {r['dropped']}, in file {r['in_file']}")
    print(f"latency: {lat['received']}/{lat['messages']} received at {lat['rate_hz']:g} Hz: "
          f"median {lat['median_ms']} ms, p99 {lat['p99_ms']} ms, max {lat['max_ms']} ms")
    print(f"shutdown: SIGTERM to exit {sd['sigterm_to_exit_s']} s")


if __name__ == "__main__":
    main()
