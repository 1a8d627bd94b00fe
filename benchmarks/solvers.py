"""Point-based solvers against SARSOP's published figures (printed, not asserted).

    python benchmarks/solvers.py [--solvers hybrid,sarsop] [--problems Hallway,RockSample_4_4]
                                 [--limits 1,10,60] [--runs 1000] [--horizon 100] [--seed 0] [--json]

For each problem of /work/shared/pomdp-benchmarks/REFERENCE.md (``--problems`` picks by file
stem, e.g. ``tiger.95``), each solver (default: the default solver, ``hybrid``) and each time
limit, one solve at a time: the lower and upper bounds at b_0, the number of vectors and beliefs,
the solver's wall time (everything after the file is read: building the matrices and the initial
bounds count), the time to read the file, and, unless ``--runs 0``, the mean discounted reward of
the policy over ``--runs`` simulated runs of ``--horizon`` steps with its 95% half-width (as
REFERENCE.md's ``pomdpsim`` column: 1,000 runs of 100 steps). The reference columns are SARSOP's
lower bound at the same time limit and at 60 s (REFERENCE.md); ``gap60`` is
(SARSOP LB@60 s − ours) / |SARSOP LB@60 s|.

At the end, for each solver, the side-by-side table: ours (LB, UB) at each limit beside SARSOP's
LB at 1, 10 and 60 s and UB at 60 s, our lower bound marked ``+`` above SARSOP's at that limit,
``=`` equal to its six printed digits, ``-`` below, and the UB gap (ours − SARSOP's) / |SARSOP's| at 60 s (the target: within 2 %).

BLAS runs single-threaded (set below before numpy loads): the backups multiply small matrices,
for which OpenBLAS's threads cost more than they give on a shared 2-core machine.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import time  # noqa: E402

from layers.pomdp import cassandra, hsvi, hybrid, pbvi, perseus, sarsop  # noqa: E402
from layers.pomdp.anytime import Stop  # noqa: E402
from layers.pomdp.simulate import evaluate  # noqa: E402

BENCHMARKS = Path(__file__).resolve().parents[1].parent / "shared" / "pomdp-benchmarks"
PROBLEMS = ["tiger.95.POMDP", "4x3.95.POMDP", "cheese.95.POMDP", "shuttle.95.POMDP", "network.pomdp",
            "Hallway.pomdp", "Hallway2.pomdp", "TagAvoid.pomdp", "RockSample_4_4.pomdp", "RockSample_5_5.pomdp",
            "RockSample_5_7.pomdp", "RockSample_7_8.pomdp"]
SOLVERS = {"hybrid": hybrid, "pbvi": pbvi, "perseus": perseus, "hsvi": hsvi, "sarsop": sarsop}


def reference(path: Path) -> dict[str, dict]:
    """SARSOP's figures from REFERENCE.md: {file: {1: lb, 10: lb, 60: lb, "ub": ub, "sim": text}}."""
    out: dict[str, dict] = {}
    if not path.is_file():
        return out
    number = re.compile(r"-?\d+(\.\d+)?")
    for line in path.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 9 or not cells[0].lower().endswith("pomdp"):
            continue
        first = number.match(cells[4])
        lb = {t: (float(number.match(c).group()) if number.match(c) else None) for t, c in zip((1, 10, 60), cells[4:7])}
        if "conv." in cells[4] and first:  # converged within the first second: the same at every limit
            lb = {t: float(first.group()) for t in (1, 10, 60)}
        ub = number.match(cells[7])
        out[cells[0]] = {**lb, "ub": float(ub.group()) if ub else None, "sim": cells[8]}
    return out


def pick(names: str | None, choices: list[str], kind: str) -> list[str]:
    if not names:
        return choices
    picked = []
    for n in names.split(","):
        hit = [c for c in choices if c == n or c.rsplit(".", 1)[0] == n]
        if not hit:
            sys.exit(f"unknown {kind} '{n}'; expected one of {', '.join(c.rsplit('.', 1)[0] for c in choices)}")
        picked += hit
    return picked


