"""Soak run (issue 14, item 5; a script, not a CI test): the distributed system under a seeded
fault plan for a long simulated time, beside the same run without faults.

Two ``layers launch waiter --rate 1 --record ... --json`` runs of ``--minutes`` simulated
minutes (default 60) with the same ``--seed``: one with a plan written here (``[random]``: a
seeded fault every ``--every`` simulated seconds, default 60, of every link kind and of ``kill``
and ``pause`` on the filter, reasoner, sequencer and recognisers: layers/faults/plan.py), one
without. For each it reports:

- **messages per channel**: published (summed over each process's last diagnostics of every
  incarnation: the counts restart with a restarted process, and a killed one's last second of
  wall time is missing from them), injected drops and duplicates (the processes' own fault
  effects, ``faults/effect/{process}/{fault id}``), recorded (the MCAP), and the difference that the faults
  do not explain: recorded - (published - dropped + duplicated);
- **process restarts** (launch's summary and the faults it took);
- **memory**: the resident set size (``VmRSS``) of every process, sampled every ``--sample-s``
  wall seconds from ``/proc``: at the start (``--warmup-s`` after all are up), at the end (the
  last sample while running) and the largest, with the growth end/start; a restarted process
  counts from its first incarnation's start to its last one's end; also half way, so that a leak
  (still growing in the second half) tells itself from a high-water mark; ``memory.png`` plots
  every process's RSS over the run. A ``corrupt`` fault's ``huge`` payloads (1 MiB each) step
  up the memory of the processes that send or receive them and of the router: that is Zenoh's
  own path, not decoding (``benchmarks/oversized.py``, 2026-12-18: nine of them gave a
  subscriber +21 MB whether it decoded them or refused them by size unread, +20 to +39 MB when
  its Zenoh callback did nothing with them, and the router, which runs no Python on payloads,
  +37 to +47 MB; a second and a third burst added nothing: a high-water mark);
- **scores**: ``layers report --json`` on each recording (layers.experiment's scoring from the
  ground truth), side by side.

    python benchmarks/soak.py [--minutes 60] [--rate 1] [--every 60] [--seed 3] [--out soak-out] [--no-baseline]

Why ``--rate 1`` (real time, an hour for an hour) by default: at every other rate (``max``
included) the simulator runs in lockstep (:func:`layers.clock.lockstep`): it publishes tick t+1
only once the belief (and sequencer status) of tick t has arrived. Link faults no longer stall
it (no process waits for a stream that a reported fault loses or holds back:
:class:`layers.transport.fault_injector.Unwaited`), but a ``pause`` (SIGSTOP) is a process alive
and hung, which lockstep waits for until the simulator's watchdog (30 s of wall time) and
reports as an event of the run. At real time the simulator runs free (it counts the ticks a
consumer missed) and every fault kind fires as planned. The report of 2026-12-18 was made at
``--rate 4`` before ``--rate 4`` became lockstep.

Every process is started by launch in its own process group; launch kills them on every exit
path, and this script kills launch's group if it overruns ``--timeout``. Loopback only.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from layers.transport import registry  # noqa: E402
from layers.transport.recording import read_recording, recording_info  # noqa: E402

LINK_DROPS = ("drop", "blackout")


def plan_text(seed: int, every_s: float) -> str:
    return f"""# benchmarks/soak.py: a seeded fault every {every_s:g} simulated seconds
seed = {seed}

