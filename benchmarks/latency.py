"""End-to-end latency from a measurement being published to the belief that includes it (printed).

Three OS processes on the loopback: a ``layers router``, a ``layers run filter --scenario waiter``
(both started here, each in its own process group, killed on every exit path), and this one,
which plays the simulator over a :class:`~layers.transport.zenoh_bus.ZenohBus` client. Per tick
``k`` (stamp ``t_k = k * 50 ms``) it publishes localization, force-torque (frame
``wrist_gravity``) and speech (an n-best with ``silence``), all stamped ``t_k``, then the clock
``t_k``. The filter applies the three 20 Hz streams at the first tick at or after their stamp and
waits until each has delivered up to the tick (:mod:`layers.filter.schedule`), so the belief
stamped ``t_k`` is the first one that includes the measurements of tick ``k``.

Measured, all in this process with ``time.perf_counter_ns`` (one clock, no synchronisation):

- ``meas``: belief ``t_k`` arrival - publish of the last measurement of tick ``k`` (speech);
- ``clock``: belief ``t_k`` arrival - publish of the clock ``t_k``.

Two pacings, one filter process (stamps keep increasing across them):

1. ``20 Hz``: tick ``k`` starts at wall time ``k * 50 ms`` (the simulator at ``--rate 1``);
2. ``closed loop``: the next tick starts once the belief of the previous one arrived (the
   simulator at ``--rate max``), but not sooner than ``1 / --fast-hz`` after the previous tick
   (0: no cap).

The first ``--warmup`` ticks of each pacing are discarded. A tick without a belief within
``--timeout-s`` is counted, not measured. A tick the filter had to force because the next clock
came before one of its measurements (DESIGN's schedule; logged by the filter at INFO only) shows
as a latency of at least one tick period, 50 ms, and is counted as such.

    python benchmarks/latency.py [--ticks 2000] [--warmup 50] [--fast-hz 200] [--filter-mode fpomdp]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from layers.transport.messages import Belief, Clock, ForceTorque, Localization, Speech  # noqa: E402
from layers.transport.zenoh_bus import ZenohBus, free_port, wait_for, wait_port  # noqa: E402

TICK_NS = 50_000_000
COV = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
TARGET_P99_MS = 5.0


def spawn(args: list[str], log: Path) -> subprocess.Popen:
    """``python -m layers.cli ARGS`` in its own process group, output to ``log``."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "layers.cli", *args], cwd=REPO, stdin=subprocess.DEVNULL,
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def kill(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait()


class Arrivals:
    """Wall arrival time (perf_counter_ns) of each belief, by stamp; waitable."""

    def __init__(self) -> None:
        self.at: dict[int, int] = {}
        self.cond = threading.Condition()

    def on_belief(self, b: Belief) -> None:
        now = time.perf_counter_ns()
        with self.cond:
            self.at.setdefault(b.stamp_ns, now)
            self.cond.notify_all()

    def wait(self, stamp_ns: int, timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: stamp_ns in self.at, timeout_s)


class Sim:
    """Publishes the measurements then the clock of tick ``k``; records the publish times."""

    def __init__(self, bus: ZenohBus) -> None:
        self.bus = bus
        self.meas_ns: dict[int, int] = {}
        self.clock_ns: dict[int, int] = {}

    def tick(self, k: int, rate: float) -> int:
        t = k * TICK_NS
        p = 0.6 + 0.3 * ((k % 7) / 7.0)  # vary the n-best a little, tick to tick
        bus = self.bus
        bus.publish("control/localization", Localization(stamp_ns=t, x_m=1.5, y_m=2.5, yaw_rad=0.0, covariance=COV))
        bus.publish("control/force_torque", ForceTorque(stamp_ns=t, force_n=(0.0, 0.0, 0.0),
                                                        torque_nm=(0.0, 0.0, 0.0), frame="wrist_gravity"))
        bus.publish("control/speech", Speech(stamp_ns=t, utterances=("silence", "want"), probs=(1.0 - p, p)))
        self.meas_ns[t] = time.perf_counter_ns()
        bus.publish("clock", Clock(stamp_ns=t, rate=rate))
        self.clock_ns[t] = time.perf_counter_ns()
        return t


def run_fixed(sim: Sim, arrivals: Arrivals, first: int, n: int, hz: float, timeout_s: float) -> list[int]:
    """Ticks ``first .. first+n-1`` at ``hz`` wall ticks per second; their stamps."""
    period_ns = int(1e9 / hz)
    start = time.perf_counter_ns()
    stamps = []
    for i in range(n):
        due = start + i * period_ns
        while (left := due - time.perf_counter_ns()) > 0:
            time.sleep(left / 1e9)
        stamps.append(sim.tick(first + i, rate=1.0))
    if stamps:
        arrivals.wait(stamps[-1], timeout_s)
    return stamps


def run_closed(sim: Sim, arrivals: Arrivals, first: int, n: int, cap_hz: float, timeout_s: float) -> list[int]:
    """Ticks ``first .. first+n-1``, each after the previous belief (and ``1/cap_hz``); their stamps."""
    min_ns = int(1e9 / cap_hz) if cap_hz > 0 else 0
    stamps = []
    last = 0
    for i in range(n):
        while (left := last + min_ns - time.perf_counter_ns()) > 0:
            time.sleep(left / 1e9)
        last = time.perf_counter_ns()
        t = sim.tick(first + i, rate=0.0)
        stamps.append(t)
        arrivals.wait(t, timeout_s)
    return stamps


def summarise(name: str, stamps: list[int], sim: Sim, arrivals: Arrivals, wall_s: float) -> dict:
    got = [t for t in stamps if t in arrivals.at]
    meas = np.array([arrivals.at[t] - sim.meas_ns[t] for t in got], dtype=float) / 1e6
    clock = np.array([arrivals.at[t] - sim.clock_ns[t] for t in got], dtype=float) / 1e6
    row = dict(name=name, ticks=len(stamps), missing=len(stamps) - len(got), rate_hz=len(stamps) / wall_s,
               slow=int(np.count_nonzero(meas >= TICK_NS / 1e6)))
    for label, v in (("meas", meas), ("clock", clock)):
        if v.size:
            row[label] = dict(median=float(np.median(v)), p90=float(np.percentile(v, 90)),
                              p99=float(np.percentile(v, 99)), max=float(v.max()))
    return row


def print_row(row: dict) -> None:
    print(f"{row['name']}: {row['ticks']} ticks at {row['rate_hz']:.1f} Hz wall, {row['missing']} without a belief, "
          f"{row['slow']} with latency >= {TICK_NS / 1e6:g} ms (e.g. a tick forced by the next clock)")
    for label, what in (("meas", "last measurement published -> belief arrived"),
                        ("clock", "clock published -> belief arrived")):
        s = row.get(label)
        if s is None:
            print(f"  {what}: no beliefs")
            continue
        flag = "" if label != "meas" else ("  (p99 target < %.0f ms: %s)" % (
            TARGET_P99_MS, "met" if s["p99"] < TARGET_P99_MS else "NOT met"))
        print(f"  {what}: median {s['median']:.3f}  p90 {s['p90']:.3f}  p99 {s['p99']:.3f}  max {s['max']:.3f} ms{flag}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=2000, help="measured ticks per pacing (default: %(default)s)")
    ap.add_argument("--warmup", type=int, default=50, help="discarded ticks before each pacing (default: %(default)s)")
    ap.add_argument("--hz", type=float, default=20.0, help="the fixed pacing, wall ticks/s (default: %(default)s)")
    ap.add_argument("--fast-hz", type=float, default=200.0,
                    help="cap of the closed-loop pacing, ticks/s; 0: none (default: %(default)s)")
    ap.add_argument("--timeout-s", type=float, default=1.0, help="wait for one belief (default: %(default)s)")
    ap.add_argument("--filter-mode", choices=("fpomdp", "pomdp", "mdp"), default="fpomdp")
    ap.add_argument("--keep-logs", action="store_true", help="print where the process logs are and keep them")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="layers-latency-"))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    procs: list[subprocess.Popen] = []
    filter_log = tmp / "filter.log"
    try:
        procs.append(spawn(["router", "--listen", endpoint], tmp / "router.log"))
        if not wait_port(port, 20.0):
            raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")
        procs.append(spawn(["run", "filter", "--scenario", "waiter", "--filter-mode", args.filter_mode,
                            "--connect", endpoint], filter_log))
        with ZenohBus("bench", connect=[endpoint]) as bus:
            if not wait_for(lambda: "filter" in bus.alive(0.5), 60.0):
                raise RuntimeError(f"the filter did not come up:\n{filter_log.read_text()[-3000:]}")
            arrivals = Arrivals()
            bus.subscribe("filter/belief", Belief, arrivals.on_belief)
            sim = Sim(bus)
            rows = []
            k = 0
            for name, run, hz in ((f"{args.hz:g} Hz", run_fixed, args.hz),
                                  ("closed loop" + (f" (cap {args.fast_hz:g} Hz)" if args.fast_hz > 0 else ""),
                                   run_closed, args.fast_hz)):
                stamps = run(sim, arrivals, k, args.warmup, hz, args.timeout_s)
                k += len(stamps)
                t0 = time.perf_counter()
                stamps = run(sim, arrivals, k, args.ticks, hz, args.timeout_s)
                wall = time.perf_counter() - t0
                k += len(stamps)
                rows.append(summarise(name, stamps, sim, arrivals, wall))
            time.sleep(0.2)
        print(f"filter mode {args.filter_mode}; router, filter and this process on {endpoint}; "
              f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        for row in rows:
            print_row(row)
        if args.keep_logs:
            print(f"logs in {tmp}")
        return 0
    finally:
        for p in reversed(procs):
            kill(p)
        if not args.keep_logs:
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()


if __name__ == "__main__":
    sys.exit(main())
