"""``layers inject KEYEXPR ...``: faults on a running system's keys, live.

It opens a client session, reads the simulated time from the latched ``clock``, publishes one
injection event per fault flag on ``faults/inject/{id}`` (applied by every process to what it
publishes on the keys matching ``KEYEXPR``, :mod:`layers.transport.fault_injector`), waits until
the clock has passed the end of ``--for`` (or Ctrl-C), lifts the faults and prints what each
process reports it did. Durations are simulated time; without a clock (no simulator) the window
is open and ``--for`` is counted in wall seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time

EPILOG = """examples:
  layers inject control/speech --drop 0.3 --for 10s --connect tcp/127.0.0.1:7447
  layers inject 'control/**' --delay 200ms --jitter 50ms --for 30s
  layers inject filter/belief --blackout 5s
  layers inject control/localization --freeze --for 10s
  layers inject control/speech --corrupt 0.05 --duplicate 0.1 --reorder --for 1min
  layers inject speech --clock-offset -300ms --for 10s        (a process's stamps shifted)
"""


def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a probability") from None
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"{text}: expected a probability in [0, 1]")
    return p


def _duration(negative: bool = False):
    from layers.faults.plan import parse_duration

    def parse(text: str) -> int:
        try:
            return parse_duration(text, "duration", negative)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    return parse


def add_commands(sub: argparse._SubParsersAction) -> None:
    from layers.transport import zenoh_bus

    p = sub.add_parser("inject", help="inject faults on a key expression of a running system",
                       description=__doc__.split("\n\n")[1].replace("\n", " "), epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", metavar="KEYEXPR", help="relative key expression (clock_offset: a process name)")
    g = p.add_argument_group("faults (several may be given)")
    g.add_argument("--drop", type=_probability, metavar="P", help="lose each payload with probability P")
    g.add_argument("--delay", type=_duration(), metavar="D", help="hold each payload D (simulated time)")
    g.add_argument("--jitter", type=_duration(), default=0, metavar="J", help="with --delay: plus a uniform ±J")
    g.add_argument("--duplicate", type=_probability, metavar="P", help="send each payload twice with probability P")
    g.add_argument("--reorder", type=_probability, nargs="?", const=0.5, metavar="P",
                   help="hold each payload with probability P (default 0.5) and send it after the next")
    g.add_argument("--corrupt", type=_probability, metavar="P",
                   help="replace each payload with probability P by a malformed one (truncated JSON, wrong "
                        "types, NaN, unnormalised probabilities, huge payloads, not JSON)")
    g.add_argument("--blackout", type=_duration(), metavar="D", help="lose every payload for D")
    g.add_argument("--freeze", action="store_true", help="repeat the first value (with fresh stamps)")
    g.add_argument("--clock-offset", type=_duration(negative=True), metavar="D",
                   help="shift every stamp the process KEYEXPR publishes by D")
    p.add_argument("--for", dest="for_ns", type=_duration(), metavar="D",
                   help="how long, in simulated time (default: until Ctrl-C; --blackout: its D)")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="seed of the faults' draws (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object: the faults and their effects")
    zenoh_bus.add_arguments(p)
    p.set_defaults(func=cmd_inject)


def faults_from_args(args: argparse.Namespace, start_ns: int, end_ns: int | None) -> list:
    """The link faults the flags ask for, each with its own id."""
    from layers.transport.link_faults import LinkFault

    out = []
    tag = f"inject{os.getpid()}"
    for kind in ("drop", "duplicate", "reorder", "corrupt"):
        p = getattr(args, kind)
        if p is not None:
            out.append(LinkFault(f"{tag}-{kind}", kind, args.target, start_ns, end_ns, p=p, seed=args.seed))
    if args.delay is not None:
        out.append(LinkFault(f"{tag}-delay", "delay", args.target, start_ns, end_ns, delay_ns=args.delay,
                             jitter_ns=args.jitter, seed=args.seed))
    elif args.jitter:
        raise ValueError("--jitter goes with --delay")
    if args.blackout is not None:
        out.append(LinkFault(f"{tag}-blackout", "blackout", args.target, start_ns, start_ns + args.blackout))
    if args.freeze:
        out.append(LinkFault(f"{tag}-freeze", "freeze", args.target, start_ns, end_ns))
    if args.clock_offset is not None:
        out.append(LinkFault(f"{tag}-clock_offset", "clock_offset", args.target, start_ns, end_ns,
                             offset_ns=args.clock_offset))
    if not out:
        raise ValueError("no fault given: add --drop, --delay, --duplicate, --reorder, --corrupt, --blackout, "
                         "--freeze or --clock-offset")
    return out


def cmd_inject(args: argparse.Namespace) -> int:
    from layers.runtime import process
    from layers.transport import zenoh_bus
    from layers.transport.fault_injector import EFFECTS, inject_key
    from layers.transport.messages import Clock, FaultEvent

    if args.for_ns is None and args.blackout is not None:
        args.for_ns = args.blackout
    stop = threading.Event()
    clock: list[int] = []
    effects: list[FaultEvent] = []
    try:
        bus = zenoh_bus.open_bus(args, "inject")
    except (zenoh_bus.SessionError, zenoh_bus.ConfigError) as e:
        raise ValueError(str(e)) from None
    with process.Signals(stop), bus:
        bus.subscribe("clock", Clock, lambda m: clock.append(m.stamp_ns))   # the latched value, then live
        bus.subscribe(EFFECTS, FaultEvent, effects.append)
        now = max(clock) if clock else None
        start = now or 0
        end = None if args.for_ns is None or now is None else start + args.for_ns
        faults = faults_from_args(args, start, end)
        for f in faults:
            bus.publish(inject_key(f.fault_id), f.event(start))
        if not args.json:
            span = "until Ctrl-C" if args.for_ns is None else f"for {args.for_ns / 1e9:g} s"
            at = f"at {start / 1e9:.2f} s simulated" if now is not None else "(no clock: wall time)"
            print(f"injecting {', '.join(f.kind for f in faults)} on '{args.target}' {at} {span}", file=sys.stderr)
        t0 = time.monotonic()
        while not stop.wait(0.05):
            if args.for_ns is None:
                continue
            if end is not None and clock and max(clock) >= end:
                break
            if end is None and time.monotonic() - t0 >= args.for_ns / 1e9:
                break
        lifted_at = max(clock) if clock else start
        n_before = len(effects)
        for f in faults:
            bus.publish(inject_key(f.fault_id), f.event(lifted_at, active=False))
        zenoh_bus.wait_for(lambda: len(effects) > n_before, 1.0)
        time.sleep(0.3)   # the other processes' reports
    ids = {f.fault_id for f in faults}
    final = [ev for ev in effects if not ev.active and ev.params.get("id") in ids]
    summary = {"target": args.target, "start_ns": start, "end_ns": lifted_at,
               "faults": [dict(kind=f.kind, **f.params()) for f in faults],
               "effects": [dict(kind=ev.kind, **ev.params) for ev in final]}
    if args.json:
        print(json.dumps(summary))
    else:
        for ev in final:
            print(f"  {ev.params.get('process')}: {ev.kind} touched {ev.params.get('affected')} payloads "
                  f"({ev.params.get('keys') or 'none'})")
        if not final:
            print("  no process published on the target while the faults were active")
    return 0
