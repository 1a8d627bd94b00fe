"""``layers launch``: the router and every process as separate OS processes, supervised.

Order of start: the router on a free loopback port; then, together, the recorder (if recording)
and every process but the primary one (the simulator); once each has declared its liveliness
token ``{ns}/alive/{process}`` (its factory has loaded the scenario and solved or loaded its
policy by then, and a :class:`~layers.transport.node.Node` has declared its subscriptions), the
simulator, so that its first tick finds its consumers subscribed. Each child runs
``python -P -m layers.cli run NAME ... --connect tcp/127.0.0.1:PORT`` (``-P``: the working
directory cannot shadow our modules) in its own session and
process group, with stdout and stderr in ``{log_dir}/{name}.log``.

While running, launch's own client session follows ``{ns}/clock`` (simulated time),
``{ns}/reasoner/decision``, ``{ns}/sequencer/executed`` and ``{ns}/diagnostics/*`` and reports
progress once a second. It ends when the primary process (the simulator, else the first of
``nodes``) exits by itself, when the simulated time reaches ``minutes``, on SIGINT/SIGTERM, or
after ``timeout_s`` of wall time; it then stops the processes (SIGTERM to the group, SIGKILL after
:data:`STOP_TIMEOUT_S`): the others first, then the recorder, then the router. A process that dies
is restarted (at most :data:`MAX_RESTARTS` times) with ``restart``. Whatever happens, every
process group it started is killed before :meth:`Launch.run` returns.
"""

from __future__ import annotations

import collections
import logging
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from layers.controllers import DEFAULT, controller
from layers.runtime import processes
from layers.runtime.children import STOP_TIMEOUT_S, Child, next_recording, stop_children
from layers.transport.messages import Clock, Decision, Diagnostics, Executed
from layers.transport.access import link_protocol
from layers.transport.zenoh_bus import ZenohBus, free_port, wait_port

if TYPE_CHECKING:  # the fault runner is imported only when a launch has a plan
    from layers.faults.plan import Plan
    from layers.faults.runner import FaultRunner

log = logging.getLogger(__name__)

DEFAULT_NODES = ("filter", "reasoner", "sequencer", "speech", "activity", "viz", "sim")
"""Processes launched when ``nodes`` is not given, in start order (the simulator last); ``viz``
(the run in Foxglove's schemas) only when recording."""

STARTUP_TIMEOUT_S = 120.0
MAX_RESTARTS = 5


class LaunchError(RuntimeError):
    """The system could not be started; names the process and the end of its log."""


@dataclass
class LaunchOptions:
    """What to launch. ``values`` are the run flags (:mod:`layers.runtime.vocabulary`, name ->
    parsed value): each process gets those it takes (:func:`layers.runtime.processes.run_argv`)."""

    nodes: tuple[str, ...] | None = None
    values: dict[str, object] = field(default_factory=dict)
    run: dict[str, str] = field(default_factory=dict)
    """What the recording's metadata says of the run (scenario, controller, seed ...)."""
    record: Path | None = None
    restart: bool = False
    minutes: float | None = None
    namespace: str = "robot"
    log_dir: Path | None = None
    timeout_s: float | None = None
    verbose: bool = False
    progress: Callable[[str], None] | None = None
    plan: Plan | None = None
    """A :class:`layers.faults.plan.Plan` to carry out (``--faults PLAN``), or None."""
    zenoh_config: Path | None = None
    """``--zenoh-config``, given to the router, every process and launch's own session; the
    endpoint's protocol is the file's (``tls`` for kb/zenoh/secure.json5)."""


class _Observer:
    """Launch's view of the system, from its own client session (callbacks on Zenoh's threads)."""

    def __init__(self) -> None:
        self.sim_ns: int | None = None
        self.sim_first_ns: int | None = None
        self.decisions = 0
        self.programs: collections.Counter[tuple[str, str]] = collections.Counter()
        self.diagnostics: dict[str, Diagnostics] = {}
        self.alive: set[str] = set()
        self.alive_event = threading.Condition()

    def attach(self, bus: ZenohBus) -> None:
        bus.subscribe("clock", Clock, self._clock)
        bus.subscribe("reasoner/decision", Decision, self._decision)
        bus.subscribe("sequencer/executed", Executed, self._executed)
        bus.subscribe("diagnostics/*", Diagnostics, self._diagnostics)
        bus.watch_alive(self._alive)

    def _clock(self, msg: Clock) -> None:
        self.sim_ns = max(self.sim_ns or 0, msg.stamp_ns)
        if self.sim_first_ns is None:
            self.sim_first_ns = msg.stamp_ns

    def _decision(self, msg: Decision) -> None:
        self.decisions += 1

    def _executed(self, msg: Executed) -> None:
        self.programs[(msg.action, msg.outcome)] += 1

    def _diagnostics(self, msg: Diagnostics) -> None:
        self.diagnostics[msg.process] = msg

    def _alive(self, name: str, alive: bool) -> None:
        with self.alive_event:
            (self.alive.add if alive else self.alive.discard)(name)
            self.alive_event.notify_all()

    def wait_alive(self, name: str, timeout_s: float, child: Child, stop: threading.Event) -> bool:
        deadline = time.monotonic() + timeout_s
        with self.alive_event:
            while name not in self.alive:
                if not child.running or time.monotonic() > deadline or stop.is_set():
                    return False
                self.alive_event.wait(0.1)
        return True

    @property
    def sim_s(self) -> float:
        return 0.0 if self.sim_ns is None else self.sim_ns / 1e9


