"""The real recogniser against the simulated one: accuracy and confidence by distance and noise.

For each (distance, ambient noise) cell, ``--n`` answers (labels uniform over the spoken labels:
what the speech node decodes; each by a new person, so a new voice) go the node's whole way
(sim/sphinx_node.py: synthesis, cafeteria noise at the SNR of the cell and the speaker, decoding,
the kb's calibration). Printed per cell, for the sphinx backend: the expected SNR, top-label
accuracy, mean top confidence, mean probability of the truth and the share of rejections (top
label silence); beside them, the calibrated model's (sim/recognizer.py, 20000 draws) accuracy,
confidence and mean accuracy parameter q, with the world's accuracy numbers (kb/waiter/world.toml). Also the least-squares fit of the calibrated model's
accuracy parameters (bias, distance and noise weights of ``Accuracy``) that would reproduce the
measured accuracy: the numbers for a world whose simulated recogniser matches PocketSphinx.

    python benchmarks/speech_conditions.py            # 18 cells x 60 answers: a few minutes
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

REPO = Path(__file__).resolve().parents[1]

from layers.kb import find, load
from sim.recognizer import speech_features, speech_recognizer
from sim.sphinx import config_for
from sim.sphinx_node import SphinxListener
from sim.worlds import world_for

DISTANCES = (1.0, 1.3, 2.0, 3.0, 4.0, 5.0)
"""From beside the person to the far table (the waiting spot is 1.3 m from the person, the
counter 3.9 m, table A 4.3 m, table B 5.1 m: sim/layout.py)."""
NOISES = (0.1, 0.3, 0.6)
"""A quiet cafeteria, the ambient process's mean (sim/ambient.py), a loud one."""


