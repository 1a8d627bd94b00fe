"""Scores of many runs, per controller: means per 30 simulated minutes with 95 % intervals.

Each run's counts are scaled to :data:`PER_MIN` simulated minutes (seed 001, VI.C: every
experiment lasted exactly 30 minutes), then averaged over the runs (seeds) of a controller, with
the half-width of the 95 % interval of that mean by Student's t (:func:`layers.pomdp.simulate.ci95`).
``served_fraction`` is the share of the people who wanted a cup and left (or were served) that
were served, pooled over runs. Pure: :meth:`Score.summary` dicts in, one dict out, with the
keys of ``layers experiment --json``.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from layers.experiment.score import COLUMNS, ROWS
from layers.pomdp.simulate import ci95

PER_MIN = 30.0
COUNTS = ("correct", "incorrect", "reassurance", "served", "unserved")


def per_30(summary: Mapping, key: str) -> float:
    minutes = summary["minutes"]
    return float(summary[key]) * PER_MIN / minutes if minutes > 0 else 0.0


def controller(runs: Sequence[Mapping]) -> dict:
    """One controller's entry from the summaries of its runs."""
    out: dict = {"runs": len(runs)}
    for key in COUNTS:
        values = [per_30(r, key) for r in runs]
        out[key] = float(np.mean(values)) if values else 0.0
        out[f"{key}_ci95"] = ci95(values)
    served = sum(r["served"] for r in runs)
    left_wanting = served + sum(r["unserved"] for r in runs)
    out["served_fraction"] = served / left_wanting if left_wanting else None
    waits = [t for r in runs for t in r["serve_times_s"]]
    out["time_to_serve_s"] = float(np.mean(waits)) if waits else None
    rpm = [r["reward_per_min"] for r in runs]
    out["reward_per_min"] = float(np.mean(rpm)) if rpm else 0.0
    out["reward_per_min_ci95"] = ci95(rpm)
    out["people"] = float(np.mean([per_30(r, "people") for r in runs])) if runs else 0.0
    out["table"] = {row: {col: float(np.mean([r["table"][row][col] * PER_MIN / r["minutes"] for r in runs]))
                          if runs else 0.0 for col in COLUMNS} for row in ROWS}
    out["minutes"] = float(np.mean([r["minutes"] for r in runs])) if runs else 0.0
    beliefs = [r["belief"] for r in runs if "belief" in r]
    if beliefs:
        out["belief"] = {k: _mean([b[k] for b in beliefs]) for k in BELIEF_FIELDS}
    return out


BELIEF_FIELDS = ("log_loss", "top1", "consistent", "other_table", "absent_detected")


def _mean(values) -> float | None:
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def experiment(results: Iterable[tuple[str, Mapping]]) -> dict:
    """``{"controllers": {name: entry}}`` from ``(controller, run summary)`` pairs, in first-seen order."""
    by: dict[str, list[Mapping]] = {}
    for name, summary in results:
        by.setdefault(name, []).append(summary)
    return {"controllers": {name: controller(runs) for name, runs in by.items()}}
