"""fpomdp against the classic pomdp belief on simulator runs: log loss on the true state (printed).

    python benchmarks/filter_sim.py [RECORDING.mcap ...] [--minutes 3] [--seeds 0 1 2] [--keep DIR] [--json]

Seed 001's argument, measured on the running system rather than on a generated world: the
recogniser reports carry their own, varying uncertainty, which the fused feature filters use
and the classic POMDP (most likely label, static model, one Bayes step per decision) throws
away. With no recording given, the script first records ``layers launch waiter --controller
fpomdp --rate max`` runs (one per seed, ``--minutes`` of simulated time each) into a temporary
directory (or ``--keep DIR``).

For each recording, the filter's recorded inputs are replayed (as ``layers replay --check``
does) into a fresh filter in ``fpomdp`` and in ``pomdp`` mode; the true state of each tick is
rebuilt from ``sim/truth/*`` (the region the true pose is in, whether the robot holds a cup,
the person's intent, their gesture: :func:`sim.scenario.true_categories`) and located among
the kb's states (ticks whose true combination is no kb state, e.g. excluded by ``[coverage]``,
are counted and left out). Printed per mode: the mean log loss ``-ln b(s_true)`` in nats over
every tick and over the ticks the robot decided at (the recorded decisions' belief stamps),
with its 95 % interval over ticks; how often the true state was the belief's most likely; how
often ``b(s_true)`` was below 1e-6 (the log loss is capped there, at 13.8 nats); and, for
``fpomdp``, each feature filter's log loss and top-1 rate against its true category.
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
from layers.filter import features as features_mod
from layers.filter import node as filter_node
from layers.filter.fusion import fuse
from layers.runtime import check
from layers.transport import codec
from layers.transport.messages import Decision, TruthCup, TruthGesture, TruthIntent, TruthRobotPose
from layers.transport.recording import read_recording
from sim.scenario import true_categories

FLOOR = 1e-6
MODES = ("fpomdp", "pomdp")


def record(minutes: float, seed: int, out: Path) -> Path:
    path = out / f"filter-sim-seed{seed}.mcap"
    cmd = [sys.executable, "-m", "layers.cli", "launch", "waiter", "--controller", "fpomdp", "--minutes", str(minutes),
           "--rate", "max", "--seed", str(seed), "--record", str(path)]
    print(f"recording: {' '.join(cmd[2:])}", flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return path


def true_states(rows, ff, location_of, cats_out: dict | None = None) -> dict[int, int | None]:
    """Tick stamp -> index of the true kb state (None: the true combination is no kb state);
    ``cats_out`` (if given) gets each stamp's true category per feature."""
    held: dict[str, bool] = {}
    intent, gesture = "absent", "leave"
    out: dict[int, int | None] = {}
    for _, key, data in sorted(rows, key=lambda r: (codec.decode(r[2], _KIND[r[1]]).stamp_ns if r[1] in _KIND else 0)):
        if key not in _KIND:
            continue
        m = codec.decode(data, _KIND[key])
        if key == "sim/truth/cup":
            held[m.cup] = m.held_by == "robot"
        elif key == "sim/truth/intent":
            intent = m.intent
        elif key == "sim/truth/gesture":
            gesture = m.gesture
        elif key == "sim/truth/robot_pose":
            cats = true_categories(location=location_of(m.x_m, m.y_m), holding=any(held.values()),
                                   intent=intent, gesture=gesture)
            if cats_out is not None:
                cats_out[m.stamp_ns] = cats
            onehot = [np.array([1.0 if c == cats[f] else 0.0 for c in ff.categories[i]])
                      for i, f in enumerate(ff.features)]
            try:
                b = fuse(ff.fusion, onehot)
            except ValueError:       # no kb state has this combination
                out[m.stamp_ns] = None
                continue
            out[m.stamp_ns] = int(np.argmax(b))
    return out


_KIND = {"sim/truth/cup": TruthCup, "sim/truth/intent": TruthIntent, "sim/truth/gesture": TruthGesture,
         "sim/truth/robot_pose": TruthRobotPose}


