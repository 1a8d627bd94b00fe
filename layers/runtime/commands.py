"""Subcommands of ``layers`` that start processes: run, router, launch, demo, record, replay, info."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path
from typing import cast


log = logging.getLogger(__name__)

RAW = argparse.RawDescriptionHelpFormatter

EPILOG_RUN = """examples:
  layers run router                                      (what zenohd would be, on tcp/127.0.0.1:7447)
  layers run filter --scenario waiter --connect tcp/127.0.0.1:7447
  layers run recorder --out run.mcap --exclude 'diagnostics/*'
  layers run sim --help                                  (the flags of one process)
"""
EPILOG_ROUTER = """example:
  layers router --listen tcp/127.0.0.1:7447
"""
EPILOG_LAUNCH = """examples:
  layers launch waiter --controller fpomdp --minutes 3 --rate max --record run.mcap
  layers launch waiter --nodes filter,reasoner,sequencer,sim --restart --json
  layers launch waiter --speech-backend sphinx --minutes 1 --rate max --record run.mcap
  layers launch waiter --minutes 2 --rate 10 --faults plan.toml --record run.mcap
  layers secure /tmp/sec && layers launch waiter --minutes 1 --rate max --zenoh-config /tmp/sec/secure.json5
"""
EPILOG_DEMO = """example:
  layers demo --minutes 3 --rate max     (records to recordings/demo-YYYYmmdd-HHMMSS.mcap)
