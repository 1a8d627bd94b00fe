"""Cost of one full filter update for a waiter-like setup (printed, not asserted).

    python benchmarks/filter.py [--updates 10000] [--seed 0] [--rho 0.3] [--json]

One update = region occupation (6 location categories in 10 cells, plus elsewhere), a
dialogue HMM update (6 states, 8 robot acts, 8 human acts), an activity HMM update
(5 states), a holding prediction and wrench update, and the fusion into 28 states.
Inputs are drawn in advance from a seeded generator, so that only the filter is timed.
Prints the median and 99th percentile per update and per stage, in microseconds, and the
cost of scipy's ``multivariate_normal.cdf`` for the same rectangles, for comparison.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from layers.filter import holding
from layers.filter.fusion import Fusion, fuse
from layers.filter.hmm import Hmm
from layers.filter.hmm import update as hmm_update
from layers.filter.region import RegionMap, occupancy

REGIONS = {  # a small restaurant, metres
    "table_A": [(1.0, 2.0, 1.0, 2.0), (2.0, 2.5, 1.0, 1.5)],
    "table_B": [(1.0, 2.0, 3.0, 4.0), (2.0, 2.5, 3.5, 4.0)],
    "bar": [(-1.0, 0.0, 0.0, 3.0), (0.0, 0.5, 2.5, 3.0)],
    "kitchen": [(-3.0, -1.0, 0.0, 2.0)],
    "door": [(3.0, 4.0, -1.0, 0.0)],
    "corridor": [(0.5, 3.0, -1.0, 0.5), (-1.0, 0.5, -1.0, 0.0)],
}


def _stochastic(rng: np.random.Generator, shape: tuple[int, ...], axis: int) -> np.ndarray:
    a = rng.random(shape) + 0.05
    return a / a.sum(axis=axis, keepdims=True)


def build(rng: np.random.Generator):
    regions = RegionMap.from_regions(REGIONS, elsewhere=True)
    dialogue = Hmm("dialogue", ("none", "wants_coffee", "wants_tea", "wants_bill", "done", "confused"),
                   ("idle", "greet", "ask_order", "confirm", "offer_coffee", "offer_tea", "bye", "sorry"),
                   ("silence", "hello", "coffee", "tea", "bill", "yes", "no", "bye"),
                   _stochastic(rng, (8, 6, 6), 2), _stochastic(rng, (8, 6), 0))
    activity = Hmm("activity", ("sitting", "waving", "eating", "leaving", "absent"),
                   ("idle", "approach", "serve", "leave"),
                   ("sitting", "waving", "eating", "leaving", "absent"),
                   _stochastic(rng, (4, 5, 5), 2), _stochastic(rng, (5, 5), 0))
    hold = holding.HoldingModel()
    features = {"location": list(regions.names), "dialogue": list(dialogue.states),
                "activity": list(activity.states), "holding": list(hold.categories)}
    states = {}
    for place in ("table_A", "table_B", "bar", "kitchen"):  # 4 places x 7 = 28 states
        for held in ("held", "empty"):
            for intent in (["none", "done"], ["wants_coffee", "wants_tea"], ["wants_bill", "confused"]):
                if len(states) < 28:
                    states[f"{place}_{held}_{intent[0]}"] = {"location": [place], "holding": [held],
                                                             "dialogue": intent}
        states[f"{place}_leaving"] = {"location": [place], "activity": ["leaving", "absent"]}
    states = dict(list(states.items())[:27])
    states["other"] = {"location": ["door", "corridor", "elsewhere"]}
    return regions, dialogue, activity, hold, Fusion.from_names(features, states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rho", type=float, default=0.3, help="x-y correlation of the localisation")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    regions, dialogue, activity, hold, fu = build(rng)
    n = args.updates
    means = np.column_stack([rng.uniform(-2, 3, n), rng.uniform(-1, 4, n), rng.uniform(-3, 3, n)])
    sx, sy = rng.uniform(0.05, 0.5, n), rng.uniform(0.05, 0.5, n)
    covs = np.zeros((n, 3, 3))
    covs[:, 0, 0], covs[:, 1, 1], covs[:, 2, 2] = sx**2, sy**2, 0.1
    covs[:, 0, 1] = covs[:, 1, 0] = args.rho * sx * sy
    speech = rng.dirichlet(np.full(8, 0.5), n)
    gestures = rng.dirichlet(np.full(5, 0.5), n)
    said = rng.integers(0, 8, n)
    did = rng.integers(0, 4, n)
    wrenches = rng.normal([0, 0, -1.5, 0, 0, 0], 1.0, (n, 6))

    f_d, f_a, f_h = dialogue.initial, activity.initial, hold.initial
    stages = np.zeros((n, 5))
    for i in range(n):
        t0 = time.perf_counter_ns()
        loc = occupancy(regions, means[i], covs[i])
        t1 = time.perf_counter_ns()
        f_d = hmm_update(dialogue, f_d, int(said[i]), speech[i])
        t2 = time.perf_counter_ns()
        f_a = hmm_update(activity, f_a, int(did[i]), gestures[i])
        t3 = time.perf_counter_ns()
        f_h = holding.update_wrench(hold, holding.predict(hold, f_h), wrenches[i])
        t4 = time.perf_counter_ns()
        fuse(fu, [loc, f_d, f_a, f_h])
        t5 = time.perf_counter_ns()
        stages[i] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    total = stages.sum(axis=1) / 1e3
    per = stages / 1e3
    result = {
        "updates": n, "rho": args.rho, "cells": len(regions.cells), "location_categories": len(regions.names),
        "states": len(fu.states),
        "total_us": {"median": float(np.median(total)), "p99": float(np.percentile(total, 99))},
        "stages_median_us": dict(zip(("region", "dialogue", "activity", "holding", "fusion"),
                                     (float(v) for v in np.median(per, axis=0)))),
    }
    from scipy.stats import multivariate_normal  # only for the comparison

    k = min(n, 200)
    t0 = time.perf_counter_ns()
    for i in range(k):
        mvn = multivariate_normal(means[i, :2], covs[i, :2, :2])
        for c in regions.cells:
            mvn.cdf([c[1], c[3]], lower_limit=[c[0], c[2]])
    result["scipy_region_us"] = (time.perf_counter_ns() - t0) / k / 1e3
    if args.json:
        print(json.dumps(result))
        return
    print(f"{n} updates, {result['cells']} cells / {result['location_categories']} location categories, "
          f"{result['states']} states, rho = {args.rho}")
    print(f"  full update   median {result['total_us']['median']:7.1f} us   p99 {result['total_us']['p99']:7.1f} us")
    for name, v in result["stages_median_us"].items():
        print(f"  {name:12s}  median {v:7.1f} us")
    print(f"  (scipy multivariate_normal.cdf for the same {result['cells']} rectangles: "
          f"{result['scipy_region_us']:.0f} us)")


if __name__ == "__main__":
    main()