[random]
every = {every_s:g}
start = {every_s / 2:g}
kinds = ["drop", "blackout", "delay", "duplicate", "reorder", "corrupt", "freeze", "clock_offset", "kill", "pause"]
"""


# -- processes and memory -------------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    """Every descendant of ``pid`` (from /proc/PID/task/*/children)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except (OSError, ValueError):
                continue
            out += kids
            todo += kids
    return out


def _name(pid: int) -> str | None:
    """The layers process a pid runs (``router``, ``filter`` ...), from its command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "layers.cli" not in argv:
        return None
    rest = [a for a in argv[argv.index("layers.cli") + 1:] if a and a != "-v"]
    if rest[:1] == ["router"]:
        return "router"
    if rest[:1] == ["run"] and len(rest) > 1:
        return rest[1]
    return None


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


class Sampler(threading.Thread):
    """RSS of every layers process under ``pid`` every ``period_s`` once the system is up (the
    simulator, which launch starts last, is running): (wall s since up, name, pid, kB)."""

    def __init__(self, pid: int, period_s: float) -> None:
        super().__init__(daemon=True)
        self.pid, self.period_s = pid, period_s
        self.samples: list[tuple[float, str, int, int]] = []
        self.stop = threading.Event()
        self.up: float | None = None

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            now = time.monotonic()
            found = [(child, _name(child), _rss_kb(child)) for child in _children(self.pid)]
            if self.up is None:
                if not any(name == "sim" for _, name, _ in found):
                    continue
                self.up = now
            for child, name, rss in found:
                if name and rss:
                    self.samples.append((now - self.up, name, child, rss))


# -- one run ----------------------------------------------------------------------------------------
def launch(out: Path, minutes: float, seed: int, plan: Path | None, timeout_s: float, sample_s: float,
           rate: str) -> dict:
    """One launch, its summary, its memory samples and the wall time it took."""
    record = out / "run.mcap"
    argv = [sys.executable, "-P", "-m", "layers.cli", "launch", "waiter", "--minutes", f"{minutes:g}", "--rate", rate,
            "--seed", str(seed), "--record", str(record), "--log-dir", str(out / "logs"), "--json",
            "--timeout", f"{timeout_s:g}"]
    if plan is not None:
        argv += ["--faults", str(plan)]
    t0 = time.monotonic()
    p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                         start_new_session=True)
    sampler = Sampler(p.pid, sample_s)
    sampler.start()
    try:
        stdout, stderr = p.communicate(timeout=timeout_s + 120)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        stdout, stderr = p.communicate()
    finally:
        sampler.stop.set()
        sampler.join()
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    lines = stdout.decode().strip().splitlines()
    if not lines:
        raise RuntimeError(f"launch exited with {p.returncode} and no summary:\n{stderr.decode()[-2000:]}")
    summary = json.loads(lines[-1])
    return {"summary": summary, "samples": sampler.samples, "wall_s": time.monotonic() - t0,
            "exit": p.returncode, "record": record}


# -- what the recording says ----------------------------------------------------------------------
def channel_counts(record: Path, restarted: set[str]) -> dict:
    """Per relative key: published (diagnostics, all incarnations), recorded, injected drops and
    duplicates; and per process the number of incarnations its diagnostics show. ``restarted``:
    the processes launch restarted (a killed one may die before its first diagnostics)."""
    _, rows = read_recording(record)
    recorded: collections.Counter[str] = collections.Counter(k for _, k, _ in rows)
    published: collections.Counter[str] = collections.Counter()
    last: dict[str, dict[str, int]] = {}
    incarnations: collections.Counter[str] = collections.Counter()
    dropped: collections.Counter[str] = collections.Counter()
    duplicated: collections.Counter[str] = collections.Counter()
    for _, key, data in rows:
        if key.startswith("diagnostics/"):
            d = json.loads(data)
            name, counts = d["process"], d.get("published", {})
            prev = last.get(name)
            if prev is None or any(counts.get(k, 0) < n for k, n in prev.items()):
                if prev is not None:
                    published.update(prev)     # the previous incarnation's last counts
                incarnations[name] += 1
            last[name] = counts
        elif key.startswith("faults/effect/"):
            e = json.loads(data)
            if e.get("active"):
                continue
            params = e.get("params", {})
            for item in filter(None, str(params.get("keys", "")).split(",")):
                k, _, n = item.rpartition("=")
                if e["kind"] in LINK_DROPS:
                    dropped[k] += int(n)
                elif e["kind"] == "duplicate":
                    duplicated[k] += int(n)
    for counts in last.values():
        published.update(counts)
    publishers: dict[str, set[str]] = collections.defaultdict(set)
    for name, counts in last.items():
        for k in counts:
            publishers[k].add(name)
    for name, n in incarnations.items():   # each diagnostics message counts those before it
        published[f"diagnostics/{name}"] += n
        publishers[f"diagnostics/{name}"].add(name)
    killed = restarted | {name for name, n in incarnations.items() if n > 1}
    table = {}
    for k in sorted(set(recorded) | set(published)):
        row = {"published": published[k], "recorded": recorded[k], "dropped": dropped[k], "duplicated": duplicated[k],
               "publishers": sorted(publishers[k]), "note": ""}
        expected = published[k] - dropped[k] + duplicated[k]
        if registry.stream_for(k).reply is not None:
            row["note"], row["unexplained"] = "a query: not recorded", None
        elif not publishers[k]:
            row["note"], row["unexplained"] = "launch's own: no diagnostics", None
        elif publishers[k] & killed:
            # a killed incarnation's last diagnostics miss up to a second: published is a lower bound
            row["note"] = "publisher killed: published is a lower bound"
            row["unexplained"] = min(0, recorded[k] - expected)
        else:
            row["unexplained"] = recorded[k] - expected
        table[k] = row
    return {"channels": table, "incarnations": dict(incarnations)}


def memory(samples: list, warmup_s: float) -> dict:
    """Per process: RSS at the start (the first sample ``warmup_s`` after the system is up), half
    way (the sample nearest the middle of start..end), at the end (the last sample), the largest,
    and how many pids (incarnations) were seen. ``growth`` is end/start - 1 and ``late_growth``
    end/middle - 1: a leak keeps growing in the second half, a high-water mark (a burst of huge
    payloads, a cache filling once) does not."""
    out = {}
    for name in sorted({s[1] for s in samples}):
        mine = [s for s in samples if s[1] == name]
        warm = [s for s in mine if s[0] >= warmup_s] or mine
        start, end = warm[0], mine[-1]
        middle = min(warm, key=lambda s: abs(s[0] - (start[0] + end[0]) / 2))
        out[name] = {"start_kB": start[3], "mid_kB": middle[3], "end_kB": end[3], "max_kB": max(s[3] for s in mine),
                     "start_wall_s": round(start[0]), "end_wall_s": round(end[0]), "pids": len({s[2] for s in mine}),
                     "growth": end[3] / start[3] - 1.0, "late_growth": end[3] / middle[3] - 1.0}
    return out


def plot_memory(runs: dict[str, dict], path: Path) -> None:
    """RSS over wall time, one panel per run, one line per process (incarnations joined)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 4.2), squeeze=False, sharey=True)
    for ax, (name, r) in zip(axes[0], runs.items()):
        for proc in sorted({s[1] for s in r["samples"]}):
            mine = [s for s in r["samples"] if s[1] == proc]
            ax.plot([s[0] for s in mine], [s[3] / 1024 for s in mine], label=proc, lw=1.2)
        ax.set_title(f"{name}: RSS per process")
        ax.set_xlabel("wall s after all processes were up")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("MB")
    axes[0][-1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def scores(record: Path, out: Path) -> dict:
    r = subprocess.run([sys.executable, "-P", "-m", "layers.cli", "report", str(record), "--out", str(out / "report"),
                        "--json"], cwd=REPO, capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        return {"error": r.stderr.strip()[-500:]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def one(name: str, out: Path, args, plan: Path | None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    print(f"[{name}] launching {args.minutes:g} simulated minutes at --rate {args.rate} ...", flush=True)
    run = launch(out, args.minutes, args.seed, plan, args.timeout, args.sample_s, args.rate)
    s = run["summary"]
    result = {"wall_s": round(run["wall_s"], 1), "exit": run["exit"], "ended": s.get("ended"),
              "simulated_s": s.get("simulated_s"), "real_time_factor": s.get("real_time_factor"),
              "decisions": s.get("decisions"), "programs": s.get("programs_total"),
              "restarts": {n: p["restarts"] for n, p in s.get("processes", {}).items()},
              "faults_taken": len(s.get("faults", [])), "events": s.get("events", []),
              "memory": memory(run["samples"], args.warmup_s), "samples": run["samples"]}
    if run["record"].exists():
        info = recording_info(run["record"])
        result["recording"] = {"path": str(run["record"]), "messages": info.messages, "complete": info.indexed}
        result.update(channel_counts(run["record"], {n for n, k in result["restarts"].items() if k}))
        result["scores"] = scores(run["record"], out)
    (out / "soak.json").write_text(json.dumps(result, indent=1, default=str))
    print(f"[{name}] done in {run['wall_s']:.0f} s wall: {s.get('ended')}", flush=True)
    return result


# -- report ---------------------------------------------------------------------------------------
def _flat_scores(d: object, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat_scores(v, f"{prefix}{k}."))
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        out[prefix[:-1]] = d
    return out


def report(runs: dict[str, dict]) -> str:
    lines = []
    for name, r in runs.items():
        lines.append(f"== {name}: {r['simulated_s'] or 0:.0f} simulated s in {r['wall_s']:.0f} s wall "
                     f"(x{r['real_time_factor'] or 0:.1f}); ended: {r['ended']}; decisions {r['decisions']}, "
                     f"programs {r['programs']}; faults taken by launch {r['faults_taken']}")
        restarts = {n: k for n, k in r["restarts"].items() if k}
        lines.append(f"   restarts: {restarts or 'none'}; incarnations seen in diagnostics: {r.get('incarnations')}")
        for e in r["events"]:
            lines.append(f"   event: {e}")
        lines.append(f"   {'channel':42s} {'published':>10s} {'dropped':>8s} {'dupl.':>7s} {'recorded':>10s} "
                     f"{'unexplained':>11s}")
        for key, c in r.get("channels", {}).items():
            unexplained = "-" if c["unexplained"] is None else str(c["unexplained"])
            lines.append(f"   {key:42s} {c['published']:10d} {c['dropped']:8d} {c['duplicated']:7d} "
                         f"{c['recorded']:10d} {unexplained:>11s}  {c['note']}")
        lost = {k: c["unexplained"] for k, c in r.get("channels", {}).items() if (c["unexplained"] or 0) < 0}
        extra = {k: c["unexplained"] for k, c in r.get("channels", {}).items() if (c["unexplained"] or 0) > 0}
        lines.append(f"   lost outside injected drops: {lost or 'none'}; recorded more than published: {extra or 'none'}")
        lines.append(f"   {'process':10s} {'RSS start MB':>12s} {'mid MB':>8s} {'end MB':>8s} {'max MB':>8s} "
                     f"{'growth':>8s} {'2nd half':>8s} {'pids':>5s}   (start/end at wall s after all were up)")
        for proc, m in r["memory"].items():
            lines.append(f"   {proc:10s} {m['start_kB'] / 1024:12.1f} {m['mid_kB'] / 1024:8.1f} "
                         f"{m['end_kB'] / 1024:8.1f} {m['max_kB'] / 1024:8.1f} {m['growth'] * 100:7.1f}% "
                         f"{m['late_growth'] * 100:7.1f}% {m['pids']:5d}   ({m['start_wall_s']} / {m['end_wall_s']})")
    if len(runs) == 2:
        (a, ra), (b, rb) = runs.items()
        fa, fb = _flat_scores(ra.get("scores", {})), _flat_scores(rb.get("scores", {}))
        lines.append(f"== scores (layers report --json): {a} vs {b}")
        for k in sorted(set(fa) | set(fb)):
            lines.append(f"   {k:50s} {fa.get(k, '-')!s:>14s} {fb.get(k, '-')!s:>14s}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, default=60.0, help="simulated minutes per run (default: %(default)s)")
    p.add_argument("--rate", default="1", help="the simulator's --rate (default: %(default)s; see the module "
                   "docstring for why not max)")
    p.add_argument("--every", type=float, default=60.0, help="simulated seconds between faults (default: %(default)s)")
    p.add_argument("--seed", type=int, default=3, help="the run's and the plan's seed (default: %(default)s)")
    p.add_argument("--out", default="soak-out", help="folder for recordings, logs and soak.json (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=4 * 3600.0, help="wall seconds per run at most")
    p.add_argument("--sample-s", type=float, default=2.0, help="wall seconds between memory samples")
    p.add_argument("--warmup-s", type=float, default=10.0,
                   help="wall seconds after start-up before the 'start' memory sample (default: %(default)s)")
    p.add_argument("--no-baseline", action="store_true", help="skip the fault-free run")
    args = p.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    plan = out / "plan.toml"
    plan.write_text(plan_text(args.seed, args.every))
    print(f"load before: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1, 5, 15 min)")
    runs = {"faults": one("faults", out / "faults", args, plan)}
    if not args.no_baseline:
        runs["no faults"] = one("no faults", out / "baseline", args, None)
    text = report(runs)
    (out / "report.txt").write_text(text + "\n")
    (out / "soak.json").write_text(json.dumps(runs, indent=1, default=str))
    plot_memory(runs, out / "memory.png")
    print(text)
    print(f"memory over time: {out / 'memory.png'}")
    print(f"load after: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1, 5, 15 min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
