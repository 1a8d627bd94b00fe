"""Calibration of the PocketSphinx speech backend: reliability diagram and ECE per SNR.

Thousands of utterances are synthesised (espeak-ng), mixed with cafeteria noise at each of
several SNRs and decoded (sim/sphinx_node.py, the node's own path). The true labels are uniform
over the kb's speech labels (silence: noise alone, as long as a phrase), as the calibration
assumes (sim/sphinx.py). Two disjoint pools of speakers: the calibration is fitted per SNR on the
first (``--n-train`` utterances per SNR) and measured on the second (``--n-test``). A speaker's
vocal effort moves the true SNR by up to +-3 dB around the SNR the calibration is told.

Printed, per SNR: top-label accuracy, mean top confidence, ECE of the top label and ECE over
every (label, probability) pair (10 bins, sim.recognizer.expected_calibration_error), and the
mean negative log-likelihood of the truth, for the decoder's raw scores normalised and after
calibration. Written: the reliability diagram (PNG). With ``--write-kb`` the fitted table
replaces the calibration of kb/waiter/speech_sphinx.toml.

    python benchmarks/speech_calibration.py                       # ~6000 decodes: 10-20 min
    python benchmarks/speech_calibration.py --write-kb --cache /tmp/speech.npz
    # on two cores: one run per group of SNRs (same seed and sizes), then fit on them pooled
    python benchmarks/speech_calibration.py --snrs=0,-10,15,20 --cache /tmp/a.npz ... &
    python benchmarks/speech_calibration.py --snrs=-5,5,10 --cache /tmp/b.npz ... ; wait
    python benchmarks/speech_calibration.py --cache /tmp/a.npz --cache /tmp/b.npz --made "..." --write-kb
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

from layers.kb import find, load
from layers.transport.messages import SILENCE
from sim.recognizer import expected_calibration_error
from sim.speech_calibration import CalibrationTable, fit_calibration, raw_distribution
from sim.sphinx import config_for
from sim.sphinx_node import SphinxListener

KB_FILE = REPO / "kb" / "waiter" / "speech_sphinx.toml"
MARKER = "# ---- calibration (written by benchmarks/speech_calibration.py --write-kb) ----"


def collect(listener: SphinxListener, speakers: list, snrs: list[float], n: int,
            rng: np.random.Generator, what: str) -> dict[str, np.ndarray]:
    """``n`` utterances per SNR: label uniform, speaker from ``speakers``; decoded scores."""
    labels = listener.config.vocabulary.labels
    rows = {"snr": [], "true": [], "frames": [], "scores": [], "seconds": []}
    t0 = time.perf_counter()
    for snr in snrs:
        for _ in range(n):
            true = int(rng.integers(len(labels)))
            voice = speakers[int(rng.integers(len(speakers)))]
            audio = listener.audio(labels[true], voice, snr + voice.gain_db)
            d = listener.decode(audio)
            rows["snr"].append(snr)
            rows["true"].append(true)
            rows["frames"].append(d.frames)
            rows["scores"].append(d.scores)
            rows["seconds"].append(len(audio) / 16000)
        print(f"  {what}: SNR {snr:+5.1f} dB done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return {k: np.array(v) for k, v in rows.items()}


def read_caches(paths: list[Path]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The train and test utterances of the caches ``paths``, pooled."""
    parts: dict[str, dict[str, list[np.ndarray]]] = {"train": {}, "test": {}}
    for path in paths:
        z = np.load(path)
        for k in z.files:
            split, _, name = k.partition("_")
            parts[split].setdefault(name, []).append(z[k])
        print(f"read {path}", file=sys.stderr)
    train, test = ({k: np.concatenate(v) for k, v in parts[s].items()} for s in ("train", "test"))
    return train, test


def metrics(p: np.ndarray, true: np.ndarray) -> dict[str, float]:
    top = p.argmax(axis=1)
    conf = p.max(axis=1)
    hits = np.zeros_like(p)
    hits[np.arange(len(true)), true] = 1.0
    return {"acc": float(np.mean(top == true)), "conf": float(conf.mean()),
            "ece_top": expected_calibration_error(conf, top == true),
            "ece_all": expected_calibration_error(p, hits),
            "nll": float(-np.log(np.maximum(p[np.arange(len(true)), true], 1e-300)).mean())}


