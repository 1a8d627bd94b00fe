"""Transport figures over a real router on loopback (printed, not asserted).

1. Recorder throughput: this process publishes N payloads of about 200 bytes (a reliable,
   blocking stream) as fast as it can to a ``layers record`` process through a ``layers router``;
   reported: messages/s from the first publish until the recorder has written them all, and the
   payloads it lost (published - written).
2. Latency: a publisher process sends stamped messages at a fixed rate; this process subscribes
   and measures wall-clock receive - send (one host, one clock): median and p99.
3. Shutdown: wall time from SIGTERM to exit of a ``layers run`` process.
4. Per-message CPU, in microseconds: (a) in this process, no network: building a message (its
   checks), the publish path without Zenoh (key check, encode with its check) and the receive
   path without Zenoh (decode, validate, count, call back), for each message of a simulator
   tick; (b) over the router: a publisher process sends messages of each kind at a fixed rate
   and reports its CPU per message (all its threads, Zenoh's included, and the calling thread
   alone); this process subscribes and reports its own CPU per message received.
5. Tick loop (what ``--rate max`` is bound by): a "sim" process publishes a tick's pose,
   localization, wrench and clock, then waits for the belief of that tick; this process, as the
   "filter", publishes features and belief on each clock. Reported: wall time per tick, CPU
   per tick of both processes and of the router.

    python benchmarks/transport.py [--messages 100000] [--latency-messages 2000] [--latency-rate 500]
                                   [--wire-messages 2000] [--ticks 2000] [--only cpu]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import resource
import tempfile
import threading
import time
import timeit
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from layers.transport import codec, messages as m, registry  # noqa: E402
from layers.transport.bus import DiagnosticCounters, check_publish, receiver  # noqa: E402
from layers.transport.recording import recording_info  # noqa: E402
from layers.transport.zenoh_bus import ZenohBus, free_port, wait_for, wait_port  # noqa: E402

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


def tick_messages(t: int) -> list[tuple[str, m.Message]]:
    """One simulator tick's messages (as the sim publishes them) and the filter's two replies."""
    cov = ((2.5e-3, 6.8e-5, 1.2e-5), (6.8e-5, 2.5e-3, -3.1e-6), (1.2e-5, -3.1e-6, 7.6e-4))
    states = tuple(f"s{i:02d}" for i in range(20))
    return [
        ("sim/truth/robot_pose", m.TruthRobotPose(stamp_ns=t, x_m=1.5, y_m=2.5, yaw_rad=-1.17)),
        ("control/localization", m.Localization(stamp_ns=t, x_m=1.49, y_m=2.53, yaw_rad=-1.17, covariance=cov)),
        ("control/force_torque", m.ForceTorque(stamp_ns=t, force_n=(-0.08, 0.05, -0.14), torque_nm=(0.006, 0.003, 0.0),
                                               frame="wrist_gravity")),
        ("control/skill/DriveToPos/status", m.SkillStatus(stamp_ns=t, goal_id="19:drive/bounded/go#1", skill="DriveToPos",
                                                          state="running")),
        ("clock", m.Clock(stamp_ns=t, rate=0.0)),
        ("control/speech", m.Speech(stamp_ns=t, utterances=("silence", "want", "yes", "a", "b", "no"),
                                    probs=(0.8, 0.05, 0.04, 0.04, 0.035, 0.035))),
        ("filter/features", m.Features(stamp_ns=t, features={
            "location": {"wait": 1.0, "counter": 0.0, "table_a": 0.0, "table_b": 0.0},
            "holding": {"none": 1.0, "cup": 0.0},
            "dialogue": {"absent": 0.4, "no_cup": 0.2, "cup_a": 0.2, "cup_b": 0.2},
            "activity": {"none": 0.2, "idle": 0.7, "wave": 0.1}})),
        ("filter/belief", m.Belief(stamp_ns=t, states=states, probs=(0.05,) * 20)),
    ]


def _us(f, n: int = 2000) -> float:
    return min(timeit.repeat(f, number=n, repeat=5)) / n * 1e6


def local_costs() -> dict:
    """CPU (us) of building, publishing and receiving each tick message, without Zenoh."""
    counters, out = DiagnosticCounters("bench"), {}
    for key, msg in tick_messages(50_000_000):
        kind, data = type(msg), codec.encode(msg)
        fields = {f: getattr(msg, f) for f in msg.__struct_fields__}
        deliver = receiver(counters, registry.stream_for(key), lambda x: None, strict=False)
        out[key] = {"build_us": round(_us(lambda: kind(**fields)), 1),
                    "publish_us": round(_us(lambda: (check_publish(key, msg), codec.encode(msg),
                                                     registry.full_key("robot", key))), 1),
                    "receive_us": round(_us(lambda: (registry.relative_key("robot", f"robot/{key}"),
                                                     deliver(key, data))), 1)}
    return out


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


WIRE = """
import json, resource, sys, time
sys.path.insert(0, sys.argv[1])
from benchmarks.transport import tick_messages, _cpu_s
from layers.transport.zenoh_bus import ZenohBus, wait_for
endpoint, n, rate = sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
out = {}
with ZenohBus("pinger", connect=[endpoint]) as bus:
    wait_for(lambda: "pong" in bus.alive(), 20.0)
    time.sleep(1.0)
    for key, msg in tick_messages(0):
        if key == "clock":
            continue
        kind, fields = type(msg), {f: getattr(msg, f) for f in msg.__struct_fields__ if f != "stamp_ns"}
        c0, caller, t0 = _cpu_s(), 0.0, time.perf_counter()
        for i in range(n):
            delay = t0 + i / rate - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            a = time.thread_time()
            bus.publish(key, kind(stamp_ns=i, **fields))
            caller += time.thread_time() - a
        out[key] = {"publish_us": round((_cpu_s() - c0) / n * 1e6, 1), "caller_us": round(caller / n * 1e6, 1)}
        time.sleep(0.2)
        bus.publish("clock", tick_messages(0)[4][1])      # end of this key
        time.sleep(0.3)
