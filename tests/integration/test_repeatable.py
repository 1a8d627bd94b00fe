"""Two launches of the whole system with one seed, as fast as it goes, record the same messages.

At ``--rate max`` the simulator waits each tick for the filter's belief and the sequencer's
status of that tick, and every process handles its messages in arrival order, so nothing a
process publishes depends on the wall clock (diagnostics aside: counters and latencies are).
With seed 0 a person arrives after 12 s and the robot asks where by 17 s, so the runs include a
dialogue, a decision made on a fresh belief and the skills it starts.
"""

from __future__ import annotations

import collections

from layers.transport.recording import read_recording
from tests.integration.conftest import launch

MINUTES = 0.4


def _by_key(path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = collections.defaultdict(list)
    for _, key, data in read_recording(path)[1]:
        if not key.startswith("diagnostics/"):
            out[key].append(data)
    return out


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
    differ = [k for k in sorted(a) if a[k] != b[k]]
    assert differ == [], f"keys whose messages differ between the runs: {differ}"
