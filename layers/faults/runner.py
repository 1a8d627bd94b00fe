"""``layers launch --faults PLAN``: a fault plan carried out on the launched processes.

:class:`FaultRunner` is driven by launch's supervision loop:

- :meth:`FaultRunner.arm`, once every process but the simulator is up: every link fault of the
  plan is published on ``faults/inject/{id}`` (latched, so the simulator, started next, and any
  process that restarts receive them too). Their windows are simulated time, so they fire at
  the stamps the plan says whatever the wall-clock speed;
- :meth:`FaultRunner.poll`, every supervision step: the process faults whose time has come on
  the clock (``kill``: SIGKILL to the process group; ``pause``: SIGSTOP) and the restarts and
  resumes that are due. Each is published on ``faults/process/{name}`` (``active=True`` when it
  happens, ``active=False`` when the process is back, with ``down_from_ns`` and ``down_to_ns``),
  so the recording has it next to its effects. A restarted recorder writes a new file,
  ``{stem}-restart{n}{suffix}`` (the killed one is left as it was, to be recovered);
- :meth:`FaultRunner.finish`, before the processes are stopped: every link fault is lifted
  (``active=False``), so that every process reports what it did on
  ``faults/effect/{process}/{fault id}``.

Timing of process faults is launch's view of the clock (a few ticks behind the simulator at
high rates), so they are not reproducible to the tick as link faults are.
"""

from __future__ import annotations

import logging
import signal
import time
from dataclasses import dataclass
from typing import Callable, Mapping

from layers.faults.plan import Fault, Plan, Timeline
from layers.runtime.children import Child, next_recording
from layers.transport.fault_injector import inject_key
from layers.transport.messages import FaultEvent

log = logging.getLogger(__name__)

PROCESS = "faults/process"


@dataclass
class _Down:
    fault: Fault
    since_ns: int
    until_ns: int | None      # simulated time of the restart or resume (None: wall time)
    until_wall: float | None


class FaultRunner:
    """Carries out ``plan`` on ``children`` (launch's :class:`~layers.runtime.children.Child` by name)."""

    def __init__(self, plan: Plan, bus, children: Mapping[str, Child], names: set[str], primary: str,
                 report: Callable[[str], None] = lambda text: None) -> None:
        self.plan = plan
        self.bus = bus
        self.children = children
        self.primary = primary
        self.report = report
        self.timeline = Timeline(plan)
        self.down: dict[str, _Down] = {}
        self.log: list[dict] = []
        """What was done: one dict per fault taken and per restart or resume."""
        unknown = sorted({f.target for f in plan.process_faults if f.target not in names})
        if unknown:
            raise ValueError(f"{plan.source or 'fault plan'}: no launched process {unknown} "
                             f"(processes: {', '.join(sorted(names))})")

    def arm(self) -> None:
        for lf in self.plan.link_faults:
            self.bus.publish(inject_key(lf.fault_id), lf.event(0))
        if self.plan.faults:
            self.report(f"  fault plan {self.plan.source}: {len(self.plan.faults)} faults")

    def is_down(self, name: str) -> bool:
        """True while ``name`` is down by the plan (launch must not restart or mourn it)."""
        return name in self.down

    def poll(self, sim_ns: int | None) -> None:
        now = sim_ns or 0
        for f in self.timeline.due(now) if sim_ns is not None else ():
            if f.target in self.down:
                log.info("fault %s skipped: %s is already down", f.fault_id, f.target)
                continue
            self._take(f, now)
        for name, d in list(self.down.items()):
            due = (d.until_ns is not None and now >= d.until_ns) or \
                  (d.until_wall is not None and time.monotonic() >= d.until_wall)
            if due:
                self._back(name, d, now)

    def _take(self, f: Fault, now: int) -> None:
        child = self.children[f.target]
        popen = child.popen
        if not child.running or popen is None:
            return
        pid = popen.pid
        wall = f.target == self.primary   # the clock stops with the simulator: count in wall seconds
        length = f.down_ns if f.kind == "kill" else (f.for_ns or 0)
        until_ns = None if wall else now + length
        until_wall = time.monotonic() + length / 1e9 if wall else None
        self._event(f, now, True, pid=pid)
        if f.kind == "kill":
            child.signal_group(signal.SIGKILL)
            popen.wait()
            child.exit_codes.append(popen.returncode)
            child.popen = None
        else:
            child.signal_group(signal.SIGSTOP)
        self.down[f.target] = _Down(f, now, until_ns, until_wall)
        self.log.append({"id": f.fault_id, "kind": f.kind, "process": f.target, "at_s": now / 1e9, "pid": pid})
        self.report(f"  fault {f.fault_id}: {f.kind} {f.target} (pid {pid}) at {now / 1e9:.1f} s simulated")

    def _back(self, name: str, d: _Down, now: int) -> None:
        child = self.children[name]
        del self.down[name]
        if d.fault.kind == "kill":
            if name == "recorder":
                next_recording(child)
            child.restarts += 1
            child.start()
            what = "restarted"
        else:
            child.signal_group(signal.SIGCONT)
            what = "resumed"
        self._event(d.fault, now, False, down_from_ns=d.since_ns, down_to_ns=now)
        self.log.append({"id": d.fault.fault_id, "kind": what, "process": name, "at_s": now / 1e9})
        self.report(f"  fault {d.fault.fault_id}: {name} {what} at {now / 1e9:.1f} s simulated")

    def _event(self, f: Fault, now: int, active: bool, **params) -> None:
        params = {"id": f.fault_id, **params}
        if f.kind == "kill":
            params["down_ns"] = f.down_ns
        try:
            self.bus.publish(f"{PROCESS}/{f.target}", FaultEvent(stamp_ns=now, kind=f.kind, target=f.target,
                                                                 params=params, active=active))
        except RuntimeError as e:  # the bus is closing
            log.debug("fault event not published: %s", e)

    def finish(self, sim_ns: int | None) -> None:
        """Resume what is paused, and lift every link fault (so the processes report their effects)."""
        for name, d in list(self.down.items()):
            if d.fault.kind == "pause":
                self._back(name, d, sim_ns or 0)
        for lf in self.plan.link_faults:
            self.bus.publish(inject_key(lf.fault_id), lf.event(sim_ns or 0, active=False))

