"""Many runs into one controller's entry: per 30 simulated minutes, Student's t intervals."""

from __future__ import annotations

import pytest

from layers.experiment import aggregate
from layers.experiment.score import COLUMNS, ROWS


def run(minutes, correct, served=0, unserved=0, times=()):
    table = {r: {c: 0 for c in COLUMNS} for r in ROWS}
    table["Fetch cup"]["Fetch cup"] = correct
    return {"minutes": minutes, "correct": correct, "incorrect": 0, "reassurance": 0, "served": served,
            "unserved": unserved, "people": 2, "serve_times_s": list(times), "reward_per_min": correct / minutes,
            "table": table}


def test_counts_are_per_30_minutes_with_student_t_intervals():
    # 2 correct in 10 minutes = 6 per 30; 6 in 15 = 12 per 30: mean 9, sd 3 sqrt 2, t(0.975, 1) = 12.7062
    e = aggregate.controller([run(10.0, 2, served=1, unserved=1, times=[30.0]), run(15.0, 6, served=2, times=[60.0, 90.0])])
    assert e["runs"] == 2 and e["correct"] == pytest.approx(9.0)
    assert e["correct_ci95"] == pytest.approx(12.7062 * 3 * 2 ** 0.5 / 2 ** 0.5, rel=1e-4)
    assert e["table"]["Fetch cup"]["Fetch cup"] == pytest.approx(9.0)
    assert e["served_fraction"] == pytest.approx(3 / 4)          # pooled over the runs
    assert e["time_to_serve_s"] == pytest.approx(60.0)
    one = aggregate.controller([run(30.0, 4)])
    assert one["correct"] == 4.0 and one["correct_ci95"] == 0.0   # one run: no interval


def test_the_experiment_keeps_controllers_in_first_seen_order():
    out = aggregate.experiment([("pomdp", run(30, 1)), ("fsm", run(30, 2)), ("pomdp", run(30, 3))])
    assert list(out["controllers"]) == ["pomdp", "fsm"] and out["controllers"]["pomdp"]["runs"] == 2
