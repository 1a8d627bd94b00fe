"""Cost of one Flexible Program tick for the waiter's programs (printed, not asserted).

    python benchmarks/sequencer.py [--repeat N]

Cases (median and 99th percentile of wall time per call, in microseconds):

- ``load``: kb/waiter/programs.toml read and checked;
- ``tick, nothing new``: fetch_cup while its drive runs, a tick without skill events (the usual
  20 Hz tick);
- ``tick, skill done``: fetch_cup's drive succeeds, the retry/pick/timeout subtree expands and
  the grasp goal is sent;
- ``tick, fsm transition``: the state machine's fsm_watch ends, a tail expansion into fsm_offer
  starts the parallel speak + monitor;
- ``halt``: halting talk's two running skills.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from layers.sequencer.loader import load
from layers.sequencer.execution import Execution
from layers.sequencer.tick import Context, SkillEvent

PROGRAMS = Path(__file__).resolve().parents[1] / "kb" / "waiter" / "programs.toml"
MS = 1_000_000
NOBODY = Context(features={"activity": {"none": 0.9, "stand": 0.1}, "dialogue": {"absent": 1.0}})
PERSON = Context(features={"activity": {"none": 0.1, "stand": 0.9}, "dialogue": {"absent": 1.0}})


def measure(setup, call, repeat: int) -> list[float]:
    """Microseconds per ``call(state)``, each on a fresh ``setup()``."""
    out = []
    for _ in range(repeat):
        state = setup()
        t0 = time.perf_counter_ns()
        call(state)
        out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def started(programs, name: str, ctx: Context = Context(), args=None):
    ex = Execution(programs, name, args)
    tick = ex.tick(0, ctx)
    return ex, {c.path: c.goal_id for c in tick.commands}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=2000)
    args = ap.parse_args()
    programs = load(PROGRAMS)
    n = args.repeat

    def fsm_watching():
        ex, goals = started(programs, "fsm", NOBODY)
        t = ex.tick(MS, Context(NOBODY.belief, NOBODY.features, (SkillEvent(next(iter(goals.values())), "succeeded"),)))
        watch = next(c.goal_id for c in t.commands)
        return ex, Context(PERSON.belief, PERSON.features, (SkillEvent(watch, "succeeded"),))

    def fetch_driving():
        ex, goals = started(programs, "fetch_cup")
        return ex, Context(events=(SkillEvent(next(iter(goals.values())), "succeeded"),))

    quiet, _ = started(programs, "fetch_cup")
    clock = iter(range(MS, 10**18, 50 * MS))
    cases = {
        "load programs.toml": measure(lambda: None, lambda _: load(PROGRAMS), max(n // 20, 20)),
        "tick, nothing new": measure(lambda: None, lambda _: quiet.tick(next(clock), NOBODY), n),
        "tick, skill done": measure(fetch_driving, lambda s: s[0].tick(2 * MS, s[1]), n),
        "tick, fsm transition": measure(fsm_watching, lambda s: s[0].tick(2 * MS, s[1]), n),
        "halt (2 skills)": measure(lambda: started(programs, "talk", args={"utterance": "ask", "text": "hi"})[0],
                                   lambda ex: ex.halt(MS, "preempted"), n),
    }
    print(f"{'case':24} {'calls':>6} {'median us':>10} {'p99 us':>10}")
    for name, times in cases.items():
        times.sort()
        p99 = times[min(len(times) - 1, int(0.99 * len(times)))]
        print(f"{name:24} {len(times):>6} {statistics.median(times):>10.1f} {p99:>10.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
