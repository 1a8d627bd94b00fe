"""Both buses give the same scores for the same seed: the experiment in one process (memory) and
the distributed processes over a real router on loopback (zenoh, started and stopped by the
experiment itself) meet the same people and decide the same."""

from __future__ import annotations

import json

from layers.cli import main

TIMING = {"wall_s", "real_time_factor"}


def test_memory_and_zenoh_buses_score_a_short_run_the_same(capsys):
    scores = {}
    for bus in ("memory", "zenoh"):
        argv = ["experiment", "waiter", "--controllers", "fpomdp", "--minutes", "2", "--seeds", "1",
                "--bus", bus, "--json", "--no-progress"]
        assert main(argv) == 0
        entry = json.loads(capsys.readouterr().out)["controllers"]["fpomdp"]
        scores[bus] = {k: v for k, v in entry.items() if k not in TIMING}
    assert scores["memory"]["correct"] > 0, "the run should hold at least one correct act to compare"
    assert scores["memory"] == scores["zenoh"]