def model_cell(accuracy, distance: float, noise: float, rng: np.random.Generator,
               n: int = 20000) -> tuple[float, float, float]:
    rec = speech_recognizer(None, accuracy)
    spoken = [i for i, x in enumerate(rec.labels) if x != "silence"]
    true = rng.choice(spoken, n)
    f = np.tile(speech_features(distance, noise), (n, 1))
    q = rec.accuracy.draw(f, rng)
    post = rec.posterior(rec.emit(true, q, rng), q)
    return float(np.mean(post.argmax(1) == true)), float(post.max(1).mean()), float(q.mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=60, help="answers per cell (default %(default)s)")
    ap.add_argument("--seed", type=int, default=23)
    ap.add_argument("--world", default=None, help="the world variant whose calibrated model is compared (default: its default)")
    ap.add_argument("--png", type=Path, default=REPO / "benchmarks" / "figures" / "speech_conditions.png")
    args = ap.parse_args()
    scenario = load(find("waiter"))
    config = config_for(scenario)
    world = world_for(scenario, args.world)
    labels = config.vocabulary.labels
    spoken = [x for x in labels if x != "silence"]
    rng = np.random.default_rng(args.seed)
    listener = SphinxListener.factory(config, args.seed)(rng)
    rows = []
    episode = 0
    for noise in NOISES:
        for d in DISTANCES:
            acc, conf, ptrue, rej = [], [], [], []
            for _ in range(args.n):
                episode += 1
                true = spoken[int(rng.integers(len(spoken)))]
                heard = listener.hear(true, d, noise, episode)
                top = next(iter(heard))
                acc.append(top == true)
                conf.append(heard[top])
                ptrue.append(heard[true])
                rej.append(top == "silence")
            m = model_cell(world.speech, d, noise, rng)
            rows.append((d, noise, config.acoustics.snr_db(d, noise), np.mean(acc), np.mean(conf), np.mean(ptrue),
                         np.mean(rej), *m))
            print(f"  noise {noise:.1f} distance {d:.1f} m done", file=sys.stderr)
    R = np.array(rows)
    print(f"\nsphinx backend ({args.n} answers per cell, labels uniform over {spoken}) beside the calibrated model")
    print(f"{'noise':>5s} {'dist m':>6s} {'SNR dB':>6s} | {'sphinx acc':>10s} {'conf':>5s} {'P(true)':>7s} "
          f"{'reject':>6s} | {'model acc':>9s} {'conf':>5s} {'mean q':>6s}")
    for r in R:
        print(f"{r[1]:5.1f} {r[0]:6.1f} {r[2]:+6.1f} | {r[3]:10.3f} {r[4]:5.3f} {r[5]:7.3f} {r[6]:6.3f} | "
              f"{r[7]:9.3f} {r[8]:5.3f} {r[9]:6.3f}")

    # the classic POMDP's static accuracies (kb/waiter/model.toml) against sphinx's, with the
    # ambient noise drawn from the simulator's own process (sim/ambient.py, 30 s apart)
    params = scenario.params
    amb, noise_rng = world.ambient(), np.random.default_rng(args.seed + 1)
    print(f"\nat the kb's places, ambient noise from the world's process, world '{world.name}' ({args.n * 3} answers each):")
    for name, ds, p in (("near (the waiting spot, 1.3 m)", (1.3,), params.get("p_hear_near")),
                        ("far (counter 3.9 m, table A 4.3 m, B 5.1 m)", (3.9, 4.3, 5.1), params.get("p_hear_far"))):
        right = []
        for i in range(args.n * 3):
            for _ in range(600):
                amb.step(0.05, noise_rng)
            true = spoken[int(rng.integers(len(spoken)))]
            episode += 1
            heard = listener.hear(true, ds[i % len(ds)], amb.noise, episode)
            right.append(next(iter(heard)) == true)
        print(f"  {name:44s}: sphinx top label right {np.mean(right):.3f} (+-{np.std(right) / np.sqrt(len(right)):.3f}); "
              f"the kb's static p_hear: {p}")

    acc0 = world.speech
    feats = R[:, :2]

    def residual(x):
        a = dataclasses.replace(acc0, bias=x[0], weights=(x[1], x[2]), sigma=0.0)
        return a.draw(feats, np.random.default_rng(0)) - R[:, 3]

    fit = least_squares(residual, [acc0.bias, *acc0.weights]).x
    print(f"\nthe calibrated model's accuracy q = {acc0.q_min} + {acc0.q_max - acc0.q_min:.2f} sigmoid(b + w_d d + w_n n):")
    print(f"  world '{world.name}' (kb/waiter/world.toml): b = {acc0.bias:+.2f}, w_d = {acc0.weights[0]:+.2f} /m, "
          f"w_n = {acc0.weights[1]:+.2f} (sigma {acc0.sigma})")
    print(f"  matching sphinx's accuracy:             b = {fit[0]:+.2f}, w_d = {fit[1]:+.2f} /m, w_n = {fit[2]:+.2f} "
          f"(least squares on the {len(R)} cells, sigma 0; rms error {np.sqrt(np.mean(residual(fit) ** 2)):.3f})")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for k, noise in enumerate(NOISES):
        m = R[:, 1] == noise
        c = f"C{k}"
        axes[0].plot(R[m, 0], R[m, 3], "o-", color=c, label=f"sphinx, noise {noise:g}")
        axes[0].plot(R[m, 0], R[m, 7], "s--", color=c, alpha=0.6, label=f"model, noise {noise:g}")
        axes[1].plot(R[m, 0], R[m, 4], "o-", color=c)
        axes[1].plot(R[m, 0], R[m, 8], "s--", color=c, alpha=0.6)
    axes[0].set(xlabel="distance to the person (m)", ylabel="top label right", title="accuracy", ylim=(0, 1))
    axes[1].set(xlabel="distance to the person (m)", ylabel="mean top confidence", title="confidence")
    axes[1].yaxis.set_tick_params(labelleft=True)
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("PocketSphinx (solid) and the calibrated model (dashed) by distance and ambient noise")
    fig.tight_layout()
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=110)
    print(f"\nwrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
