"""Time the Monte-Carlo evaluator: 5,000 runs x 100 steps on Hallway2 (92 states, 5 actions, 17 obs).

Uses /work/shared/pomdp-benchmarks/Hallway2.pomdp when the Cassandra reader
(layers.pomdp.cassandra.read) and the file are available, otherwise a random model of the same
sizes and sparsity. Optionally (``--rocksample``) also 1,000 x 100 on sparse RockSample_7_8.
The policy is a random alpha-vector policy (64 vectors), so every step does real belief work.

    /work/venv/bin/python benchmarks/evaluate.py [--runs 5000] [--horizon 100] [--rocksample]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from layers.pomdp.model import Pomdp
from layers.pomdp.policy import AlphaPolicy
from layers.pomdp.simulate import evaluate

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "pomdp-benchmarks"


def random_model(n_s: int, n_a: int, n_o: int, per_row: int, rng: np.random.Generator) -> Pomdp:
    """A random dense model with ``per_row`` successors per (a, s), like a grid world."""
    T = np.zeros((n_a, n_s, n_s))
    for a in range(n_a):
        for s in range(n_s):
            nxt = rng.choice(n_s, size=per_row, replace=False)
            T[a, s, nxt] = rng.dirichlet(np.ones(per_row))
    Z = rng.dirichlet(np.ones(n_o) * 0.3, size=(n_a, n_s))
    Z = Z / Z.sum(axis=2, keepdims=True)
    R = rng.normal(size=(n_a, n_s))
    return Pomdp(
        states=[f"s{i}" for i in range(n_s)], actions=[f"a{i}" for i in range(n_a)],
        observations=[f"o{i}" for i in range(n_o)], T=T, Z=Z, R=R, discount=0.95,
        initial=np.full(n_s, 1.0 / n_s), name=f"random-{n_s}",
    )


def load(name: str) -> Pomdp | None:
    path = SHARED / name
    try:
        from layers.pomdp import cassandra  # written by another helper; may not exist yet
    except ImportError:
        return None
    return cassandra.read(path) if path.is_file() else None


def bench(m: Pomdp, runs: int, horizon: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    policy = AlphaPolicy(rng.normal(size=(64, m.n_states)), rng.integers(0, m.n_actions, 64))
    start = time.perf_counter()
    result = evaluate(m, policy, runs=runs, horizon=horizon, rng=np.random.default_rng(seed))
    elapsed = time.perf_counter() - start
    kind = "sparse" if m.sparse else "dense"
    print(f"{m.name} ({m.n_states} states, {kind}): {runs} runs x {horizon} steps in {elapsed:.2f} s -> {result}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5000)
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rocksample", action="store_true", help="also 1,000 runs on RockSample_7_8 (needs the reader)")
    args = ap.parse_args()
    m = load("Hallway2.pomdp")
    if m is None:
        print("Cassandra reader or Hallway2.pomdp not available: using a random model of Hallway2's sizes")
        m = random_model(92, 5, 17, 4, np.random.default_rng(args.seed))
    bench(m, args.runs, args.horizon, args.seed)
    bench(m.to_sparse(), args.runs, args.horizon, args.seed)
    if args.rocksample:
        rs = load("RockSample_7_8.pomdp")
        if rs is None:
            print("RockSample_7_8: Cassandra reader or file not available; skipped")
        else:
            bench(rs.to_sparse(), 1000, args.horizon, args.seed)


if __name__ == "__main__":
    main()
