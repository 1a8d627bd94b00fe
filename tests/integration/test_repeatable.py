"""Two launches of the whole system with one seed record the same messages, as fast as it goes
or at a rate it can follow.

At ``--rate max`` and at every rate but real time (:func:`layers.clock.lockstep`) the simulator
waits each tick for the filter's belief and the sequencer's status of that tick, and every
process handles its messages in arrival order, so nothing a process publishes depends on the
wall clock (diagnostics aside: counters and latencies are; and the clock says its rate).
With seed 0 a person arrives after 12 s and the robot asks where by 17 s, so the runs include a
dialogue, a decision made on a fresh belief and the skills it starts.
"""

from __future__ import annotations

import collections

from layers.transport.recording import read_recording
from tests.integration.conftest import launch, layers

MINUTES = 0.4


def _by_key(path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = collections.defaultdict(list)
    for _, key, data in read_recording(path)[1]:
        if not key.startswith("diagnostics/"):
            out[key].append(data)
    return out


def _differ(a: dict[str, list[bytes]], b: dict[str, list[bytes]]) -> list[str]:
    """The keys whose messages differ between two recordings (with how many each has)."""
    return [f"{k} ({len(a.get(k, ()))} vs {len(b.get(k, ()))})" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def test_two_runs_of_one_seed_record_the_same_messages(tmp_path):
    runs = []
    for i in range(2):
        summary, _ = launch(tmp_path / f"run{i}.mcap", tmp_path / f"logs{i}", "--minutes", str(MINUTES),
                            "--rate", "max", "--seed", "0")
        assert summary["events"] == [] and summary["decisions"] >= 2, summary
        runs.append(_by_key(tmp_path / f"run{i}.mcap"))
    a, b = runs
    assert set(a) == set(b)
    assert {"sim/truth/utterance", "control/skill/SpeakText/goal", "reasoner/decision"} <= set(a)
    assert _differ(a, b) == [], "keys whose messages differ between the runs"


def test_a_run_at_a_rate_it_can_follow_is_the_run_at_rate_max_only_slower(tmp_path):
    """``--rate 4`` paces the simulator (a wall clock at most 4x slower than simulated time) and
    still waits for the consumers each tick: every message but the clock (which says its rate)
    is the one of ``--rate max``, and ``replay --check`` reproduces the run's beliefs and decisions."""
    runs, walls = [], []
    for rate in ("4", "max"):
        summary, _ = launch(tmp_path / f"run-{rate}.mcap", tmp_path / f"logs-{rate}", "--minutes", str(MINUTES),
                            "--rate", rate, "--seed", "0")
        assert summary["events"] == [] and summary["decisions"] >= 2, summary
        runs.append(_by_key(tmp_path / f"run-{rate}.mcap"))
        walls.append(summary)
    paced, fast = runs
    assert walls[0]["real_time_factor"] <= 4.0 * 1.05, walls[0]["real_time_factor"]
    assert len(paced["clock"]) == len(fast["clock"]) and len(paced["filter/belief"]) == len(paced["clock"])
    assert _differ({k: v for k, v in paced.items() if k != "clock"},
                   {k: v for k, v in fast.items() if k != "clock"}) == []
    done = layers("replay", str(tmp_path / "run-4.mcap"), "--check")
    assert done.returncode == 0, done.stdout + done.stderr
