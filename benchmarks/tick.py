"""Where a tick's wall time goes in the whole distributed system at ``--rate max`` (printed, not asserted).

    python benchmarks/tick.py [--minutes 1] [--seed 0] [--controller fpomdp] [--no-record] [--json]

Launches the waiter system exactly as ``layers demo`` does (:class:`layers.runtime.launch.Launch`:
a router and every process as its own OS process, recorder and viz included unless
``--no-record``) and, from this process, follows it three ways:

1. **Per hop** (the critical path of a tick): a tap (:meth:`ZenohBus.tap`, a client session
   of this process) receives every message with the wall time its publisher sent it (the Zenoh
   attachment; one host, one clock). At ``--rate max`` a tick ``T`` is one chain, and its
   rows add up to the tick:

   - ``sim``: from the later of the answers of ``T - 1`` it waits for (``filter/belief``,
     the last ``sequencer/status``) to its first message of ``T``: the answer's trip back, the
     goals, the skills, the physics and the sensors;
   - ``sim publishing``: from that first message to the clock of ``T`` (ground truth,
     measurements, skill statuses, clock);
   - ``recognisers``: from the clock to the filter's last input (speech and activity start at
     ``sim/truth/robot_pose``, before the clock; this is what is left of them after it);
   - ``filter``: from its last input to ``filter/belief`` of ``T``;
   - ``sequencer``: from the belief to its last status of ``T`` (with the decide round trip
     to the reasoner on the ticks with a decision, shown apart).

   Each row holds the bus hop into the process and the process's work; the transit of one hop
   (publisher, router, subscriber: what the tap itself sees) is printed per key below.
2. **Per process**: CPU time per tick of every process (``/proc/PID/stat``, all threads, Zenoh's
   included), sampled while the simulator runs; the router's too.
3. **Inside the simulator**: the wall time of each phase of its step (goals and skills,
   physics, sensors and the rest of the world, publishing), from the ``busy_ns`` of its
   diagnostics.

The machine is shared: print ``uptime`` beside the figures. To see inside one process, run
``py-spy record --pid PID`` (``pip install py-spy``) on it while this runs.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from layers.runtime.launch import Launch, LaunchOptions  # noqa: E402
from layers.runtime.vocabulary import describe  # noqa: E402
from layers.transport import codec  # noqa: E402
from layers.transport.messages import Diagnostics  # noqa: E402
from layers.transport.zenoh_bus import ZenohBus, wait_port  # noqa: E402

STAMP = re.compile(rb'^\{"stamp_ns":(\d+)')
SIM_FIRST = ("sim/truth/", "control/localization", "control/force_torque")
FILTER_INPUTS = ("clock", "control/localization", "control/force_torque", "control/speech", "control/activity")
WARMUP_TICKS = 20


class Tap:
    """Every message's key, stamp, send and receive wall times, and the processes' CPU over time."""

    def __init__(self, runner: Launch) -> None:
        self.runner = runner
        self.rows: list[tuple[str, bytes, int | None, int]] = []
        self.cpu: list[tuple[int, dict[str, float]]] = []
        self.done = threading.Event()
        self.ready = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        if not wait_port(self.runner.port, 30.0):
            self.ready.set()
            return
        with ZenohBus("tap", namespace=self.runner.options.namespace, connect=[self.runner.endpoint]) as bus:
            bus.tap("**", lambda *row: self.rows.append(row))
            self.ready.set()
            while not self.done.wait(0.2):
                self.cpu.append((time.time_ns(), self._cpu()))

    def _cpu(self) -> dict[str, float]:
        out = {}
        for name, child in list(self.runner.children.items()):
            popen = child.popen
            if popen is None:
                continue
            try:
                fields = Path(f"/proc/{popen.pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            out[name] = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        return out


def index(rows) -> dict[tuple[str, int], list[int]]:
    """(key, stamp) -> the send times of the messages on that key with that stamp."""
    sent: dict[tuple[str, int], list[int]] = defaultdict(list)
    for key, data, t_sent, _ in rows:
        m = STAMP.match(data)
        if m is not None and t_sent is not None:
            sent[(key, int(m.group(1)))].append(t_sent)
    return sent


def hops(rows) -> dict:
    """Per tick, the critical path's rows (module docstring), in ms."""
    sent = index(rows)
    by_stamp: dict[int, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    for (key, stamp), times in sent.items():
        by_stamp[stamp][key] += times
    clocks = sorted(s for (k, s) in sent if k == "clock")
    out: dict[str, list[float]] = defaultdict(list)
    for prev, t in zip(clocks[WARMUP_TICKS:], clocks[WARMUP_TICKS + 1:-1]):
        p, now = by_stamp[prev], by_stamp[t]
        answers = [max(p["filter/belief"])] if p.get("filter/belief") else []
        answers += [max(p["sequencer/status"])] if p.get("sequencer/status") else []
        first = [min(v) for k, v in now.items() if k.startswith(SIM_FIRST)]
        if not answers or not first or "filter/belief" not in now or "clock" not in now:
            continue
        a, b, c = max(answers), min(first), min(now["clock"])
        last_in = max(max(now[k]) for k in FILTER_INPUTS if now.get(k))
        f = max(now["filter/belief"])
        q = max(now["sequencer/status"]) if now.get("sequencer/status") else f
        nxt = by_stamp.get(t + (t - prev))
        end = None
        if nxt is not None and nxt.get("clock"):
            end = max([f, q])
        out["sim: answer -> first message (goals, skills, physics, sensors)"].append((b - a) / 1e6)
        out["sim: publishing the tick"].append((c - b) / 1e6)
        out["recognisers: clock -> the filter's last input"].append(max(0, last_in - c) / 1e6)
        out["filter: last input -> belief"].append((f - max(last_in, c)) / 1e6)
        out["sequencer: belief -> last status"].append(max(0, q - f) / 1e6)
        if now.get("reasoner/decision"):
            d = max(now["reasoner/decision"])
            out["  (ticks with a decision) belief -> decision"].append((d - f) / 1e6)
            out["  (ticks with a decision) decision -> last status"].append((q - d) / 1e6)
        if end is not None:
            out["tick (answer of T-1 -> answer of T)"].append((end - a) / 1e6)
        if now.get("control/speech") and now.get("sim/truth/robot_pose"):
            out["  speech: robot pose -> n-best"].append((max(now["control/speech"]) - min(now["sim/truth/robot_pose"])) / 1e6)
        if now.get("control/activity") and now.get("sim/truth/robot_pose"):
            out["  activity: robot pose -> report"].append(
                (max(now["control/activity"]) - min(now["sim/truth/robot_pose"])) / 1e6)
    return out


def transit(rows) -> dict[str, list[float]]:
    """Per key (skills and viz grouped), the tap's receive - send, in ms."""
    out: dict[str, list[float]] = defaultdict(list)
    for key, _, t_sent, t_recv in rows:
        if t_sent is None or key.startswith("diagnostics/"):
            continue
        group = re.sub(r"^control/skill/[^/]+/", "control/skill/*/", key)
        group = "viz/*" if group.startswith("viz/") else "sim/truth/*" if group.startswith("sim/truth/") else group
        out[group].append((t_recv - t_sent) / 1e6)
    return out


def cpu_per_tick(tap: Tap, rows) -> tuple[dict[str, float], int, float]:
    """CPU ms per tick of each process over the run's steady part; the ticks and wall seconds it spans."""
    clocks = sorted((t_sent, int(STAMP.match(d).group(1))) for k, d, t_sent, _ in rows
                    if k == "clock" and t_sent is not None)
    if len(clocks) <= WARMUP_TICKS + 2 or len(tap.cpu) < 2:
        return {}, 0, 0.0
    t0, t1 = clocks[WARMUP_TICKS][0], clocks[-1][0]
    inside = [s for s in tap.cpu if t0 <= s[0] <= t1]
    if len(inside) < 2:
        return {}, 0, 0.0
    (w0, c0), (w1, c1) = inside[0], inside[-1]
    ticks = sum(1 for t, _ in clocks if w0 <= t <= w1)
    if ticks == 0:
        return {}, 0, 0.0
    return {n: 1e3 * (c1[n] - c0[n]) / ticks for n in c1 if n in c0}, ticks, (w1 - w0) / 1e9


def sim_phases(rows) -> dict[str, float]:
    """The simulator's busy_ns per phase, per tick (ms), from its last diagnostics."""
    last = None
    for key, data, _, _ in rows:
        if key == "diagnostics/sim":
            last = codec.decode(data, Diagnostics)
    if last is None or not getattr(last, "busy_ns", None):
        return {}
    ticks = last.published.get("clock", 0)
    return {k: v / 1e6 / ticks for k, v in sorted(last.busy_ns.items())} if ticks else {}


def stats(values) -> dict:
    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "mean": float(a.mean()), "p50": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max())}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", default="fpomdp")
    p.add_argument("--no-record", action="store_true", help="without the recorder and viz processes")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    values = {"scenario": "waiter", "controller": args.controller, "seed": args.seed, "rate": None,
              "minutes": args.minutes}
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"layers-tick-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)
    record = None if args.no_record else tmp / "run.mcap"
    runner = Launch(LaunchOptions(values=values, run=describe(values), record=record, minutes=args.minutes,
                                  log_dir=tmp / "logs"))
    tap = Tap(runner)
    tap.thread.start()
    load = os.getloadavg()
    try:
        summary = runner.run()
    finally:
        tap.done.set()
        tap.thread.join(5.0)
    rows = list(tap.rows)
    per_hop = {k: stats(v) for k, v in hops(rows).items() if v}
    per_key = {k: stats(v) for k, v in sorted(transit(rows).items()) if v}
    cpu, ticks, wall = cpu_per_tick(tap, rows)
    phases = sim_phases(rows)
    result = {"load_before": load, "load_after": os.getloadavg(), "real_time_factor": summary["real_time_factor"],
              "simulated_s": summary["simulated_s"], "wall_s": summary["wall_s"], "hops_ms": per_hop,
              "transit_ms": per_key, "cpu_ms_per_tick": cpu, "cpu_ticks": ticks, "cpu_wall_s": wall,
              "sim_phases_ms_per_tick": phases, "processes": list(summary["processes"])}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"load average before {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, after "
          f"{result['load_after'][0]:.2f}; {os.cpu_count()} cores (shared)")
    print(f"{summary['simulated_s']:.1f} simulated s in {summary['wall_s']:.1f} s wall: "
          f"x{summary['real_time_factor']:.1f} real time ({summary['ended']})")
    tick = per_hop.get("tick (answer of T-1 -> answer of T)", {}).get("mean", float("nan"))
    print("\nper hop, ms per tick (send times seen by the tap; each row: the hop into a process and its work)")
    print(f"  {'':58s} {'mean':>6s} {'p50':>6s} {'p95':>6s} {'max':>7s} {'share':>6s}")
    for name, s in per_hop.items():
        share = f"{100 * s['mean'] / tick:5.1f}%" if not name.startswith(("  ", "tick")) else ""
        print(f"  {name:58s} {s['mean']:6.2f} {s['p50']:6.2f} {s['p95']:6.2f} {s['max']:7.2f} {share:>6s}")
    print("\ntransit of one hop (publisher -> router -> the tap), ms")
    for name, s in per_key.items():
        print(f"  {name:34s} n {s['n']:6d}  mean {s['mean']:6.3f}  p50 {s['p50']:6.3f}  p95 {s['p95']:6.3f}")
    if cpu:
        print(f"\nCPU per tick, ms (all threads; {ticks} ticks over {wall:.1f} s wall)")
        for name, ms in sorted(cpu.items(), key=lambda kv: -kv[1]):
            print(f"  {name:10s} {ms:6.3f}")
        print(f"  {'total':10s} {sum(cpu.values()):6.3f}   (the tick itself: {tick:.3f} ms of wall time)")
    if phases:
        print("\ninside the simulator's step, ms per tick (wall)")
        for name, ms in phases.items():
            print(f"  {name:24s} {ms:6.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
