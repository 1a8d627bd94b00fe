"""How well the simulated recognisers hear and see, per world and per robot location (printed).

    python benchmarks/recognizers.py [--scenario waiter] [--samples 40000] [--seed 0] [--json]

For each world variant of the scenario (kb world.toml) and each navigation node, the top-1
accuracy of the speech and activity recognisers (the most likely label is the true one), with
true labels drawn uniformly and the ambient noise / occlusion drawn from their processes'
stationary law (an Ornstein-Uhlenbeck process at rest: N(mean, sigma^2 / (2 theta)), clipped to
[0, 1]); the distance is from the node to the person's spot. These are the figures world.toml
cites for its recogniser numbers, and those the robot's model (model.toml p_hear_*, p_see_*)
should be compared with.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from layers import kb
from sim.recognizer import activity_features, activity_recognizer, speech_features, speech_recognizer
from sim.scenario import layout_for
from sim.worlds import names, world_for


def stationary(proc, n: int, rng: np.random.Generator) -> np.ndarray:
    sd = proc.sigma / math.sqrt(2.0 * proc.theta)
    return np.clip(proc.mu + sd * rng.standard_normal(n), 0.0, 1.0)


def top1(rec, features: np.ndarray, rng: np.random.Generator) -> float:
    true = rng.integers(len(rec.labels), size=len(features))
    post = rec.recognize_many(true, features, rng)
    return float(np.mean(post.argmax(axis=1) == true))


def measure(scenario: str, samples: int, seed: int) -> dict:
    sc = kb.load(kb.find(scenario))
    layout = layout_for(sc)
    px, py = layout.person_spot
    out: dict = {}
    for w in names(sc):
        spec = world_for(sc, w)
        rng = np.random.default_rng(seed)
        speech, activity = speech_recognizer(accuracy=spec.speech), activity_recognizer(accuracy=spec.activity)
        rows = {}
        for node, n in layout.nodes.items():
            d = math.hypot(n.x_m - px, n.y_m - py)
            noise = stationary(spec.noise, samples, rng)
            occl = stationary(spec.occlusion, samples, rng)
            fs = np.stack([speech_features(d, x) for x in noise])
            fa = np.stack([activity_features(d, x) for x in occl])
            rows[node] = {"distance_m": round(d, 2), "speech": top1(speech, fs, rng),
                          "activity": top1(activity, fa, rng)}
        out[w] = rows
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="waiter")
    ap.add_argument("--samples", type=int, default=40000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = measure(args.scenario, args.samples, args.seed)
    if args.json:
        print(json.dumps(res))
        return
    print(f"top-1 accuracy of the simulated recognisers ({args.samples} samples per cell, seed {args.seed})")
    print(f"{'world':10s} {'node':8s} {'distance':>9s} {'speech':>7s} {'activity':>9s}")
    for w, rows in res.items():
        for node, r in rows.items():
            print(f"{w:10s} {node:8s} {r['distance_m']:8.2f}m {r['speech']:7.3f} {r['activity']:9.3f}")


if __name__ == "__main__":
    main()