print(json.dumps(out), flush=True)
"""


def wire_costs(n: int, rate: float, tmp: Path, endpoint: str) -> dict:
    """CPU (us) per message over the router: the publisher's (process, caller) and this subscriber's."""
    got: dict[str, int] = {}
    marks: list[tuple[float, dict[str, int]]] = []
    lock = threading.Lock()
    with ZenohBus("pong", connect=[endpoint]) as bus:
        def on(key):
            def count(_msg) -> None:
                with lock:
                    got[key] = got.get(key, 0) + 1
            return count
        for key, msg in tick_messages(0):
            if key != "clock":
                bus.subscribe(key, type(msg), on(key))
        bus.subscribe("clock", m.Clock, lambda _c: marks.append((_cpu_s(), dict(got))))
        bus.declare_alive()
        marks.append((_cpu_s(), {}))
        pub = spawn(["-c", WIRE, str(REPO), endpoint, str(n), str(rate)], tmp / "wire.log")
        try:
            pub.wait(120 + 10 * n / rate)
        finally:
            kill(pub)
        lines = (tmp / "wire.log").read_text().strip().splitlines()
        sent = json.loads(lines[-1])
    keys = [k for k, _ in tick_messages(0) if k != "clock"]
    # the first mark is taken before the publisher starts (its start-up and idle second count
    # against the first key); from the second key on, each window is exactly one key's messages
    for key, (c0, _), (c1, counts) in zip(keys, marks, marks[1:]):
        sent[key]["receive_us"] = round((c1 - c0) / max(1, counts.get(key, 0)) * 1e6, 1)
        sent[key]["received"] = counts.get(key, 0)
    return sent


SIM = """
import json, sys, threading, time
sys.path.insert(0, sys.argv[1])
from benchmarks.transport import tick_messages, _cpu_s
from layers.transport import messages as m
from layers.transport.zenoh_bus import ZenohBus, wait_for
endpoint, n = sys.argv[2], int(sys.argv[3])
cond, last = threading.Condition(), [-1]
with ZenohBus("sim", connect=[endpoint]) as bus:
    def on_belief(b):
        with cond:
            last[0] = b.stamp_ns
            cond.notify_all()
    bus.subscribe("filter/belief", m.Belief, on_belief)
    wait_for(lambda: "filter" in bus.alive(), 20.0)
    time.sleep(0.5)
    def tick(i):
        t = (i + 1) * 50_000_000
        for key, msg in tick_messages(t)[:5]:
            bus.publish(key, type(msg)(**{f: getattr(msg, f) for f in msg.__struct_fields__}))
        with cond:
            while last[0] < t:
                if not cond.wait(5.0):
                    raise TimeoutError(f"no belief for tick {i}")
    for i in range(100):
        tick(i)
    c0, w0 = _cpu_s(), time.perf_counter()
    for i in range(100, 100 + n):
        tick(i)
    print(json.dumps({"tick_us": (time.perf_counter() - w0) / n * 1e6, "sim_cpu_us": (_cpu_s() - c0) / n * 1e6}),
          flush=True)