class Launch:
    """One launch: :meth:`run` starts, supervises and stops everything, and returns the summary."""

    def __init__(self, options: LaunchOptions) -> None:
        self.options = options
        self.skipped: dict[str, str] = {}
        self.nodes = self._select_nodes()
        self.primary = "sim" if "sim" in self.nodes else self.nodes[0]
        self.log_dir = options.log_dir or Path(tempfile.mkdtemp(prefix="layers-launch-"))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.endpoint = f"{link_protocol(options.zenoh_config)}/127.0.0.1:{self.port}"
        self._config = ["--zenoh-config", str(options.zenoh_config)] if options.zenoh_config else []
        self.children: dict[str, Child] = {}
        self.observer = _Observer()
        self.stop = threading.Event()
        self.reason = ""
        self.events: list[str] = []
        self.wall_s = 0.0
        self.faults: FaultRunner | None = None  # with a plan

    def _select_nodes(self) -> tuple[str, ...]:
        if self.options.nodes:
            for name in self.options.nodes:
                processes.factory(name)  # NodeUnavailable with a clear message
            nodes = list(self.options.nodes)
        else:
            nodes = []
            run_by = controller(str(self.options.values.get("controller") or DEFAULT))
            for name in DEFAULT_NODES:
                if name == "reasoner" and not run_by.reasoner:
                    self.skipped[name] = f"the {run_by.name} controller decides without a reasoner"
                    continue
                if name == "viz" and self.options.record is None:
                    continue
                try:
                    processes.factory(name)
                except processes.NodeUnavailable as e:
                    if name == "sim":
                        raise
                    self.skipped[name] = str(e)
                else:
                    nodes.append(name)
        return tuple(n for n in nodes if n != "recorder")

    def _argv(self, name: str) -> list[str]:
        # -P: the working directory is not put on sys.path, so a user's sim.py cannot stand in for ours
        base = [sys.executable, "-P", "-m", "layers.cli"] + (["-v"] if self.options.verbose else [])
        if name == "router":
            return base + ["router", "--listen", self.endpoint] + self._config
        argv = base + ["run", name] + processes.run_argv(name, self.options.values)
        if name == "recorder":
            argv += ["--out", str(self.options.record)]
        if name == "recorder":  # the run's description, for replay --check and info
            for key, value in self.options.run.items():
                argv += ["--meta", f"{key}={value}"]
        return argv + ["--connect", self.endpoint, "--namespace", self.options.namespace] + self._config

    def _start(self, name: str, wait: bool = True) -> None:
        child = self.children.get(name) or Child(name, self._argv(name), self.log_dir / f"{name}.log")
        self.children[name] = child
        child.start()
        if wait:
            self._wait_up(name)

    def _wait_up(self, name: str) -> None:
        child = self.children[name]
        if name == "router":
            ok = wait_port(self.port, STARTUP_TIMEOUT_S, lambda: child.running and not self.stop.is_set())
        else:
            ok = self.observer.wait_alive(name, STARTUP_TIMEOUT_S, child, self.stop)
        if self.stop.is_set():
            raise LaunchError(f"interrupted while starting '{name}'")
        if not ok:
            code = child.poll()
            what = f"exited with status {code}" if code is not None else "did not come up in time"
            raise LaunchError(f"process '{name}' {what}; end of {child.log_path}:\n{child.tail()}")

    def _report(self, text: str) -> None:
        if self.options.progress is not None:
            self.options.progress(text)

    def _progress_line(self, t0: float) -> str:
        o = self.observer
        wall = time.monotonic() - t0
        alive = sum(1 for c in self.children.values() if c.running)
        goal = f" / {self.options.minutes * 60:.0f}" if self.options.minutes else ""
        factor = f"x{o.sim_s / wall:.1f}" if wall > 0 and o.sim_ns else "x-"
        missed = sum(missed_ticks(o.diagnostics).values())
        return (f"  sim {o.sim_s:7.1f}{goal} s  {factor:>7}  decisions {o.decisions:4d}  "
                f"programs {sum(o.programs.values()):4d}  processes {alive}/{len(self.children)}"
                + (f"  missed ticks {missed} (not keeping up)" if missed else ""))

    def _supervise(self, t0: float) -> None:
        next_report = time.monotonic() + 1.0
        goal_ns = None if self.options.minutes is None else int(self.options.minutes * 60e9)
        while not self.stop.wait(0.1):
            if self.faults is not None:
                self.faults.poll(self.observer.sim_ns)
            for name, child in list(self.children.items()):
                code = child.poll()
                if code is None or child.popen is None:
                    continue
                if name == self.primary:
                    self.reason = f"{name} finished (status {code})"
                    return
                child.exit_codes.append(code)
                child.popen = None
                event = f"{name} exited with status {code} at {self.observer.sim_s:.1f} s simulated"
                if self.options.restart and child.restarts < MAX_RESTARTS and name != "router":
                    if name == "recorder":
                        next_recording(child)
                    child.restarts += 1
                    self.events.append(event + "; restarted")
                    self._report(f"  {event}; restarting (see {child.log_path})")
                    child.start()
                else:
                    self.events.append(event)
                    self._report(f"  {event} (see {child.log_path})")
                    if name == "router":
                        self.reason = "the router died"
                        return
            if goal_ns is not None and self.observer.sim_ns is not None and self.observer.sim_ns >= goal_ns:
                self.reason = f"simulated time reached {self.options.minutes:g} min"
                primary = self.children.get(self.primary)
                if primary is not None and primary.popen is not None:
                    try:  # the simulator ends by itself at --minutes: let it
                        primary.popen.wait(STOP_TIMEOUT_S)
                    except subprocess.TimeoutExpired:
                        pass
                return
            if self.options.timeout_s is not None and time.monotonic() - t0 > self.options.timeout_s:
                self.reason = f"wall-time limit of {self.options.timeout_s:g} s"
                return
            if time.monotonic() >= next_report:
                self._report(self._progress_line(t0))
                next_report = time.monotonic() + 1.0
        self.reason = self.reason or "interrupted"

    def _stop_all(self) -> None:
        if self.faults is not None:   # lifted: every process reports what the faults did
            self.faults.finish(self.observer.sim_ns)
            time.sleep(0.5)
        others = [c for n, c in self.children.items() if n not in ("recorder", "router")]
        stop_children(others)
        stop_children([c for n, c in self.children.items() if n == "recorder"])
        time.sleep(0.2)  # let the last diagnostics arrive

    def run(self) -> dict:
        """Start everything, supervise until the end, stop everything; the summary (a dict)."""
        bus = None
        t0 = time.monotonic()
        try:
            self._start("router")
            bus = ZenohBus("launch", namespace=self.options.namespace, mode="client", connect=[self.endpoint],
                           config_file=self.options.zenoh_config)
            self.observer.attach(bus)
            first = (["recorder"] if self.options.record is not None else []) + \
                [n for n in self.nodes if n != self.primary]
            for name in first:  # in parallel: each loads its scenario (and policy) on its own
                self._start(name, wait=False)
            for name in first:
                self._wait_up(name)
            if self.options.plan is not None:
                from layers.faults.runner import FaultRunner

                self.faults = FaultRunner(self.options.plan, bus, self.children, set(first) | {self.primary},
                                          self.primary, self._report)
                self.faults.arm()
            self._start(self.primary)
            self._report(f"  all {len(self.children)} processes up after {time.monotonic() - t0:.1f} s; "
                         f"logs in {self.log_dir}")
            t0 = time.monotonic()
            self._supervise(t0)
            self.wall_s = time.monotonic() - t0
            self._stop_all()
        finally:
            if not self.wall_s:
                self.wall_s = time.monotonic() - t0
            try:
                stop_children([c for c in self.children.values() if c.name != "router"])
            finally:
                try:
                    if bus is not None:
                        bus.close()
                finally:
                    stop_children(list(self.children.values()))
        return self.summary()

    def summary(self) -> dict:
        o = self.observer
        events = self.events + watchdog_events(o.diagnostics)
        sim_s = o.sim_s  # simulated time reached (the simulator starts at 0)
        span_s = o.sim_s - (o.sim_first_ns or 0) / 1e9 if o.sim_ns is not None else 0.0
        programs: dict[str, dict[str, int]] = {}
        for (action, outcome), n in sorted(o.programs.items()):
            programs.setdefault(action, {})[outcome] = n
        per_process = {}
        for name, child in self.children.items():
            codes = child.exit_codes + ([child.popen.returncode] if child.popen is not None else [])
            d = o.diagnostics.get(name)
            per_process[name] = {
                "pid": child.popen.pid if child.popen is not None else None,
                "exit": codes[-1] if codes else None, "restarts": child.restarts, "log": str(child.log_path),
                "received": _count(d.received) if d else None,
                "published": _count(d.published) if d else None,
                "rejected": sum(d.rejected.values()) if d else None,
                "rejected_reasons": dict(d.rejected) if d else {},
            }
        return {
            "nodes": list(self.nodes), "skipped": self.skipped, "ended": self.reason,
            "simulated_s": sim_s, "simulated_min": round(sim_s / 60, 4), "wall_s": round(self.wall_s, 3),
            "real_time_factor": round(span_s / self.wall_s, 3) if self.wall_s > 0 else None,
            "decisions": o.decisions, "programs": programs, "programs_total": sum(o.programs.values()),
            "processes": per_process, "events": events, "missed_ticks": missed_ticks(o.diagnostics),
            "faults": self.faults.log if self.faults is not None else [],
            "recording": str(self.options.record) if self.options.record else None,
            "log_dir": str(self.log_dir), "endpoint": self.endpoint,
        }