"""
EPILOG_RECORD = """examples:
  layers record run.mcap --connect tcp/127.0.0.1:7447
  layers record run.mcap --exclude 'diagnostics/*' --split-size 100
  layers record -o run.mcap -b 100000000 -d 60      (ros2 bag record's spelling: split at 100 MB or 60 s)
  layers record run.mcap --meta scenario=waiter --meta controller=pomdp   (then replay --check needs no flags)
  layers record --control split      (a recorder that runs: start a new file; also status, pause, resume)
"""
EPILOG_REPLAY = """examples:
  layers replay run.mcap --rate 1 --connect tcp/127.0.0.1:7447   (a split recording: run-001.mcap ... with it)
  layers replay run.mcap --rate max --include 'control/**' --include clock
  layers replay run.mcap --remap filter/belief=filter/belief --start 30 --duration 60 --loop
  layers replay run.mcap -r 2 -l --start-offset 30 --playback-duration 60 -p   (ros2 bag play's spelling)
  layers replay --control step --count 10     (a replay that runs: also status, pause, resume)
  layers replay run.mcap --check     (offline: the scenario and controller the recording names; exit 1 on a divergence)
"""
CONTROL_TIMEOUT_S = 5.0
"""Wall seconds ``--control`` waits for the recorder's or the replay's answer."""
EPILOG_INFO = """example:
  layers info recordings/demo-20260101-120000.mcap --json
"""


class CommandError(ValueError):
    """A problem the user can fix; ``layers`` prints it as one line and exits with status 2.

    (A ValueError, which ``layers.cli.main`` reports that way, rather than ``layers.cli.CliError``:
    under ``python -m layers.cli`` that module is ``__main__``, and its CliError another class.)
    """


def _cli_error(text: str) -> Exception:
    return CommandError(text)


# run -------------------------------------------------------------------------------------
def run_node(name: str, argv: list[str], verbose: bool = False) -> int:
    """``layers run NAME ARGV...``: build the node from its flags and run it as this process."""
    from layers.runtime import processes

    if name == "router":
        return cmd_router(router_parser().parse_args(argv))
    try:
        args = processes.parser(name).parse_args(argv)
    except processes.NodeUnavailable as e:
        raise _cli_error(str(e)) from None
    return run_parsed(name, args, verbose)


def run_parsed(name: str, args: argparse.Namespace, verbose: bool = False) -> int:
    """Build the node of process ``name`` from its parsed flags and run it as this process."""
    from layers.runtime import process, processes
    from layers.transport import zenoh_bus

    process.die_with_parent()  # before the factory, which may take long (a policy to solve)
    args.verbose = getattr(args, "verbose", False) or verbose
    if args.verbose:
        logging.getLogger().setLevel(logging.DEBUG)
    try:
        node = processes.make_node(name, args)
    except processes.NodeUnavailable as e:
        raise _cli_error(str(e)) from None
    try:
        code = process.run_process(node, args, process=name)
    except (zenoh_bus.SessionError, zenoh_bus.ConfigError) as e:
        raise _cli_error(str(e)) from None
    summary = getattr(node, "summary", None)
    if callable(summary):
        print(summary(), file=sys.stderr)
    return _exit(code)


def _exit(code: int) -> int:
    """End this process now that its session is closed, skipping the interpreter's finalisation:
    a node thread still inside Zenoh (one that did not return in its grace period) would
    otherwise abort the process ("FATAL: exception not rethrown") as Python tears threads down."""
    sys.stdout.flush()
    sys.stderr.flush()
    logging.shutdown()
    os._exit(code)


def cmd_run(args: argparse.Namespace) -> int:
    return run_node(args.name, list(args.rest), args.verbose)


# router ----------------------------------------------------------------------------------
def _add_router_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--zenoh-config", metavar="FILE.json5", help="Zenoh configuration file, read first")


def router_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="layers router", epilog=EPILOG_ROUTER, formatter_class=RAW)
    _add_router_arguments(p)
    return p


def cmd_router(args: argparse.Namespace) -> int:
    from layers.runtime import process
    from layers.transport import zenoh_bus

    process.die_with_parent()
    zenoh_bus.configure_log(bool(getattr(args, "verbose", False)))
    listen = args.listen or (None if args.zenoh_config else [zenoh_bus.DEFAULT_ENDPOINT])
    stop = threading.Event()
    with process.Signals(stop):  # a router that cannot close within the deadline exits anyway
        try:
            zenoh_bus.run_router(listen, args.zenoh_config, stop)
        except zenoh_bus.ConfigError as e:
            raise _cli_error(str(e)) from None
        except zenoh_bus.ZError as e:
            raise _cli_error(f"cannot start the router on {', '.join(listen or [args.zenoh_config])}: {e}") from None
    return 0


# launch and demo ---------------------------------------------------------------------------
def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


SCORE_KEYS = ("correct", "incorrect", "reassurance", "people", "served", "unserved", "time_to_serve_s",
              "reward_per_min")


def _score(record: Path) -> dict | None:
    """A recorded simulated run's counts, scored from its ground truth as ``layers report`` does
    (None for a recording without ``sim/truth``: no simulator, or another robot)."""
    from layers.experiment.commands import recorded_trace
    from layers.experiment.score import score
    from layers.experiment.trace import SCORING_KEYS

    trace = recorded_trace(record, keys=SCORING_KEYS)   # the decision score reads only these
    if not trace.intents:
        return None
    s = score(trace).summary()
    return {k: s[k] for k in SCORE_KEYS}


def launch_system(args: argparse.Namespace, record: Path | None) -> int:
    from layers.runtime import launch, processes, vocabulary

    values = vocabulary.values(args)
    nodes = tuple(n.strip() for n in args.nodes.split(",") if n.strip()) if args.nodes else None
    plan = None
    if getattr(args, "faults", None):
        from layers.faults import plan as fault_plan

        plan = fault_plan.load(args.faults, None if args.minutes is None else int(args.minutes * 60e9))
    options = launch.LaunchOptions(
        nodes=nodes, values=values, run=vocabulary.describe(values), record=record, restart=args.restart,
        minutes=args.minutes, namespace=args.namespace, log_dir=Path(args.log_dir) if args.log_dir else None,
        timeout_s=args.timeout, verbose=args.verbose, progress=None if args.json else _progress, plan=plan,
        zenoh_config=Path(args.zenoh_config).resolve() if args.zenoh_config else None,
    )
    try:
        runner = launch.Launch(options)
    except processes.NodeUnavailable as e:
        raise _cli_error(str(e)) from None
    if not args.json:
        skipped = "".join(f"\n  skipped {n}: {why}" for n, why in runner.skipped.items())
        _progress(f"launching {', '.join(runner.nodes)} on {runner.endpoint}{skipped}")
    from layers.runtime import process

    stop = threading.Event()
    # no exit deadline: launch itself takes its time to stop its children, SIGKILL after a grace
    with process.Signals(stop, deadline_s=None):
        runner.stop = stop
        try:
            summary = runner.run()
        except launch.LaunchError as e:
            raise _cli_error(str(e)) from None
    if record is not None and record.exists():
        from layers.transport.recording import RecordingError, recording_info

        try:
            info = recording_info(record)
            summary["recording_messages"] = info.messages
            summary["score"] = _score(record)
        except (RecordingError, ValueError) as e:
            summary["recording_error"] = str(e)
    if args.json:
        print(json.dumps(summary))
    else:
        print(launch.format_summary(summary))
        if summary.get("score"):
            sc = summary["score"]
            print(f"score (from the simulator's ground truth; layers report {record} for the tables and plots):\n"
                  f"  correct {sc['correct']}, incorrect {sc['incorrect']}, reassurance {sc['reassurance']}; "
                  f"people {sc['people']}, served {sc['served']}, left unserved {sc['unserved']}; "
                  f"reward per minute {sc['reward_per_min']:.2f}")
    stopped = (0, None, -signal.SIGTERM)  # -SIGTERM: stopped by launch while still starting up
    failed = [n for n, p in summary["processes"].items() if p["exit"] not in stopped]
    return 1 if failed or summary["events"] else 0


def _add_launch_arguments(p: argparse.ArgumentParser, demo: bool) -> None:
    from layers.runtime.vocabulary import add_run_flags, scenario_argument
    from layers.transport import registry

    if not demo:
        scenario_argument(p.add_argument("scenario", metavar="SCENARIO",
                                         help="a scenario (layers kb list), e.g. waiter"))
        add_run_flags(p, ("controller", "seed", "rate", "minutes", "world", "speech_backend"))
        p.add_argument("--record", metavar="FILE.mcap", help="record everything to FILE.mcap")
    else:
        add_run_flags(p, ("controller", "seed", "rate", "minutes", "world", "speech_backend"), rate=None, minutes=3.0)
    p.add_argument("--restart", action="store_true", help="restart a process that dies")
    p.add_argument("--faults", metavar="PLAN.toml",
                   help="carry out a fault plan: link faults on keys and process faults (layers/faults/plan.py)")
    p.add_argument("--nodes", metavar="A,B,...",
                   help="processes to start, in order (default: every available one, the simulator last)")
    p.add_argument("--namespace", default=registry.DEFAULT_NAMESPACE, help="key prefix (default: %(default)s)")
    p.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="Zenoh configuration for the router and every process, e.g. a folder made by "
                        "'layers secure DIR' (TLS, passwords, access control: kb/zenoh/README.md)")
    p.add_argument("--log-dir", metavar="DIR", help="folder for the processes' logs (default: a new temporary one)")
    p.add_argument("--timeout", type=float, metavar="S", help="stop after S wall seconds at the latest")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of progress and a summary")


def cmd_launch(args: argparse.Namespace) -> int:
    return launch_system(args, Path(args.record) if args.record else None)


def cmd_demo(args: argparse.Namespace) -> int:
    from layers.runtime.recorder_node import default_path

    args.scenario = "waiter"
    return launch_system(args, default_path("demo"))


# record, replay, info ------------------------------------------------------------------------
def cmd_record(args: argparse.Namespace) -> int:
    """``layers record [FILE.mcap]``: the recorder process (its flags are ``layers run recorder``'s)."""
    if args.control is not None:
        if args.file is not None or args.out is not None:
            raise _cli_error("record --control talks to a recorder that runs: give no FILE.mcap")
        return control(args, "recorder/control", args.control)
    if args.file is not None and args.out is not None:
        raise _cli_error("record: give the file once, as FILE.mcap or as -o FILE.mcap")
    args.out = args.file or args.out
    return run_parsed("recorder", args, args.verbose)


def control(args: argparse.Namespace, key: str, command: str) -> int:
    """``--control COMMAND``: ask the recorder or the replay that runs on the bus (``{ns}/key``) and
    print its answer; an error when nothing answers within :data:`CONTROL_TIMEOUT_S`."""
    from layers.transport import registry, zenoh_bus
    from layers.transport.bus import QueryError, QueryTimeout
    from layers.transport.messages import Control, ControlCommand, ControlState, MessageError

    if args.namespace is None:
        args.namespace = registry.DEFAULT_NAMESPACE
    try:
        request = Control(stamp_ns=0, command=cast(ControlCommand, command), count=getattr(args, "count", 1))
        bus = zenoh_bus.open_bus(args, "control")
    except (MessageError, zenoh_bus.SessionError, zenoh_bus.ConfigError) as e:
        raise _cli_error(f"--control: {e}") from None
    with bus:
        try:
            state = bus.query(key, request, ControlState, CONTROL_TIMEOUT_S)
        except QueryTimeout:
            raise _cli_error(f"--control {command}: nothing answered on {args.namespace}/{key} within "
                             f"{CONTROL_TIMEOUT_S:g} s (is one running, with this --namespace and --connect?)") from None
        except QueryError as e:
            raise _cli_error(f"--control {command}: {e}") from None
    detail = ", ".join(f"{k} {v}" for k, v in state.detail.items())
    print(f"{state.process}: {state.state}" + (f" ({detail})" if detail else ""))
    return 0


def _decider(controller):
    """``decide(states, probs) -> (action, value)`` of a reasoner's controller."""
    def decide(states, probs):
        choice = controller.decide(states, probs)
        return choice.name, choice.value

    return decide


def cmd_check(args: argparse.Namespace) -> int:
    """``layers replay FILE --check``: the filter and the reasoner recomputed offline and compared
    (:mod:`layers.runtime.check`); 0 when the recording is reproduced, 1 at the first divergence.
    The scenario and controller are the flags', else those the recording's metadata names (a
    launch writes them), else waiter and fpomdp."""
    from layers.controllers import UnknownController, controller
    from layers.filter import node as filter_node
    from layers.reasoner import node as reasoner_node
    from layers.reasoner.controller import ControllerError
    from layers.runtime import check
    from layers.runtime.replay_node import recording_files
    from layers.transport.recording import RecordingError, read_recordings, run_metadata

    files = recording_files(args.file)
    try:
        namespace, rows = read_recordings(files)
        run = run_metadata(files[0])
    except RecordingError as e:
        raise _cli_error(str(e)) from None
    # a flag given wins; else what the recording says of its run; else the defaults
    args.scenario = args.scenario or run.get("scenario") or "waiter"
    args.controller = args.controller or run.get("controller") or "fpomdp"
    try:
        run_by = controller(args.controller)
    except UnknownController as e:
        raise _cli_error(f"--check: {e}") from None
    mode = args.filter_mode or run_by.filter_mode
    decide, policy = None, "no reasoner (fsm)"
    try:
        node = filter_node.build_node(args.scenario, mode)
        if run_by.reasoner:
            reasoner = reasoner_node.build(args.scenario, args.controller, policy=args.policy)
            policy = f"policy from {reasoner.loaded.source} (fingerprint {reasoner.loaded.fingerprint[:16]})"
            decide = _decider(reasoner.controller)
    except (ControllerError, FileNotFoundError, ValueError) as e:
        raise _cli_error(f"--check: {e}") from None
    result = check.check(rows, namespace, node, decide)
    print(f"{', '.join(map(str, files))}: scenario '{args.scenario}', filter mode {mode}, "
          f"controller {args.controller}, {policy}")
    print(result.format())
    return 0 if result.ok else 1


def cmd_replay(args: argparse.Namespace) -> int:
    from layers.runtime import process, replay_node
    from layers.transport import zenoh_bus
    from layers.transport.recording import RecordingError

    if args.control is not None:
        if args.file or args.check:
            raise _cli_error("replay --control talks to a replay that runs: give no FILE.mcap and no --check")
        return control(args, "replay/control", args.control)
    if not args.file:
        raise _cli_error("replay: FILE.mcap is required (or --control CMD, for a replay that runs)")
    if getattr(args, "check", False):
        return cmd_check(args)
    try:
        node = replay_node.make_node(args)
    except RecordingError as e:
        raise _cli_error(str(e)) from None
    if args.namespace is None:
        args.namespace = node.namespace
    try:
        code = process.run_process(node, args, process="replay")
    except (zenoh_bus.SessionError, zenoh_bus.ConfigError) as e:
        raise _cli_error(str(e)) from None
    print(node.summary(), file=sys.stderr)
    return _exit(code)


def info_dict(path: str) -> dict:
    from layers.transport.recording import recording_info

    info = recording_info(path)
    seconds = info.duration_ns / 1e9
    return {
        "path": str(info.path), "namespace": info.namespace, "messages": info.messages,
        "start_ns": info.start_ns, "end_ns": info.end_ns, "duration_s": seconds, "complete": info.indexed,
        "run": dict(info.run),
        "channels": [{"topic": c.topic, "schema": c.schema, "messages": c.messages,
                      "rate_hz": (c.messages / seconds) if seconds > 0 else None} for c in info.channels],
    }


def cmd_info(args: argparse.Namespace) -> int:
    d = info_dict(args.file)
    if args.json:
        print(json.dumps(d))
        return 0
    note = "" if d["complete"] else "  (no summary: recovered from an interrupted recording)"
    print(f"{d['path']}: namespace '{d['namespace']}', {d['messages']} messages over "
          f"{d['duration_s']:.2f} s of simulated time{note}")
    if d["run"]:
        print("  run: " + ", ".join(f"{k} {v}" for k, v in d["run"].items()))
    width = max((len(c["topic"]) for c in d["channels"]), default=5)
    sw = max((len(c["schema"]) for c in d["channels"]), default=6)
    print(f"  {'topic':{width}s}  {'schema':{sw}s} {'messages':>9s} {'rate Hz':>9s}")
    for c in d["channels"]:
        rate = f"{c['rate_hz']:9.2f}" if c["rate_hz"] is not None else f"{'-':>9s}"
        print(f"  {c['topic']:{width}s}  {c['schema']:{sw}s} {c['messages']:9d} {rate}")
    return 0


# secure --------------------------------------------------------------------------------------
EPILOG_SECURE = """example:
  layers secure /tmp/sec                      (secure.json5, users.txt, certs/ca.pem, certs/router*.pem)
  layers launch waiter --minutes 1 --rate max --zenoh-config /tmp/sec/secure.json5
"""


def cmd_secure(args: argparse.Namespace) -> int:
    from layers.transport.access import write_secure_dir

    config = write_secure_dir(args.dir, args.days)
    print(f"{config}: kb/zenoh/secure.json5 with {config.parent / 'users.txt'} (a password per process) "
          f"and {config.parent / 'certs'} (a test CA, a router certificate for 127.0.0.1, valid {args.days:g} days)")
    return 0


# registration ---------------------------------------------------------------------------------
def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register this package's subcommands on the ``layers`` parser."""
    from layers.runtime.processes import NODES
    from layers.runtime.recorder_node import COMMANDS as RECORDER_COMMANDS, add_arguments as add_recorder_arguments
    from layers.runtime.replay_node import COMMANDS as REPLAY_COMMANDS, add_arguments as add_replay_arguments
    from layers.transport import zenoh_bus

    r = sub.add_parser("run", help="run one process (a node) until SIGINT/SIGTERM", epilog=EPILOG_RUN,
                       formatter_class=RAW, add_help=True,
                       description="Run process NAME: one of router, " + ", ".join(NODES) + ". "
                       "Flags after NAME are the process's own and the transport flags "
                       "(--connect, --listen, --zenoh-config, --namespace); 'layers run NAME --help' lists them.")
    r.add_argument("name", metavar="NAME", help="the process to run")
    r.add_argument("rest", nargs=argparse.REMAINDER, help="its flags")
    r.set_defaults(func=cmd_run)

    ro = sub.add_parser("router", help="a Zenoh router on the loopback (what zenohd would be)",
                        epilog=EPILOG_ROUTER, formatter_class=RAW,
                        description="Run a Zenoh session in router mode until SIGINT/SIGTERM.")
    _add_router_arguments(ro)
    ro.set_defaults(func=cmd_router)

    la = sub.add_parser("launch", help="start the router and every process, supervise, summarise",
                        epilog=EPILOG_LAUNCH, formatter_class=RAW,
                        description="Start a router on a free loopback port and every process as its own OS "
                        "process; show progress; stop at the end of the simulated time or on Ctrl-C.")
    _add_launch_arguments(la, demo=False)
    la.set_defaults(func=cmd_launch)

    de = sub.add_parser("demo", help="launch the waiter scenario, recording it", epilog=EPILOG_DEMO,
                        formatter_class=RAW, description="Launch the waiter scenario and record it to "
                        "recordings/demo-YYYYmmdd-HHMMSS.mcap.")
    _add_launch_arguments(de, demo=True)
    de.set_defaults(func=cmd_demo)

    rec = sub.add_parser("record", help="record every key under the namespace to MCAP", epilog=EPILOG_RECORD,
                         formatter_class=RAW, description="The recorder process, standalone (= layers run "
                         "recorder --out FILE.mcap). Flags after the recorder's are the transport flags (--connect ...).")
    rec.add_argument("file", metavar="FILE.mcap", nargs="?", help="file to write (or -o FILE.mcap)")
    add_recorder_arguments(rec)
    rec.add_argument("--control", choices=RECORDER_COMMANDS, metavar="|".join(RECORDER_COMMANDS),
                     help="instead of recording, tell the recorder that runs to " + ", ".join(RECORDER_COMMANDS))
    zenoh_bus.add_arguments(rec)
    rec.set_defaults(func=cmd_record)

    rp = sub.add_parser("replay", help="republish a recording with its simulated timing", epilog=EPILOG_REPLAY,
                        formatter_class=RAW, description="Publish the messages of FILE.mcap on the bus at "
                        "--rate, with the clock; pause, resume or step it with layers replay --control.")
    add_replay_arguments(rp)
    co = rp.add_argument_group("--control (a replay that runs)")
    co.add_argument("--control", choices=REPLAY_COMMANDS, metavar="|".join(REPLAY_COMMANDS),
                    help="instead of replaying, tell the replay that runs to " + ", ".join(REPLAY_COMMANDS))
    co.add_argument("--count", type=int, default=1, metavar="N", help="with --control step: play N messages (default 1)")
    ck = rp.add_argument_group("--check (offline: no bus)")
    ck.add_argument("--check", action="store_true",
                    help="recompute the filter's features and beliefs from the recorded measurements and executed "
                         "actions, and each decision from its recorded belief; exit 0 if all agree within 1e-9, "
                         "else print the first divergence and exit 1")
    ck.add_argument("--scenario", default=None,
                    help="scenario of the recording (default: the one its metadata names, else waiter)")
    ck.add_argument("--controller", default=None, help="controller of the recording's reasoner "
                    "(default: the one its metadata names, else fpomdp)")
    ck.add_argument("--filter-mode", default=None, choices=("fpomdp", "pomdp", "mdp"),
                    help="mode of the recording's filter, if it was overridden (default: the controller's)")
    ck.add_argument("--policy", default=None, metavar="FILE",
                    help="the reasoner's --policy file, if it had one (default: its cache/kb lookup)")
    zenoh_bus.add_arguments(rp)
    rp.set_defaults(namespace=None, func=cmd_replay)

    se = sub.add_parser("secure", help="a folder with the secured Zenoh configuration, passwords and test certificates",
                        epilog=EPILOG_SECURE, formatter_class=RAW,
                        description="Write DIR/secure.json5 (kb/zenoh/secure.json5: TLS, user/password, access "
                        "control), DIR/users.txt (a random password per process) and DIR/certs/ (a test CA and a "
                        "router certificate for 127.0.0.1 and localhost). See kb/zenoh/README.md.")
    se.add_argument("dir", metavar="DIR")
    se.add_argument("--days", type=float, default=1.0, help="validity of the certificates (default: %(default)s)")
    se.set_defaults(func=cmd_secure)

    inf = sub.add_parser("info", help="channels, counts, rates and duration of a recording", epilog=EPILOG_INFO,
                         formatter_class=RAW, description="Summarise FILE.mcap from its MCAP summary.")
    inf.add_argument("file", metavar="FILE.mcap")
    inf.add_argument("--json", action="store_true", help="print one JSON object")
    inf.set_defaults(func=cmd_info)