"""


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tick_loop(n: int, tmp: Path, endpoint: str, router_pid: int) -> dict:
    """Wall time and CPU per tick of the sim -> filter -> sim loop (module docstring, 5)."""
    ticks: list[tuple[float, float, float]] = []
    with ZenohBus("filter", connect=[endpoint]) as bus:
        replies = tick_messages(0)[6:]

        def on_clock(c: m.Clock) -> None:
            ticks.append((time.perf_counter(), _cpu_s(), _proc_cpu_s(router_pid)))
            for key, msg in replies:
                bus.publish(key, type(msg)(**{f: getattr(msg, f) for f in msg.__struct_fields__ if f != "stamp_ns"},
                                           stamp_ns=c.stamp_ns))

        for key, msg in tick_messages(0)[:4]:
            bus.subscribe(key, type(msg), lambda _x: None)
        bus.subscribe("clock", m.Clock, on_clock)
        bus.declare_alive()
        sim = spawn(["-c", SIM, str(REPO), endpoint, str(n)], tmp / "sim.log")
        try:
            sim.wait(120 + n * 0.05)
        finally:
            kill(sim)
    lines = (tmp / "sim.log").read_text().strip().splitlines()
    out = json.loads(lines[-1])
    (_, c0, r0), (_, c1, r1) = ticks[100], ticks[-1]
    k = len(ticks) - 1 - 100
    out.update(filter_cpu_us=(c1 - c0) / k * 1e6, router_cpu_us=(r1 - r0) / k * 1e6, ticks=n)
    return {key: round(v, 1) if isinstance(v, float) else v for key, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--messages", type=int, default=100_000)
    ap.add_argument("--latency-messages", type=int, default=2000)
    ap.add_argument("--latency-rate", type=float, default=500.0)
    ap.add_argument("--wire-messages", type=int, default=2000, help="messages per key for per-message CPU")
    ap.add_argument("--wire-rate", type=float, default=1000.0)
    ap.add_argument("--ticks", type=int, default=2000, help="ticks of the tick loop")
    ap.add_argument("--only", choices=("cpu",), help="cpu: only the per-message CPU and the tick loop")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    results: dict = {"local": local_costs()}
    with tempfile.TemporaryDirectory(prefix="layers-bench-") as d:
        tmp = Path(d)
        router = spawn(["-m", "layers.cli", "router", "--listen", endpoint], tmp / "router.log")
        try:
            if not wait_port(port, 20.0):
                raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")
            results["wire"] = wire_costs(args.wire_messages, args.wire_rate, tmp, endpoint)
            results["tick"] = tick_loop(args.ticks, tmp, endpoint, router.pid)
            if args.only is None:
                results.update(recorder=recorder_throughput(args.messages, tmp, endpoint),
                               latency=latency(args.latency_messages, args.latency_rate, tmp, endpoint),
                               shutdown=shutdown(tmp, endpoint))
        finally:
            kill(router)
    if args.json:
        print(json.dumps(results))
        return
    print(f"per-message CPU in us (local: no network; wire: over the router at {args.wire_rate:g} msg/s)")
    print(f"  {'key':34s} {'build':>6s} {'publish':>8s} {'receive':>8s} | {'wire pub':>8s} {'(caller)':>8s} "
          f"{'wire recv':>9s}")
    for key, loc in results["local"].items():
        w = results["wire"].get(key, {})
        print(f"  {key:34s} {loc['build_us']:6.1f} {loc['publish_us']:8.1f} {loc['receive_us']:8.1f} | "
              f"{w.get('publish_us', float('nan')):8.1f} {w.get('caller_us', float('nan')):8.1f} "
              f"{w.get('receive_us', float('nan')):9.1f}")
    t = results["tick"]
    print(f"tick loop: {t['ticks']} ticks, {t['tick_us']:.0f} us per tick; CPU per tick: sim {t['sim_cpu_us']:.0f} us, "
          f"filter {t['filter_cpu_us']:.0f} us, router {t['router_cpu_us']:.0f} us")
    if args.only is not None:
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
