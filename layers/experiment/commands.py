"""``layers report FILE.mcap`` and ``layers experiment waiter``: the commands that score runs.

This module does the I/O (recordings, output folders, the terminal, worker processes); the
scoring, aggregation, tables and figures it calls are pure (:mod:`layers.experiment.score`,
:mod:`~layers.experiment.aggregate`, :mod:`~layers.experiment.tables`,
:mod:`~layers.experiment.plots`).
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import json
import logging
import multiprocessing
import queue
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

if TYPE_CHECKING:  # imported where they are used, so that the commands start fast
    from layers.experiment.memory import RunSpec
    from layers.experiment.trace import Trace

log = logging.getLogger(__name__)

RAW = argparse.RawDescriptionHelpFormatter
EPILOG_REPORT = """examples:
  layers report run.mcap                       (tables and plots in run-report/)
  layers report run.mcap --out results --json  (one JSON object: the counts of that run)
"""
EPILOG_EXPERIMENT = """examples:
  layers experiment waiter --minutes 5 --seeds 2                    (a quick look)
  layers experiment waiter --minutes 30 --seeds 10 --jobs 2 --out results
  layers experiment waiter --sweep world --minutes 10 --seeds 5 --out sweep
  layers experiment waiter --bus zenoh --controllers fpomdp --minutes 2 --seeds 1
