"""`layers launch waiter`: the whole distributed system (8 processes) for 15 simulated seconds.

One launch serves the module (it takes about 10 s of wall time on 2 cores): beliefs at 20 Hz
of simulated time, decisions and programs, every channel's JSON Schema and every message
against it, ``layers replay --check`` reproduces the run, ``layers info`` summarises it.
"""

from __future__ import annotations

import json

import pytest

from tests.integration.conftest import TICK_HZ, belief_rate_hz, check_schemas, launch, layers, stamps

MINUTES = 1.0  # nobody comes in the first 15 s with this seed, and the robot waits (idle is no skill)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("launch")
    record = tmp / "run.mcap"
    summary, groups = launch(record, tmp / "logs", "--minutes", str(MINUTES), "--rate", "max", "--seed", "3")
    return summary, record, groups


def test_every_process_ran_and_stopped(run):
    summary, record, groups = run
    assert set(summary["processes"]) == {"router", "recorder", "filter", "reasoner", "sequencer", "speech",
                                         "activity", "viz", "sim"}
    assert all(p["exit"] in (0, None, -15) for p in summary["processes"].values()), summary["processes"]
    assert summary["events"] == []
    assert summary["simulated_s"] == pytest.approx(MINUTES * 60, abs=0.1)
    assert len(groups) >= 9  # launch and its 8 children, each in its own group (all gone: launch() checks)


def test_beliefs_at_20_hz_of_simulated_time(run):
    _, record, _ = run
    rate, n, span_s = belief_rate_hz(record)
    assert span_s == pytest.approx(MINUTES * 60, abs=0.2)
    assert rate == pytest.approx(TICK_HZ, rel=0.05), (n, span_s)
    beliefs = stamps(record, "filter/belief")
    assert beliefs == sorted(beliefs) and len(set(beliefs)) == len(beliefs)


def test_decisions_and_programs_happen(run):
    summary, record, _ = run
    assert summary["decisions"] >= 2 and summary["programs_total"] >= 2, summary
    assert len(stamps(record, "reasoner/decision")) == summary["decisions"]
    assert len(stamps(record, "sequencer/executed")) == summary["programs_total"]
    assert stamps(record, "control/skill/*/goal"), "the sequencer sent no skill goal"
    assert stamps(record, "control/skill/*/status"), "the simulator reported no skill status"


def test_every_channel_has_its_schema_and_every_message_validates(run):
    _, record, _ = run
    counts = check_schemas(record)
    topics = {t.split("/", 1)[1] for t in counts}
    assert {"clock", "filter/belief", "filter/features", "reasoner/decision", "sequencer/executed",
            "control/localization", "control/speech", "control/force_torque"} <= topics
    assert sum(counts.values()) > 1000


def test_replay_check_reproduces_the_run(run):
    _, record, _ = run
    done = layers("replay", str(record), "--check")
    assert done.returncode == 0, done.stdout + done.stderr[-2000:]
    assert "check passed" in done.stdout
    n = len(stamps(record, "filter/belief"))
    assert f"{n} filter/belief" in done.stdout


def test_info_summarises_the_recording(run):
    _, record, _ = run
    done = layers("info", str(record), "--json")
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    assert info["complete"] and info["namespace"] == "robot"
    assert info["run"] == {"scenario": "waiter", "controller": "fpomdp", "seed": "3", "rate": "max",
                           "minutes": str(MINUTES)}
    by_topic = {c["topic"]: c for c in info["channels"]}
    assert by_topic["robot/filter/belief"]["messages"] == len(stamps(record, "filter/belief"))
    assert by_topic["robot/filter/belief"]["schema"] == "layers.Belief"


def test_the_launch_summary_scores_the_run_as_layers_report_does(run):
    summary, record, _ = run
    done = layers("report", str(record), "--json", "--out", str(record.parent / "report"))
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert summary["score"] is not None
    assert {k: report[k] for k in summary["score"]} == summary["score"]
