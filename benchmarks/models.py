"""Read every shared benchmark model and solve it with QMDP; print a table (not a test).

    python benchmarks/models.py [DIR] [--only NAME ...]

For each file, in a fresh subprocess (so that peak memory is that file's own): parse time,
storage (dense/sparse), peak resident memory, QMDP time and QMDP value at the initial belief.
A file the reader refuses is listed with the first line of its error.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "pomdp-benchmarks"

CHILD = r"""
import json, resource, sys, time
from layers.pomdp import cassandra, mdp
from layers.pomdp.anytime import Stop
t0 = time.perf_counter()
try:
    m = cassandra.read(sys.argv[1])
except ValueError as exc:
    print(json.dumps({"error": str(exc).splitlines()[0]}))
    sys.exit(0)
t1 = time.perf_counter()
horizon = 100 if m.discount >= 1.0 else None  # undiscounted: a 100-step value
p = mdp.qmdp(m, Stop(precision=1e-6, max_iterations=horizon))
t2 = time.perf_counter()
print(json.dumps({
    "S": m.n_states, "A": m.n_actions, "O": m.n_observations, "sparse": m.sparse,
    "parse_s": t1 - t0, "qmdp_s": t2 - t1, "qmdp": p.value(m.initial),
    "converged": p.meta.get("converged"), "horizon": horizon,
    "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
}))
"""


def run_one(path: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["crashed"])[-1]}
    return json.loads(out.stdout)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--only", nargs="*", default=None, help="file names to run")
    args = ap.parse_args()
    files = sorted(p for p in args.dir.rglob("*") if p.suffix.lower() == ".pomdp")
    if args.only:
        files = [p for p in files if p.name in args.only]
    print(f"{'file':48} {'|S|':>6} {'|A|':>4} {'|O|':>4} {'store':>6} {'parse s':>8} {'peak MB':>8} {'QMDP s':>8} {'QMDP V(b0)':>12}")
    for p in files:
        r = run_one(p)
        name = p.relative_to(args.dir).as_posix()
        if "error" in r:
            print(f"{name:48} refused: {r['error']}")
            continue
        flag = f" ({r['horizon']}-step value: discount 1)" if r.get("horizon") else (
            "" if r["converged"] in (None, True) else " (not converged)")
        print(f"{name:48} {r['S']:>6} {r['A']:>4} {r['O']:>4} {'sparse' if r['sparse'] else 'dense':>6} "
              f"{r['parse_s']:>8.3f} {r['rss_mb']:>8.0f} {r['qmdp_s']:>8.3f} {r['qmdp']:>12.6g}{flag}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
