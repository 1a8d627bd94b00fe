"""Speed of the PocketSphinx speech backend: decoding against real time, and the process's CPU.

1. Decoding: ``--n`` utterances (random speakers, labels and SNRs from -10 to 20 dB), each
   decoded alone on one core; printed: audio seconds per decoding second (the "x real time"
   factor) per utterance, median and 5th percentile (the slow end), and the same for the whole
   path of an utterance (synthesis when not cached, noise, mixing, decoding, calibration).
2. The ``speech`` process at 20 Hz of simulated time: the node (sphinx backend, MemoryBus) fed
   one robot-pose tick every 50 ms of simulated time and an answer every ``--every`` seconds;
   printed: the node's CPU seconds per simulated second (= its share of one core at --rate 1),
   beside the calibrated backend's.

    python benchmarks/speech_speed.py
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from layers.kb import find, load
from layers.transport.bus import MemoryBus
from layers.transport.messages import TruthIntent, TruthRobotPose, TruthUtterance
from sim.recognizer_node import speech_node
from sim.sphinx import config_for
from sim.sphinx_node import SphinxListener

TICK_NS = 50_000_000


def decoding(n: int, seed: int) -> None:
    config = config_for(load(find("waiter")))
    rng = np.random.default_rng(seed)
    listener = SphinxListener.factory(config, seed)(rng)
    labels = [x for x in config.vocabulary.labels if x != "silence"]
    dec, whole, lengths = [], [], []
    for i in range(n):
        voice = config.voices.draw(rng)
        label = labels[int(rng.integers(len(labels)))]
        snr = float(rng.uniform(-10, 20))
        t0 = time.process_time()
        audio = listener.audio(label, voice, snr)
        t1 = time.process_time()
        d = listener.decode(audio)
        config.calibration.distribution(d.scores, d.frames, snr)
        t2 = time.process_time()
        seconds = len(audio) / 16000
        lengths.append(seconds)
        dec.append(seconds / max(t2 - t1, 1e-9))
        whole.append(seconds / max(t2 - t0, 1e-9))
    for what, x in (("decoding", dec), ("synthesis + noise + decoding", whole)):
        x = np.array(x)
        print(f"  {what:30s}: {np.median(x):5.1f}x real time (median), {np.percentile(x, 5):5.1f}x (5th percentile), "
              f"{x.min():5.1f}x (slowest) over {n} utterances of {np.mean(lengths):.2f} s on average")


def process_cpu(backend: str, seconds: float, every_s: float, seed: int) -> float:
    bus = MemoryBus()
    node = speech_node(seed, backend, load(find("waiter")))
    node.start(bus.peer("speech"))
    sim = bus.peer("sim")
    rng = np.random.default_rng(seed)
    words = ("want", "no", "a", "b", "yes")
    every = int(round(every_s * 1e9 / TICK_NS))
    ticks = int(round(seconds * 1e9 / TICK_NS))
    t0 = time.process_time()
    sim.publish("sim/truth/intent", TruthIntent(stamp_ns=0, human="person", intent="cup_a"))
    for k in range(1, ticks + 1):
        if k % every == 0:
            sim.publish("sim/truth/utterance", TruthUtterance(
                stamp_ns=k * TICK_NS, human="person", utterance=words[int(rng.integers(len(words)))],
                distance_m=float(rng.uniform(1.0, 5.0)), noise=float(rng.uniform(0.1, 0.6))))
        sim.publish("sim/truth/robot_pose", TruthRobotPose(stamp_ns=k * TICK_NS, x_m=1.0, y_m=1.0, yaw_rad=0.0))
    cpu = time.process_time() - t0
    node.close()
    return cpu / seconds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=200, help="utterances to decode (default %(default)s)")
    ap.add_argument("--seconds", type=float, default=120.0, help="simulated seconds of the node run (default %(default)s)")
    ap.add_argument("--every", type=float, default=3.0, help="seconds between answers (default %(default)s)")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    print("decoding one utterance (CPU time of this process, one core):")
    decoding(args.n, args.seed)
    print(f"\nthe speech process at 20 Hz of simulated time, an answer every {args.every:g} s "
          f"({args.seconds:g} s simulated):")
    for backend in ("calibrated", "sphinx"):
        share = process_cpu(backend, args.seconds, args.every, args.seed)
        print(f"  {backend:10s}: {share * 100:5.1f} % of one core at --rate 1 "
              f"(CPU s per simulated s; at --rate max the simulator waits {share * 1000 / 20:.1f} ms per tick "
              "on average)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
