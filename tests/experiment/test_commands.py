"""`layers experiment waiter` and `layers report` on short real runs: the same seed, the same table;
a recording scored by `report` gives the counts of the run it recorded."""

import json

import pytest

from layers.cli import main
from layers.experiment.memory import RunSpec, run
from layers.experiment.score import score


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One minute of fpomdp on MemoryBus, recorded; its decisions' and its belief's scores."""
    from layers import kb
    from layers.experiment.belief import score_beliefs
    from layers.experiment.trace import BELIEF_KEYS
    from layers.filter import features

    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    result = run(RunSpec(controller="fpomdp", seed=1, minutes=1.0), keys=BELIEF_KEYS, record=path)
    belief = score_beliefs(result.trace, features.build(kb.load(kb.find("waiter"))))
    return path, {**score(result.trace).summary(), "belief": belief.summary()}


def test_report_scores_a_recording_as_the_run_scored_itself(recorded, tmp_path, capsys):
    path, summary = recorded
    assert main(["report", str(path), "--out", str(tmp_path / "rep"), "--json"]) == 0
    entry = json.loads(capsys.readouterr().out)
    for k in ("correct", "incorrect", "reassurance", "served", "unserved", "table"):
        assert entry[k] == summary[k], k
    assert entry["runs"] == 1 and entry["correct_ci95"] is None
    assert entry["belief"] == summary["belief"] and entry["belief"]["ticks"] == 1200
    assert {p.name for p in (tmp_path / "rep").iterdir()} >= {"score.md", "summary.csv", "table.csv",
                                                              "timeline.png", "map.png"}
    assert (tmp_path / "rep" / "timeline.png").stat().st_size > 10_000


def test_report_refuses_a_file_that_is_not_a_recording(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main(["report", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("layers report: ") and "x.mcap" in err and "Traceback" not in err


def test_the_experiment_command_is_repeatable_per_seed(tmp_path, capsys):
    argv = ["experiment", "waiter", "--controllers", "fsm,fpomdp", "--minutes", "0.5", "--seeds", "1",
            "--json", "--out", str(tmp_path / "e")]
    assert main(argv) == 0
    first = json.loads(capsys.readouterr().out)
    assert main(argv) == 0
    second = json.loads(capsys.readouterr().out)
    for name in ("fsm", "fpomdp"):
        a, b = first["controllers"][name], second["controllers"][name]
        assert a["table"] == b["table"] and a["runs"] == b["runs"] == 1
        assert set(a) >= {"correct", "incorrect", "reassurance", "correct_ci95", "incorrect_ci95",
                          "reassurance_ci95", "served", "unserved", "time_to_serve_s", "reward_per_min", "runs"}
    assert {p.name for p in (tmp_path / "e").iterdir()} >= {"summary.md", "summary.csv", "tables.csv",
                                                            "summary.png", "runs.json"}


def test_unknown_controller_is_a_clear_error(capsys):
    assert main(["experiment", "waiter", "--controllers", "fpomdb"]) == 2
    assert "unknown controller 'fpomdb'; did you mean 'fpomdp'" in capsys.readouterr().err


def test_the_experiment_runs_the_real_recogniser_when_asked(tmp_path, capsys):
    """``--speech-backend sphinx``: every run's speech process decodes synthesised audio (its
    reports are PocketSphinx's, not the calibrated model's), and the result says so."""
    import shutil

    pytest.importorskip("pocketsphinx", reason="the sphinx backend needs pip install '.[asr]'")
    if shutil.which("espeak-ng") is None:
        pytest.skip("the sphinx backend needs espeak-ng (apt-get install espeak-ng)")
    from layers.transport.recording import read_recording, run_metadata

    reports = {}
    for backend in ("calibrated", "sphinx"):
        argv = ["experiment", "waiter", "--controllers", "fpomdp", "--minutes", "0.25", "--seeds", "1",
                "--speech-backend", backend, "--json", "--no-progress", "--record", str(tmp_path / backend)]
        assert main(argv) == 0
        assert json.loads(capsys.readouterr().out)["speech_backend"] == backend
        record = tmp_path / backend / "fpomdp-seed0.mcap"
        assert run_metadata(record)["speech_backend"] == backend
        _, rows = read_recording(record)
        reports[backend] = [data for _, key, data in rows if key == "control/speech"]
    assert len(reports["sphinx"]) == len(reports["calibrated"]) > 0
    assert reports["sphinx"] != reports["calibrated"]