"""


class CommandError(ValueError):
    """A problem the user can fix (printed as one line, exit status 2)."""


# -- report --------------------------------------------------------------------------------------

def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a recording (e.g. of layers launch --record)")
    p.add_argument("--out", metavar="DIR", default=None, help="folder for the tables and plots (default: FILE-report/)")
    p.add_argument("--json", action="store_true", help="print one JSON object (the run's counts) instead of tables")
    p.add_argument("--scenario", default=None, help="the recording's scenario, for the map (default: its metadata's)")


def report_entry(summary: dict) -> dict:
    """One run's counts under the keys of one controller's entry of ``layers experiment --json``."""
    out = {k: summary[k] for k in ("correct", "incorrect", "reassurance", "served", "unserved", "time_to_serve_s",
                                   "reward_per_min", "present_at_end", "people", "wanted_cup", "minutes", "table")}
    for k in ("correct", "incorrect", "reassurance", "served", "unserved", "reward_per_min"):
        out[f"{k}_ci95"] = None                          # one run: no interval
    left = summary["served"] + summary["unserved"]
    out["served_fraction"] = summary["served"] / left if left else None
    out["runs"] = 1
    return out


def recorded_trace(path: Path | str, keys: Iterable[str] | None = None, run: dict[str, str] | None = None) -> Trace:
    """The :class:`~layers.experiment.trace.Trace` of a recording (``keys``: default the belief
    scoring's, :data:`~layers.experiment.trace.BELIEF_KEYS`), with ``run`` as its description
    (default: the recording's metadata); raises
    :class:`~layers.transport.recording.RecordingError` naming the file."""
    from layers.experiment import trace as trace_mod
    from layers.transport.recording import read_recording, run_metadata

    _, rows = read_recording(path)
    return trace_mod.from_rows(rows, keys=trace_mod.BELIEF_KEYS if keys is None else keys,
                               run=run_metadata(path) if run is None else run)


def cmd_report(args: argparse.Namespace) -> int:
    from layers.experiment import plots, tables
    from layers.experiment.belief import score_beliefs
    from layers.experiment.score import score
    from layers.transport.recording import RecordingError

    try:
        trace = recorded_trace(args.file)
    except RecordingError as e:
        raise CommandError(str(e)) from None
    run = trace.run
    if not trace.intents:
        raise CommandError(f"{args.file}: no sim/truth/intent messages: a recording of a simulated run is needed "
                           "(the score is computed from the simulator's ground truth)")
    s = score(trace)
    scenario = args.scenario or run.get("scenario") or "waiter"
    belief = score_beliefs(trace, _feature_filters(scenario)) if trace.beliefs else None
    entry = report_entry(s.summary())
    if belief is not None:
        entry["belief"] = belief.summary()
    out = Path(args.out) if args.out else Path(args.file).with_suffix("").with_name(Path(args.file).stem + "-report")
    out.mkdir(parents=True, exist_ok=True)
    name = run.get("controller", "run")
    md = "\n\n".join([f"# {args.file}", ", ".join(f"{k} {v}" for k, v in run.items()),
                      tables.summary_markdown({"controllers": {name: entry}}),
                      tables.req_perf_markdown(s.table, f"{tables.LABELS.get(name, name)}: requested x performed"),
                      _people_markdown(s)] + ([_belief_markdown(belief)] if belief is not None else []))
    (out / "score.md").write_text(md + "\n")
    (out / "summary.csv").write_text(tables.summary_csv({"controllers": {name: entry}}))
    (out / "table.csv").write_text(tables.req_perf_csv({name: s.table}))
    _save(plots.timeline(trace, s, belief=belief), out / "timeline.png")
    cells, nodes = _map(scenario)
    _save(plots.path_map(trace, cells, nodes, (8.0, 6.0)), out / "map.png")
    if args.json:
        print(json.dumps(entry))
    else:
        print(md)
        print(f"\nwritten: {out}/score.md, summary.csv, table.csv, timeline.png, map.png")
    return 0


def _belief_markdown(b) -> str:
    """The belief's score (layers.experiment.belief) as a short table."""
    def pct(x):
        return "-" if x is None else f"{x:.1%}"
    rows = [("ticks scored", str(b.ticks)), ("log loss of the true state (nats)", f"{b.log_loss:.3f}"),
            ("top state is the true one", pct(b.top1)), ("top state consistent with the true intent", pct(b.consistent)),
            ("wants one table, belief says the other", pct(b.other_table)),
            ("nobody there, belief says so", pct(b.absent_detected))]
    return "\n".join(["| the belief against the truth | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows])


def _people_markdown(s) -> str:
    lines = ["| person | arrived (s) | left (s) | wanted | why they left | waited (s) |", "|---|---|---|---|---|---|"]
    for p in s.people:
        left = "-" if p.leave_ns is None else f"{p.leave_ns / 1e9:.1f}"
        waited = "-" if p.waited_s is None else f"{p.waited_s:.1f}"
        lines.append(f"| {p.person} | {p.arrive_ns / 1e9:.1f} | {left} | {' > '.join(p.intents)} | "
                     f"{p.reason or 'still there'} | {waited} |")
    return "\n".join(lines)


def _map(scenario: str):
    from layers import kb

    try:
        sc = kb.load(kb.find(scenario))
    except ValueError as e:
        log.warning("map without regions: %s", e)
        return [], {}
    cells = [(c.category, c.x_min_m, c.x_max_m, c.y_min_m, c.y_max_m) for c in sc.regions.cells] if sc.regions else []
    nodes = {n.name: (n.x_m, n.y_m) for n in sc.navigation.nodes} if sc.navigation else {}
    return cells, nodes


def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- experiment ----------------------------------------------------------------------------------

def add_experiment_arguments(p: argparse.ArgumentParser) -> None:
    from layers.controllers import available
    from layers.runtime.vocabulary import SPEECH_BACKENDS

    p.add_argument("--controllers", default=",".join(available()), metavar="A,B,...",
                   help="controllers to compare (default: %(default)s)")
    p.add_argument("--minutes", type=float, default=30.0, metavar="M",
                   help="simulated minutes per run (default: %(default)s, as in seed 001, VI.C)")
    p.add_argument("--seeds", type=int, default=10, metavar="N",
                   help="runs per controller, seeds 0 .. N-1 (default: %(default)s)")
    p.add_argument("--first-seed", type=int, default=0, metavar="K", help="first seed (default: %(default)s)")
    p.add_argument("--jobs", type=int, default=1, metavar="J", help="runs in parallel processes (default: %(default)s)")
    p.add_argument("--bus", choices=("memory", "zenoh"), default="memory",
                   help="memory: every layer in one process, deterministic; zenoh: the distributed processes "
                        "(layers launch) over a router (default: %(default)s)")
    p.add_argument("--world", default=None, metavar="NAME", help="the kb's world variant (default: the kb's default)")
    p.add_argument("--speech-backend", choices=SPEECH_BACKENDS, default=None,
                   help="the speech recogniser of every run: calibrated (the generative model, default) or "
                        "sphinx (PocketSphinx on synthesised speech: pip install '.[asr]', apt-get install espeak-ng)")
    p.add_argument("--sweep", choices=("world",), default=None,
                   help="world: run every world variant of the kb and plot correct/incorrect against them")
    p.add_argument("--out", metavar="DIR", default=None, help="write tables (markdown, CSV) and plots (PNG) here")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="also record every run to DIR/CONTROLLER-seedK.mcap (for layers report / replay --check)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


@dataclass(frozen=True)
class _Job:
    index: int
    spec: RunSpec
    bus: str
    record: Path | None = None


def _feature_filters(scenario: str):
    from layers import kb
    from layers.filter import features

    return features.build(kb.load(kb.find(scenario)))


def _run_job(job: _Job, updates=None) -> dict:
    """One run (in a worker process or here): its summary, its belief's score, wall time and problems."""
    from layers.experiment.belief import score_beliefs
    from layers.experiment.score import score
    from layers.experiment.trace import BELIEF_KEYS

    t0 = time.perf_counter()
    if job.bus == "memory":
        from layers.experiment.memory import run

        def progress(ticks, trace):
            if updates is not None:
                updates.put((job.index, trace.end_ns / 1e9))

        result = run(job.spec, keys=BELIEF_KEYS, progress=progress, record=job.record)
        trace, rejected = result.trace, result.rejected
    else:
        trace, rejected = _run_distributed(job.spec, job.record)
    s = score(trace)
    belief = score_beliefs(trace, _feature_filters(job.spec.scenario)).summary()
    return {"index": job.index, "controller": job.spec.controller, "seed": job.spec.seed, "world": job.spec.world,
            "summary": {**s.summary(), "belief": belief}, "wall_s": time.perf_counter() - t0, "rejected": rejected}


def _run_distributed(spec: RunSpec, keep: Path | None = None) -> tuple[Trace, dict]:
    """``layers launch`` of ``spec`` recorded to a temporary file (or ``keep``), read back as a trace."""
    from layers.runtime import launch

    with tempfile.TemporaryDirectory(prefix="layers-experiment-") as tmp:
        record = keep if keep is not None else Path(tmp) / "run.mcap"
        from layers.runtime.vocabulary import describe

        values = spec.values()
        run = describe(values)
        options = launch.LaunchOptions(values=values, run=run, record=record, minutes=spec.minutes,
                                       log_dir=Path(tmp) / "logs")
        summary = launch.Launch(options).run()
        failed = {n: p["exit"] for n, p in summary["processes"].items() if p["exit"] not in (0, None, -15)}
        if failed or summary["events"]:
            raise RuntimeError(f"distributed run {spec} failed: exits {failed}, events {summary['events']}")
        trace = recorded_trace(record, run=run)
        rejected = {n: p["rejected_reasons"] for n, p in summary["processes"].items() if p["rejected_reasons"]}
    return trace, rejected


def _specs(args, controllers, world):
    from layers.experiment.memory import RunSpec

    return [RunSpec(scenario="waiter", controller=c, seed=seed, minutes=args.minutes, world=world,
                    speech_backend=args.speech_backend)
            for c in controllers for seed in range(args.first_seed, args.first_seed + args.seeds)]


def _execute(jobs: list[_Job], workers: int, show: bool, label: str) -> list[dict]:
    """Run ``jobs`` (``workers`` at a time), with a progress bar of simulated time and running scores."""
    from tqdm import tqdm

    total_s = sum(j.spec.minutes * 60 for j in jobs)
    bar = tqdm(total=round(total_s), unit="sim s", desc=label, disable=not show, file=sys.stderr,
               dynamic_ncols=True)
    done_s: dict[int, float] = {}
    results: list[dict] = []
    running: dict[str, list[int]] = {}

    def advance(index: int, sim_s: float) -> None:
        prev = done_s.get(index, 0.0)
        if sim_s > prev:
            done_s[index] = sim_s
            bar.update(round(sim_s) - round(prev))

    def finished(r: dict) -> None:
        results.append(r)
        advance(r["index"], jobs[r["index"]].spec.minutes * 60)
        c = running.setdefault(r["controller"], [0, 0, 0])
        c[0] += r["summary"]["correct"]
        c[1] += r["summary"]["incorrect"]
        c[2] += 1
        bar.set_postfix_str("  ".join(f"{k} {v[0]}/{v[1]} ({v[2]} runs)" for k, v in running.items()))

    try:
        if workers <= 1:
            class _Here:
                def put(self, item):
                    advance(*item)

            for j in jobs:
                finished(_run_job(j, _Here()))
        else:
            ctx = multiprocessing.get_context("spawn")   # no forked Zenoh or PyBullet state
            with ctx.Manager() as manager:
                updates = manager.Queue()
                with futures.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
                    pending = {pool.submit(_run_job, j, updates) for j in jobs}
                    while pending:
                        done, pending = futures.wait(pending, timeout=0.5)
                        for f in done:
                            finished(f.result())
                        while True:
                            try:
                                advance(*updates.get_nowait())
                            except queue.Empty:
                                break
    finally:
        bar.close()
    return sorted(results, key=lambda r: r["index"])


def _experiment(args, controllers, world, label) -> tuple[dict, list[dict]]:
    from layers.experiment import aggregate

    specs = _specs(args, controllers, world)
    folder = Path(args.record) if args.record else None
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    jobs = [_Job(i, s, args.bus, None if folder is None else
                 folder / f"{s.world + '-' if s.world else ''}{s.controller}-seed{s.seed}.mcap")
            for i, s in enumerate(specs)]
    t0 = time.perf_counter()
    runs = _execute(jobs, args.jobs, not (args.no_progress or args.json), label)
    wall = time.perf_counter() - t0
    result = aggregate.experiment((r["controller"], r["summary"]) for r in runs)
    for name, entry in result["controllers"].items():
        mine = [r for r in runs if r["controller"] == name]
        entry["wall_s"] = sum(r["wall_s"] for r in mine)
        entry["real_time_factor"] = (sum(r["summary"]["minutes"] for r in mine) * 60 / entry["wall_s"]
                                     if entry["wall_s"] > 0 else None)
    result.update({"scenario": "waiter", "world": world, "speech_backend": args.speech_backend or "calibrated",
                   "bus": args.bus, "minutes": args.minutes,
                   "seeds": list(range(args.first_seed, args.first_seed + args.seeds)), "wall_s": wall,
                   "jobs": args.jobs})
    problems = {f"{r['controller']} seed {r['seed']}": r["rejected"] for r in runs if r["rejected"]}
    if problems:
        result["rejected"] = problems
    return result, runs


def cmd_experiment_waiter(args: argparse.Namespace) -> int:
    from layers import kb
    from layers.experiment import plots, tables
    from sim.worlds import names

    from layers.controllers import UnknownController, controller

    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    for c in controllers:
        try:
            controller(c)
        except UnknownController as e:
            raise CommandError(f"--controllers: {e}") from None
    if args.seeds < 1 or args.jobs < 1 or not args.minutes > 0:
        raise CommandError("--seeds and --jobs must be >= 1 and --minutes > 0")
    worlds = [args.world]
    if args.sweep == "world":
        worlds = list(names(kb.load(kb.find("waiter"))))
    out = Path(args.out) if args.out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    by_world: dict[str, dict] = {}
    for world in worlds:
        label = f"world {world}" if world else "waiter"
        result, runs = _experiment(args, controllers, world, label)
        by_world[world or "default"] = result
        if out is not None:
            stem = f"{world}-" if args.sweep else ""
            (out / f"{stem}summary.md").write_text(_markdown(result) + "\n")
            (out / f"{stem}summary.csv").write_text(tables.summary_csv(result))
            (out / f"{stem}tables.csv").write_text(tables.req_perf_csv(
                {n: e["table"] for n, e in result["controllers"].items()}))
            (out / f"{stem}runs.json").write_text(json.dumps(runs, indent=1))
            _save(plots.summary_bars(result, f"waiter, world {result['world'] or 'default'}: {args.seeds} seeds x "
                                             f"{args.minutes:g} min"), out / f"{stem}summary.png")
        if not args.json:
            print(_markdown(result))
    if args.sweep and out is not None:
        _save(plots.sweep(by_world), out / "sweep.png")
        (out / "sweep.csv").write_text("".join(
            tables.summary_csv(r, {"world": w}) if i == 0 else tables.summary_csv(r, {"world": w}).split("\n", 1)[1]
            for i, (w, r) in enumerate(by_world.items())))
    if args.json:
        print(json.dumps(by_world if args.sweep else next(iter(by_world.values()))))
    elif out is not None:
        print(f"\nwritten to {out}/")
    return 0


def _markdown(result: dict) -> str:
    from layers.experiment import tables

    head = (f"waiter, world {result['world'] or 'default'}, speech {result.get('speech_backend', 'calibrated')}, "
            f"bus {result['bus']}: {len(result['seeds'])} seeds x "
            f"{result['minutes']:g} simulated minutes per controller; counts per 30 simulated minutes "
            f"(mean ± 95 % CI); wall {result['wall_s']:.0f} s with {result['jobs']} job(s)")
    parts = [head, "", tables.summary_markdown(result)]
    for name, e in result["controllers"].items():
        rtf = f", x{e['real_time_factor']:.1f} real time" if e.get("real_time_factor") else ""
        parts += ["", tables.req_perf_markdown(e["table"], f"{tables.LABELS.get(name, name)} "
                                                           f"(per 30 min{rtf})")]
    if result.get("rejected"):
        parts += ["", f"rejected messages: {result['rejected']}"]
    return "\n".join(parts)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Register ``report`` and ``experiment`` on the ``layers`` parser."""
    r = sub.add_parser("report", help="score a recorded run from its ground truth: tables and plots",
                       epilog=EPILOG_REPORT, formatter_class=RAW,
                       description="Score FILE.mcap (seed 001, VI.C's tables and more, from sim/truth and the executed "
                       "actions, never the robot's belief) and plot it: beliefs over time, the path on the map.")
    add_report_arguments(r)
    r.set_defaults(func=cmd_report)
    e = sub.add_parser("experiment", help="compare controllers on simulated runs, scored from ground truth",
                       description="Experiments: 'waiter' (seed 001, VI: the controllers side by side); "
                       "'hierarchy' (seed 000: H-POMDP against the flat POMDP and the MDP).")
    esub = e.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    w = esub.add_parser("waiter", help="FSM, MDP, POMDP and filterPOMDP on the waiter scenario (seed 001, VI)",
                        epilog=EPILOG_EXPERIMENT, formatter_class=RAW,
                        description="Every controller for the same simulated time, from the same start, against the "
                        "same simulated people (the same seeds), with the same model and policy; scored from the "
                        "simulator's ground truth.")
    add_experiment_arguments(w)
    w.set_defaults(func=cmd_experiment_waiter)
    from layers.experiment import hierarchy

    h = esub.add_parser("hierarchy", help="H-POMDP against the flat POMDP and the MDP (seed 000, section 4)",
                        description=(hierarchy.__doc__ or "").split("\n\n")[0], epilog=hierarchy.EPILOG,
                        formatter_class=RAW)
    hierarchy.add_arguments(h)
    h.set_defaults(func=hierarchy.run)