def run_one(m, name: str, limit: float, args) -> dict:
    start = time.perf_counter()
    s = SOLVERS[name].solve(m, Stop(limit, args.precision), rng=np.random.default_rng(args.seed))
    wall = time.perf_counter() - start
    mean = ci = None
    if args.runs >= 2:
        ev = evaluate(m, s.policy, runs=args.runs, horizon=args.horizon, rng=np.random.default_rng(args.seed + 1))
        mean, ci = ev.mean, ev.ci95
    meta = s.policy.meta
    return {"solver": name, "limit_s": limit, "lower": s.lower, "upper": s.upper, "vectors": len(s.policy),
            "beliefs": meta["beliefs"], "iterations": meta["iterations"], "time_s": wall,
            "eval_mean": mean, "eval_ci95": ci}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--solvers", default="hybrid", help=f"comma-separated, of {', '.join(SOLVERS)} (default hybrid)")
    ap.add_argument("--problems", help="comma-separated file stems (default: the twelve of the issue)")
    ap.add_argument("--limits", default="1,10,60", help="comma-separated time limits in seconds")
    ap.add_argument("--precision", type=float, default=1e-3)
    ap.add_argument("--runs", type=int, default=1000, help="simulated runs per policy (0: no simulation)")
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dir", type=Path, default=BENCHMARKS)
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = ap.parse_args(argv)
    if not args.dir.is_dir():
        sys.exit(f"benchmarks not found at {args.dir}")
    ref = reference(args.dir / "REFERENCE.md")
    solvers = pick(args.solvers, list(SOLVERS), "solver")
    problems = pick(args.problems, PROBLEMS, "problem")
    limits = [float(x) for x in args.limits.split(",")]
    rows = []
    head = (f"{'problem':<22} {'solver':<8} {'limit':>5} {'lower':>10} {'upper':>10} {'vectors':>7} {'beliefs':>7} "
            f"{'time':>6} {'read':>5} {'evaluated':>18} {'SARSOP LB@t':>11} {'LB@60':>9} {'gap60':>7}")
    if not args.json:
        print(head)
        print("-" * len(head))
    for file in problems:
        start = time.perf_counter()
        m = cassandra.read(args.dir / file)
        read_s = time.perf_counter() - start
        r = ref.get(file, {})
        for name in solvers:
            for limit in limits:
                row = {"problem": file, **run_one(m, name, limit, args), "read_s": read_s, "load": os.getloadavg()[0]}
                lb_t = r.get(int(limit)) if float(limit).is_integer() else None
                lb60 = r.get(60)
                row["sarsop_lb_t"], row["sarsop_lb_60"] = lb_t, lb60
                row["gap60"] = None if lb60 is None else (lb60 - row["lower"]) / max(abs(lb60), 1e-12)
                rows.append(row)
                if not args.json:
                    up = "-" if row["upper"] is None else f"{row['upper']:.5g}"
                    ev = "-" if row["eval_mean"] is None else f"{row['eval_mean']:.4g} ± {row['eval_ci95']:<6.3g}"
                    print(f"{file:<22} {name:<8} {limit:>5g} {row['lower']:>10.5g} {up:>10} {row['vectors']:>7} "
                          f"{row['beliefs']:>7} {row['time_s']:>6.1f} {read_s:>5.2f} {ev:>18} "
                          f"{'-' if lb_t is None else f'{lb_t:.6g}':>11} {'-' if lb60 is None else f'{lb60:.6g}':>9} "
                          f"{'-' if row['gap60'] is None else format(100 * row['gap60'], '.2f') + '%':>7}", flush=True)
    if args.json:
        print(json.dumps({"rows": rows}, indent=1))
        return
    print("\nbest of our solvers within each limit, against SARSOP's 60 s lower bound:")
    for file in problems:
        for limit in limits:
            mine = [x for x in rows if x["problem"] == file and x["limit_s"] == limit]
            best = max(mine, key=lambda x: x["lower"])
            g = best["gap60"]
            print(f"  {file:<22} {limit:>5g} s  {best['solver']:<8} {best['lower']:.6g}"
                  + ("" if g is None else f"  ({100 * g:+.2f}% below SARSOP@60 s)"))
    for name in solvers:
        side_by_side(name, [x for x in rows if x["solver"] == name], problems, limits, ref)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores "
          f"(highest at the start of a solve: {max(x['load'] for x in rows):.2f})")


def _mark(ours: float, theirs: float) -> str:
    """'+' above SARSOP's figure, '=' equal to its six significant digits (REFERENCE.md prints
    no more), '-' below."""
    if ours > theirs:
        return "+"
    return "=" if float(f"{ours:.6g}") == float(f"{theirs:.6g}") else "-"


def side_by_side(name: str, rows: list[dict], problems: list[str], limits: list[float], ref: dict) -> None:
    """Ours (LB, UB) at each limit beside SARSOP's (REFERENCE.md), marked as :func:`_mark` says."""
    print(f"\n{name} against SARSOP (REFERENCE.md): lower / upper bound at b_0; our LB '+' above SARSOP's, "
          "'=' equal to its 6 digits, '-' below")
    head = f"{'problem':<22}" + "".join(f" | {'SARSOP LB@' + format(t, 'g'):>13} {'ours LB':>10} {'UB':>9}" for t in limits)
    head += f" | {'SARSOP UB@60':>12} {'UB gap':>7}"
    print(head)
    print("-" * len(head))
    for file in problems:
        r = ref.get(file, {})
        line = f"{file:<22}"
        last = None
        for t in limits:
            got = next((x for x in rows if x["problem"] == file and x["limit_s"] == t), None)
            theirs = r.get(int(t)) if float(t).is_integer() else None
            if got is None:
                line += f" | {'':>13} {'':>10} {'':>9}"
                continue
            last = got
            mark = " " if theirs is None else _mark(got["lower"], theirs)
            up = "-" if got["upper"] is None else f"{got['upper']:.5g}"
            line += f" | {'-' if theirs is None else format(theirs, '.6g'):>13} {got['lower']:>9.6g}{mark} {up:>9}"
        ub = r.get("ub")
        gap = "-" if ub is None or last is None or last["upper"] is None or last["limit_s"] != 60 else \
            f"{100 * (last['upper'] - ub) / max(abs(ub), 1e-12):+.1f}%"
        line += f" | {'-' if ub is None else format(ub, '.6g'):>12} {gap:>7}"
        print(line)


if __name__ == "__main__":
    main()
