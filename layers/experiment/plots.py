"""Figures of runs and experiments (matplotlib, headless): data in, a ``Figure`` out.

The caller saves them (``fig.savefig(path)``); nothing here touches a file or a display.

- :func:`summary_bars`: correct, incorrect and reassurance per controller, with 95 % intervals;
- :func:`sweep`: correct and incorrect per controller against the world (quiet ... loud);
- :func:`timeline`: one run's feature distributions over time, with the true intent, the
  executed actions and the evidence (words heard, gestures seen) drawn over them, and the
  probability the belief gives the true state;
- :func:`path_map`: the room's regions and navigation nodes, the robot's true and estimated
  paths, where people stood and where cups were put.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # headless: before pyplot
import matplotlib.patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from layers.experiment.belief import BeliefScore  # noqa: E402
from layers.experiment.score import Score  # noqa: E402
from layers.experiment.tables import LABELS  # noqa: E402
from layers.experiment.trace import Trace  # noqa: E402

INTENT_COLOURS = {"absent": "#dddddd", "none": "#9e9e9e", "cup_a": "#1f77b4", "cup_b": "#d62728"}
ACTION_COLOURS = {"idle": "#eeeeee", "pick": "#2ca02c", "place": "#9467bd", "monitor_activity": "#bcbd22"}


def _label(name: str) -> str:
    return LABELS.get(name, name)


def summary_bars(result: Mapping, title: str = "") -> Figure:
    ctrl = result["controllers"]
    names = list(ctrl)
    keys = ("correct", "incorrect", "reassurance")
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(names))
    w = 0.26
    for i, k in enumerate(keys):
        ax.bar(x + (i - 1) * w, [ctrl[n][k] for n in names], w, yerr=[ctrl[n][f"{k}_ci95"] for n in names],
               capsize=3, label=k)
    ax.set_xticks(x, [_label(n) for n in names])
    ax.set_ylabel("per 30 simulated minutes (mean, 95 % CI)")
    ax.set_title(title or f"waiter: {ctrl[names[0]]['runs']} runs per controller" if names else title)
    ax.legend()
    fig.tight_layout()
    return fig


def sweep(by_world: Mapping[str, Mapping], title: str = "") -> Figure:
    """``by_world``: world name -> an experiment result (``{"controllers": ...}``), in sweep order."""
    worlds = list(by_world)
    names = list(next(iter(by_world.values()))["controllers"]) if worlds else []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    x = np.arange(len(worlds))
    for ax, key in zip(axes, ("correct", "incorrect")):
        for n in names:
            ys = [by_world[w]["controllers"][n][key] for w in worlds]
            es = [by_world[w]["controllers"][n][f"{key}_ci95"] for w in worlds]
            ax.errorbar(x, ys, yerr=es, capsize=3, marker="o", label=_label(n))
        ax.set_xticks(x, worlds)
        ax.set_title(f"{key} fetch/put per 30 min")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(title or "waiter: controllers against the world")
    fig.tight_layout()
    return fig


def _spans(trace: Trace):
    """(start_s, end_s, action) of every executed action."""
    return [(x.start_ns / 1e9, x.end_ns / 1e9, x.action) for x in trace.executed]


def timeline(trace: Trace, score: Score | None = None, features: Sequence[str] | None = None,
             belief: BeliefScore | None = None) -> Figure:
    """Feature distributions (stacked) over time with the truth, the actions and the evidence;
    with ``belief``, also the probability the fused belief gives the true state, tick by tick."""
    feats = list(features or (trace.features[0].features if trace.features else []))
    n = len(feats)
    shown = belief if belief is not None and belief.t_s else None  # a panel only when a tick was scored
    extra = 1 if shown is not None else 0
    fig, axes = plt.subplots(n + 1 + extra, 1, figsize=(14, 2.0 * (n + 1 + extra)), sharex=True,
                             gridspec_kw={"height_ratios": [1.2] + [1] * (n + extra)})
    axes = np.atleast_1d(axes)
    top = axes[0]
    if shown is not None:
        ax = axes[1]
        ax.plot(shown.t_s, shown.p_true, color="black", lw=0.8)
        ax.set_ylim(0, 1.02)
        ax.set_ylabel("P(true\nstate)", rotation=0, ha="right")
        ax.set_title(f"consistent {shown.consistent:.0%} of ticks, log loss {shown.log_loss:.2f} nats",
                     fontsize=7, loc="left")
        axes = np.concatenate([axes[:1], axes[2:]])
    # the true intent as coloured bands, the actions as spans below it, the evidence as ticks
    end_s = trace.end_ns / 1e9
    marks = [(m.stamp_ns / 1e9, m.intent) for m in trace.intents] + [(end_s, "")]
    for (t0, intent), (t1, _) in zip(marks, marks[1:]):
        top.axvspan(t0, t1, ymin=0.66, ymax=1.0, color=INTENT_COLOURS.get(intent, "#ffffff"), lw=0)
    for t0, t1, a in _spans(trace):
        colour = ACTION_COLOURS.get(a, "#ff7f0e" if a.startswith(("ask", "verify")) else "#17becf")
        top.axvspan(t0, max(t1, t0 + 0.05), ymin=0.33, ymax=0.63, color=colour, lw=0)
        if t1 - t0 > 0.03 * max(end_s, 1.0) and a != "idle":
            top.text((t0 + t1) / 2, 0.48, a, ha="center", va="center", fontsize=6, clip_on=True)
    for u in trace.utterances:
        if u.utterance != "silence":
            top.text(u.stamp_ns / 1e9, 0.16, u.utterance, ha="center", va="center", fontsize=7, color="black")
    for g in trace.gestures:
        if g.gesture.startswith("point"):
            top.plot([g.stamp_ns / 1e9], [0.05], marker="^", color=INTENT_COLOURS["cup_" + g.gesture[-1]], ms=5)
    if score is not None:
        for e in score.events:
            if e.performed != "Reassure":
                ok = e.request == e.performed
                top.axvline(e.t_ns / 1e9, color="green" if ok else "red", lw=1.5)
    top.set_yticks([0.16, 0.48, 0.83], ["evidence", "actions", "true intent"])
    top.set_ylim(0, 1)
    handles = [matplotlib.patches.Patch(color=c, label=k) for k, c in INTENT_COLOURS.items()]
    top.legend(handles=handles, loc="upper right", fontsize=7, ncol=4)
    for ax, f in zip(axes[1:], feats):
        cats = list(trace.features[0].features[f]) if trace.features else []
        t = np.array([m.stamp_ns / 1e9 for m in trace.features])
        ys = np.array([[m.features[f].get(c, 0.0) for c in cats] for m in trace.features]).T
        if len(t):
            ax.stackplot(t, ys, labels=cats, alpha=0.85)
        ax.set_ylabel(f, rotation=0, ha="right")
        ax.set_ylim(0, 1)
        ax.legend(loc="upper right", fontsize=6, ncol=len(cats))
    axes[-1].set_xlabel("simulated time (s)")
    fig.tight_layout()
    return fig


def path_map(trace: Trace, cells: Sequence[tuple[str, float, float, float, float]],
             nodes: Mapping[str, tuple[float, float]], room: tuple[float, float] | None = None) -> Figure:
    """The run on the map: ``cells`` are (category, x_min, x_max, y_min, y_max) region rectangles,
    ``nodes`` the navigation graph's node positions."""
    fig, ax = plt.subplots(figsize=(8, 6.5))
    cats = sorted({c[0] for c in cells})
    cmap = plt.get_cmap("Pastel1")
    for cat, x0, x1, y0, y1 in cells:
        ax.add_patch(matplotlib.patches.Rectangle((x0, y0), x1 - x0, y1 - y0, alpha=0.5,
                                                  color=cmap(cats.index(cat) % 9), lw=0))
        ax.text((x0 + x1) / 2, y0 + 0.1, cat, fontsize=7, ha="center", color="#555555")
    for name, (x, y) in nodes.items():
        ax.plot(x, y, "ks", ms=5)
        ax.text(x + 0.08, y + 0.08, name, fontsize=8)
    if trace.poses:
        xy = np.array([(p.x_m, p.y_m) for p in trace.poses])
        ax.plot(xy[:, 0], xy[:, 1], "-", color="black", lw=1, label="robot (true)")
    if trace.localization:
        xy = np.array([(p.x_m, p.y_m) for p in trace.localization])
        ax.plot(xy[:, 0], xy[:, 1], ":", color="tab:blue", lw=1, label="robot (estimate)")
    spots = {(m.x_m, m.y_m) for m in trace.intents if m.intent != "absent"}
    for x, y in spots:
        ax.plot(x, y, "o", color="tab:orange", ms=14, alpha=0.6, label="person")
    puts = {}
    for c in trace.cups:
        if c.on in ("table_a", "table_b", "counter", "floor"):
            puts[c.cup] = (c.x_m, c.y_m)
    for x, y in puts.values():
        ax.plot(x, y, "o", color="white", mec="black", ms=6)
    if room:
        ax.set_xlim(0, room[0])
        ax.set_ylim(0, room[1])
    ax.set_aspect("equal")
    h, lab = ax.get_legend_handles_labels()
    uniq = dict(zip(lab, h))
    ax.legend(uniq.values(), uniq.keys(), loc="lower right", fontsize=8)
    ax.set_title("the run on the map")
    fig.tight_layout()
    return fig