def reliability(ax, p: np.ndarray, true: np.ndarray, label: str, bins: int = 10) -> None:
    conf = p.max(axis=1)
    hit = p.argmax(axis=1) == true
    b = np.minimum((conf * bins).astype(int), bins - 1)
    n = np.bincount(b, minlength=bins)
    keep = n >= 5
    acc = np.bincount(b, hit, minlength=bins)[keep] / n[keep]
    mean = np.bincount(b, conf, minlength=bins)[keep] / n[keep]
    ax.plot(mean, acc, "o-", ms=3, label=label)


def toml_table(table: CalibrationTable, labels: tuple[str, ...], results: list[str]) -> str:
    out = [MARKER, *(f"# {line}" for line in results), "[speech_sphinx.calibration]",
           f'fitted = """{table.fitted}"""', ""]
    for snr, c in zip(table.snr_db, table.entries):
        bias = ", ".join(f"{label} = {b:.4f}" for label, b in zip(labels, c.bias))
        out += ["[[speech_sphinx.calibration.snr]]", f"snr_db = {snr:g}", f"slope_silence = {c.slope_silence:.6g}",
                f"curve_silence = {c.curve_silence:.6g}",
                f"slope_word = {c.slope_word:.6g}", f"curve_word = {c.curve_word:.6g}", f"c_silence = {c.c_silence:.6g}", f"c_word = {c.c_word:.6g}",
                f"c_alone = {c.c_alone:.6g}", f"temperature = {c.temperature:.6g}",
                f"gap = {c.gap:.6g}", f"floor = {c.floor:.6g}", f"top_c_silence = {c.top_c_silence:.6g}",
                f"top_slope_silence = {c.top_slope_silence:.6g}", f"top_c_word = {c.top_c_word:.6g}",
                f"top_slope_word = {c.top_slope_word:.6g}", f"bias = {{ {bias} }}", ""]
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--snrs", default="-10,-5,0,5,10,15,20", help="SNRs in dB (default %(default)s)")
    ap.add_argument("--n-train", type=int, default=400, help="utterances per SNR to fit on (default %(default)s)")
    ap.add_argument("--n-test", type=int, default=400, help="utterances per SNR to measure on (default %(default)s)")
    ap.add_argument("--speakers", type=int, default=40, help="speakers in each pool (default %(default)s)")
    ap.add_argument("--seed", type=int, default=17)
    ap.add_argument("--cache", type=Path, action="append", default=[],
                    help="npz of decoded utterances: read if it exists, else written; given more than once, "
                         "every file is read and their utterances pooled (runs over disjoint SNRs, in parallel)")
    ap.add_argument("--made", help="how the --cache files were decoded (their commands), for the kb's `fitted` "
                                   "(default: this command's own arguments)")
    ap.add_argument("--png", type=Path, default=REPO / "benchmarks" / "figures" / "speech_reliability.png")
    ap.add_argument("--write-kb", action="store_true", help=f"write the fitted table into {KB_FILE.relative_to(REPO)}")
    args = ap.parse_args()
    snrs = [float(x) for x in args.snrs.split(",")]

    scenario = load(find("waiter"))
    config = config_for(scenario, require_calibration=False)
    labels = config.vocabulary.labels
    silence = labels.index(SILENCE)
    rng = np.random.default_rng(args.seed)
    listener = SphinxListener.factory(config, args.seed)(rng)
    missing = [c for c in args.cache if not c.exists()]
    if len(args.cache) > 1 and missing:
        ap.error(f"--cache {missing[0]}: no such file (several caches are read, never written)")
    if args.cache and not missing:
        train, test = read_caches(args.cache)
    else:
        pools = [[config.voices.draw(np.random.default_rng((args.seed, pool, i))) for i in range(args.speakers)]
                 for pool in (1, 2)]
        t0 = time.process_time()
        train = collect(listener, pools[0], snrs, args.n_train, rng, "train")
        test = collect(listener, pools[1], snrs, args.n_test, rng, "test")
        cpu = time.process_time() - t0
        audio = train["seconds"].sum() + test["seconds"].sum()
        print(f"{len(train['true']) + len(test['true'])} utterances, {audio:.0f} s of audio, synthesised, mixed and "
              f"decoded in {cpu:.0f} s of CPU ({audio / cpu:.1f}x real time)", file=sys.stderr)
        if args.cache:
            np.savez(args.cache[0], **{f"train_{k}": v for k, v in train.items()},
                     **{f"test_{k}": v for k, v in test.items()})
    snrs = sorted(set(train["snr"].tolist()))

    entries = []
    for snr in snrs:
        m = train["snr"] == snr
        entries.append(fit_calibration(train["scores"][m], train["frames"][m], train["true"][m], silence))
    when = datetime.date.today().isoformat()
    n_train, n_test = len(train["true"]) // len(snrs), len(test["true"]) // len(snrs)
    table = CalibrationTable(tuple(snrs), tuple(entries), fitted=(
        f"{when}: maximum likelihood per SNR (sim/speech_calibration.py fit_calibration) on {n_train} utterances per SNR, "
        f"labels uniform over {list(labels)} ({SILENCE}: cafeteria noise alone); "
        f"measured on {n_test} per SNR from other speakers; "
        + (args.made + f"; then python benchmarks/speech_calibration.py "
           f"{' '.join(f'--cache {c.name}' for c in args.cache)} --write-kb" if args.made else
           f"from {args.speakers} speakers in each pool; python benchmarks/speech_calibration.py --n-train {n_train} "
           f"--n-test {n_test} --speakers {args.speakers} --seed {args.seed} --write-kb")))

    lines = [f"calibration of the sphinx backend on held-out speakers ({n_test} utterances per SNR; ECE with 10 "
             "bins; floor: the top-label ECE of a perfectly calibrated recogniser with these confidences and "
             "this many utterances, mean of 200 draws)",
             f"{'SNR dB':>7s} | {'raw: acc':>8s} {'conf':>5s} {'ECE top':>7s} {'ECE all':>7s} {'NLL':>6s} | "
             f"{'calibrated: acc':>15s} {'conf':>5s} {'ECE top':>7s} {'ECE all':>7s} {'NLL':>5s} {'floor':>5s}"]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), sharey=True)
    for snr in snrs:
        m = test["snr"] == snr
        raw = raw_distribution(test["scores"][m])
        cal = table.distribution(test["scores"][m], test["frames"][m], snr, silence)
        a, b = metrics(raw, test["true"][m]), metrics(cal, test["true"][m])
        conf = cal.max(axis=1)
        draws = np.random.default_rng(0).random((200, len(conf))) < conf
        floor = np.mean([expected_calibration_error(conf, d) for d in draws])
        lines.append(f"{snr:+7.1f} | {a['acc']:8.3f} {a['conf']:5.3f} {a['ece_top']:7.3f} {a['ece_all']:7.3f} "
                     f"{a['nll']:6.2f} | {b['acc']:15.3f} {b['conf']:5.3f} {b['ece_top']:7.3f} {b['ece_all']:7.3f} "
                     f"{b['nll']:5.2f} {floor:5.3f}")
        reliability(axes[0], raw, test["true"][m], f"{snr:+g} dB")
        reliability(axes[1], cal, test["true"][m], f"{snr:+g} dB")
    for ax, title in zip(axes, ("decoder's scores, normalised", "calibrated (kb)")):
        ax.plot([0, 1], [0, 1], "k--", lw=0.8)
        ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="confidence of the top label", title=title)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fraction right")
    axes[1].legend(title="SNR", fontsize=8)
    print("\n" + "\n".join(lines))
    fig.suptitle("PocketSphinx in cafeteria babble: reliability on held-out speakers")
    fig.tight_layout()
    args.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=110)
    print(f"\nwrote {args.png}")
    if args.write_kb:
        text = KB_FILE.read_text()
        head = text.split(MARKER, 1)[0].rstrip() + "\n\n"
        KB_FILE.write_text(head + toml_table(table, labels, lines))
        config_for(load(find("waiter")))  # it reads back
        print(f"wrote the calibration into {KB_FILE.relative_to(REPO)}")
    else:
        print("\n" + toml_table(table, labels, lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