def location_finder(ff):
    """(x, y) -> the location category whose cells hold the point (a tiny covariance)."""
    names = ff.categories[ff.index(ff.location.feature)]
    tiny = np.diag([1e-8, 1e-8, 1e-8])
    from layers.filter.region import occupancy

    def find(x: float, y: float) -> str:
        p = np.zeros(len(names))
        np.add.at(p, ff.location.category_index, occupancy(ff.location.regions, np.array([x, y, 0.0]), tiny))
        return names[int(np.argmax(p))]

    return find


def score(path: Path) -> dict:
    namespace, rows = read_recording(path)
    sc = kb.load(kb.find("waiter"))
    ff = features_mod.build(sc)
    cats: dict[int, dict[str, str]] = {}
    truth = true_states(rows, ff, location_finder(ff), cats)
    decided = sorted({codec.decode(d, Decision).belief_stamp_ns for _, k, d in rows if k == "reasoner/decision"})
    out = {"recording": str(path), "ticks": len(truth), "no_kb_state": sum(v is None for v in truth.values()),
           "decisions": len(decided)}
    for mode in MODES:
        outputs = check.recompute_filter(rows, filter_node.build_node(sc.root, mode), namespace)
        beliefs = {m.stamp_ns: np.asarray(m.probs) for k, m in outputs if k == "filter/belief"}
        if mode == "fpomdp":  # each feature filter against its true category, every tick
            feats = {m.stamp_ns: m.features for k, m in outputs if k == "filter/features"}
            for f in ff.features:
                p = np.array([feats[t][f][cats[t][f]] for t in sorted(cats) if t in feats])
                top = np.array([max(feats[t][f], key=feats[t][f].get) == cats[t][f] for t in sorted(cats) if t in feats])
                out[f"feature_{f}"] = {"log_loss": float(-np.log(np.clip(p, FLOOR, 1.0)).mean()),
                                       "top1": float(top.mean())}
        for name, stamps in (("all", sorted(truth)), ("decisions", decided)):
            pairs = [(beliefs[t], truth[t]) for t in stamps if truth.get(t) is not None and t in beliefs]
            p = np.array([b[s] for b, s in pairs])
            loss = -np.log(np.clip(p, FLOOR, 1.0))
            top = np.array([int(np.argmax(b)) == s for b, s in pairs])
            out[f"{mode}_{name}"] = {"n": len(pairs), "log_loss": float(loss.mean()),
                                     "ci95": float(1.96 * loss.std(ddof=1) / np.sqrt(len(loss))) if len(loss) > 1 else 0.0,
                                     "top1": float(top.mean()), "below_floor": int((p < FLOOR).sum())}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recordings", nargs="*", type=Path)
    ap.add_argument("--minutes", type=float, default=3.0, help="simulated minutes per recorded run (default 3)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--keep", type=Path, default=None, metavar="DIR", help="write the recorded runs to DIR (kept)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the replayed filters log every staleness change
    with tempfile.TemporaryDirectory(prefix="filter-sim-") as tmp:
        out = args.keep or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        paths = args.recordings or [record(args.minutes, s, out) for s in args.seeds]
        results = [score(p) for p in paths]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for r in results:
        print(f"\n{r['recording']}: {r['ticks']} ticks ({r['no_kb_state']} whose truth is no kb state), "
              f"{r['decisions']} decisions")
        for name in ("all", "decisions"):
            for mode in MODES:
                s = r[f"{mode}_{name}"]
                print(f"  {name:9s} {mode:6s}  n {s['n']:5d}  log loss {s['log_loss']:.3f} +- {s['ci95']:.3f} nats  "
                      f"top-1 {s['top1']:.1%}  b(true) < 1e-6: {s['below_floor']}")
        print("  fpomdp feature filters, every tick: " + ", ".join(
            f"{f} {r['feature_' + f]['log_loss']:.3f} nats / top-1 {r['feature_' + f]['top1']:.1%}"
            for f in ("location", "holding", "dialogue", "activity")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
