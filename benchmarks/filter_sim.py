"""The belief on recorded runs, open loop: the same measurements through another filter (printed).

    python benchmarks/filter_sim.py [RECORDING.mcap ...] [--kb DIR ...] [--modes fpomdp,pomdp]
                                    [--minutes 10] [--seeds 4] [--keep DIR] [--json]

Seed 001's argument measured on the running system: the recogniser reports carry their own,
varying uncertainty, which the fused feature filters use and the classic POMDP (most likely
label, static model, one Bayes step per decision) throws away. And the bench for changing the
filter's model: every filter sees the very same measurements, so a difference between two kb
directories (``--kb kb/waiter --kb /tmp/waiter-sharper``) is the model's, not the luck of a run.

With no recording given, the script first records ``--seeds`` fPOMDP runs of ``--minutes``
simulated minutes on the in-process bus (``layers experiment waiter --record``) into a
temporary directory (or ``--keep DIR``). For each recording and each kb directory and mode, the
filter's recorded inputs are replayed (as ``layers replay --check`` does) into a fresh filter;
its beliefs and features, with the recording's ground truth (``sim/truth/*``), are scored by
:func:`layers.experiment.belief.score_beliefs`, the scorer of ``layers experiment``: log loss
of the true state, how often the most likely state is consistent with the person's intent,
says the other table, says nobody is there when nobody is, and each feature's log loss.
Printed: the mean over recordings of each, per kb directory and mode, and per recording.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from layers import kb
from layers.experiment import trace as trace_mod
from layers.experiment.belief import score_beliefs
from layers.filter import features as features_mod
from layers.filter import node as filter_node
from layers.runtime import check
from layers.transport.recording import read_recording

FILTER_KEYS = ("filter/belief", "filter/features")
METRICS = ("consistent", "other_table", "absent_detected", "log_loss", "top1")


def record(minutes: float, seeds: int, out: Path) -> list[Path]:
    cmd = [sys.executable, "-m", "layers.cli", "experiment", "waiter", "--controllers", "fpomdp", "--minutes",
           str(minutes), "--seeds", str(seeds), "--record", str(out), "--out", str(out / "experiment"),
           "--no-progress"]
    print(f"recording: {' '.join(cmd[2:])}", flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return sorted(out.glob("*.mcap"))


def score(path: Path, scenario: Path, mode: str) -> dict:
    """The belief score of ``mode``'s filter built from ``scenario`` on ``path``'s measurements."""
    namespace, rows = read_recording(path)
    ff = features_mod.build(kb.load(scenario))
    outputs = check.recompute_filter(rows, filter_node.build_node(scenario, mode), namespace)
    tr = trace_mod.from_rows((r for r in rows if r[1] not in FILTER_KEYS), keys=trace_mod.BELIEF_KEYS)
    for key, msg in outputs:
        tr.add(key, msg)
    for name in ("beliefs", "features"):
        getattr(tr, name).sort(key=lambda m: m.stamp_ns)
    return score_beliefs(tr, ff).summary()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recordings", nargs="*", type=Path)
    ap.add_argument("--kb", type=Path, action="append", metavar="DIR",
                    help="a scenario directory whose filter to run (repeatable; default: the shipped waiter)")
    ap.add_argument("--modes", default="fpomdp,pomdp", help="filter modes (default fpomdp,pomdp)")
    ap.add_argument("--minutes", type=float, default=10.0, help="simulated minutes per recorded run (default 10)")
    ap.add_argument("--seeds", type=int, default=4, help="runs to record when none is given (default 4)")
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="write the recorded runs to DIR (kept)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the replayed filters log every staleness change
    scenarios = args.kb or [kb.find("waiter")]
    modes = args.modes.split(",")
    with tempfile.TemporaryDirectory(prefix="filter-sim-") as tmp:
        out = args.keep or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        paths = args.recordings or record(args.minutes, args.seeds, out)
        results = [{"recording": str(p), "kb": str(s), "mode": m, **score(p, s, m)}
                   for p in paths for s in scenarios for m in modes]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"{len(paths)} recording(s); mean over them, then each")
    head = f"{'kb':28s} {'mode':7s} " + " ".join(f"{m:>15s}" for m in METRICS) + "   feature log loss"
    print(head)
    for s in scenarios:
        for m in modes:
            rs = [r for r in results if r["kb"] == str(s) and r["mode"] == m]
            cells = [np.mean([r[k] for r in rs if r[k] is not None]) for k in METRICS]
            feats = {f: np.mean([r["features"][f]["log_loss"] for r in rs]) for f in rs[0]["features"]}
            print(f"{str(s)[-28:]:28s} {m:7s} " + " ".join(f"{c:15.3f}" for c in cells) + "   "
                  + ", ".join(f"{f} {v:.3f}" for f, v in feats.items()))
    for r in results:
        print(f"  {Path(r['recording']).name:24s} {r['kb'][-20:]:20s} {r['mode']:7s} "
              + " ".join(f"{r[k]:.3f}" if r[k] is not None else "  -  " for k in METRICS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
