"""The score as tables a person reads (markdown) and a spreadsheet reads (CSV). Pure: text out.

- :func:`req_perf_markdown`: seed 001's "Req. \\ Perf." table of one controller;
- :func:`summary_markdown`: the paper's comparison table ("Type \\ Method"), with what it lacks
  (served, unserved, time to serve, reward per minute) and the 95 % intervals over runs;
- :func:`summary_csv` / :func:`req_perf_csv`: the same numbers, one row per controller (and cell).
"""

from __future__ import annotations

import csv
import io
from typing import Mapping

from layers.experiment.score import COLUMNS, ROWS

from layers.controllers import CONTROLLERS

LABELS = {name: c.label for name, c in CONTROLLERS.items()}


def _num(v: float | None, digits: int = 1) -> str:
    if v is None:
        return "-"
    return f"{v:.0f}" if float(v).is_integer() else f"{v:.{digits}f}"


def req_perf_markdown(table: Mapping[str, Mapping[str, float]], title: str = "") -> str:
    """Rows: what was requested; columns: what was performed (counts, or means per 30 min)."""
    head = f"| Req. \\ Perf. | {' | '.join(COLUMNS)} |"
    lines = ([f"**{title}**", ""] if title else []) + [head, "|" + "---|" * (len(COLUMNS) + 1)]
    for r in ROWS:
        lines.append(f"| {r} | " + " | ".join(_num(table[r][c]) for c in COLUMNS) + " |")
    return "\n".join(lines)


def _pm(entry: Mapping, key: str) -> str:
    ci = entry.get(f"{key}_ci95")
    return _num(entry[key]) + (f" ± {ci:.1f}" if ci else "")


def summary_markdown(result: Mapping) -> str:
    """The comparison of every controller of ``{"controllers": ...}`` (per 30 simulated minutes)."""
    ctrl = result["controllers"]
    names = list(ctrl)
    rows = [("Correct fetch/put", lambda e: _pm(e, "correct")),
            ("Incorrect fetch/put", lambda e: _pm(e, "incorrect")),
            ("Reassurance", lambda e: _pm(e, "reassurance")),
            ("Served", lambda e: _pm(e, "served")),
            ("Unserved", lambda e: _pm(e, "unserved")),
            ("Served / wanting", lambda e: "-" if e["served_fraction"] is None else f"{100 * e['served_fraction']:.0f} %"),
            ("Time to serve (s)", lambda e: _num(e["time_to_serve_s"])),
            ("Reward per minute", lambda e: f"{e['reward_per_min']:.2f}" + (f" ± {e['reward_per_min_ci95']:.2f}"
                                                                          if e.get("reward_per_min_ci95") else "")),
            ("Runs", lambda e: str(e["runs"]))]
    lines = ["| Type \\ Method | " + " | ".join(LABELS.get(n, n) for n in names) + " |",
             "|" + "---|" * (len(names) + 1)]
    for label, cell in rows:
        lines.append(f"| {label} | " + " | ".join(cell(ctrl[n]) for n in names) + " |")
    return "\n".join(lines)


SUMMARY_FIELDS = ("correct", "correct_ci95", "incorrect", "incorrect_ci95", "reassurance", "reassurance_ci95",
                  "served", "served_ci95", "unserved", "unserved_ci95", "served_fraction", "time_to_serve_s",
                  "reward_per_min", "reward_per_min_ci95", "runs")


def summary_csv(result: Mapping, extra: Mapping[str, str] | None = None) -> str:
    """One row per controller (and ``extra`` columns, e.g. the world)."""
    out = io.StringIO()
    extra = dict(extra or {})
    w = csv.writer(out)
    w.writerow([*extra, "controller", *SUMMARY_FIELDS])
    for name, e in result["controllers"].items():
        w.writerow([*extra.values(), name, *("" if e.get(k) is None else e.get(k) for k in SUMMARY_FIELDS)])
    return out.getvalue()


def req_perf_csv(tables: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """``controller, request, performed, count`` for every cell of every controller's table."""
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(["controller", "request", "performed", "count"])
    for name, t in tables.items():
        for r in ROWS:
            for c in COLUMNS:
                w.writerow([name, r, c, t[r][c]])
    return out.getvalue()
