"""``layers launch waiter --controller hpomdp``: the distributed system decides through the
scenario's action hierarchy (seed 000, section 3.4), every decision says its abstract path, the
recording shows it and ``layers replay --check`` reproduces it."""

from __future__ import annotations

import json

from layers.transport.recording import read_recording
from tests.integration.conftest import launch, layers


def test_hpomdp_runs_distributed_and_its_paths_replay(tmp_path):
    record = tmp_path / "run.mcap"
    summary, _ = launch(record, tmp_path / "logs", "--controller", "hpomdp", "--minutes", "1", "--rate", "max",
                        "--seed", "0")
    assert summary["processes"]["reasoner"]["exit"] == 0
    _, rows = read_recording(record)
    decisions = [json.loads(data) for _, key, data in rows if key == "reasoner/decision"]
    assert decisions and all(d["path"] and d["path"][0] == "serve" for d in decisions)
    # a question about a cup is asked inside the fetch subtask, idling at the root
    paths = {(d["action"], tuple(d["path"])) for d in decisions}
    assert ("ask_want_cup", ("serve", "fetch")) in paths and ("idle", ("serve",)) in paths
    done = layers("replay", str(record), "--check", timeout_s=120.0)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "controller hpomdp" in done.stdout and "check passed" in done.stdout