WATCHDOG_REASONS = ("wait timeout", "watchdog")
"""Rejection reasons that say a wall-clock watchdog fired: the simulator went on without a
consumer's answer to a tick (``sim.node``), the sequencer without the reasoner's decision
(``layers.sequencer.node``). In lockstep that is a process alive but hung, so a fault of the run."""


def watchdog_events(diagnostics: dict[str, Diagnostics]) -> list[str]:
    """One event per watchdog reason (:data:`WATCHDOG_REASONS`) in each process's last diagnostics."""
    return [f"{name}: {label} ({n}x): a watchdog fired; the run did not wait for a hung process"
            for name, d in sorted(diagnostics.items()) for label, n in sorted(d.rejected.items())
            if any(r in label for r in WATCHDOG_REASONS)]


def missed_ticks(diagnostics: dict[str, Diagnostics]) -> dict[str, int]:
    """Free running (``--rate 1``): the ticks each consumer missed, from the simulator's diagnostics
    (``{key}: missed a tick``, keyed by the consumer's output key)."""
    d = diagnostics.get("sim")
    return {label.split(": ")[0]: n for label, n in sorted(d.rejected.items()) if label.endswith(": missed a tick")} \
        if d is not None else {}


def _count(per_key: dict[str, int]) -> int:
    """Messages counted per key, leaving out the diagnostics themselves."""
    return sum(n for key, n in per_key.items() if not key.startswith("diagnostics/"))


def format_summary(s: dict) -> str:
    """The summary for a person."""
    rtf = f"x{s['real_time_factor']:.1f}" if s["real_time_factor"] else "-"
    lines = [f"{s['simulated_min']:.2f} simulated minutes in {s['wall_s']:.1f} s wall ({rtf} real time); "
             f"ended: {s['ended']}",
             f"decisions: {s['decisions']}   programs run: {s['programs_total']}"]
    for action, outcomes in s["programs"].items():
        lines.append(f"  {action:24s} " + "  ".join(f"{k} {v}" for k, v in outcomes.items()))
    lines.append("processes:")
    for name, p in s["processes"].items():
        counts = ("no diagnostics" if p["received"] is None else
                  f"received {p['received']:7d}  published {p['published']:7d}  rejected {p['rejected']:5d}")
        restarts = f"  restarts {p['restarts']}" if p["restarts"] else ""
        lines.append(f"  {name:10s} exit {str(p['exit']):>4s}  {counts}{restarts}")
        for reason, n in sorted(p["rejected_reasons"].items()):
            lines.append(f"      rejected {n}: {reason}")
    for name, why in s["skipped"].items():
        lines.append(f"  {name:10s} skipped: {why}")
    for event in s["events"]:
        lines.append(f"  event: {event}")
    for key, n in s.get("missed_ticks", {}).items():
        lines.append(f"  warning: {n} ticks had no {key} when the next was due (free running: it did not keep up)")
    if s["recording"]:
        count = f" ({s['recording_messages']} messages)" if "recording_messages" in s else ""
        lines.append(f"recording: {s['recording']}{count}")
    lines.append(f"logs: {s['log_dir']}")
    return "\n".join(lines)
