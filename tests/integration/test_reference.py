"""The reference recording ``recordings/reference-waiter.mcap`` (6 simulated seconds of the
waiter scenario, under 1 MB): ``layers replay`` republishes it to a live subscriber, ``--check``
reproduces its beliefs and decisions with today's filter and policy, ``layers info`` reads it.

Regenerate it (after a change to the filter, the sensors, the kb model or its policy, or the
messages; ``--check`` failing on it says one of them changed the behaviour) with::

    layers launch waiter --controller fpomdp --minutes 0.1 --rate max --seed 0 \\
        --record recordings/reference-waiter.mcap

and commit it (``.gitignore`` ignores ``recordings/*.mcap`` except ``recordings/reference-*.mcap``).
"""

from __future__ import annotations

import json
import threading

import pytest

from layers.transport.messages import Belief, Clock, Decision
from layers.transport.recording import recording_info, run_metadata
from tests.integration.conftest import REFERENCE, TICK_HZ, belief_rate_hz, check_schemas, layers, stamps


@pytest.fixture(scope="module")
def reference():
    if not REFERENCE.is_file():
        pytest.skip(f"{REFERENCE} is missing (see this module's docstring to regenerate it)")
    return REFERENCE


def test_the_reference_is_small_and_complete(reference):
    assert reference.stat().st_size < 1_000_000
    info = recording_info(reference)
    assert info.indexed and info.namespace == "robot"
    rate, n, span_s = belief_rate_hz(reference)
    assert span_s >= 5.0 and rate == pytest.approx(TICK_HZ, rel=0.05)
    assert stamps(reference, "reasoner/decision"), "the reference has no decision"
    check_schemas(reference)


def test_check_reproduces_the_reference(reference):
    assert run_metadata(reference)["controller"] == "fpomdp"   # --check takes it from the recording
    done = layers("replay", str(reference), "--check")
    assert done.returncode == 0, done.stdout + done.stderr[-2000:]
    assert "check passed" in done.stdout and "scenario 'waiter', filter mode fpomdp" in done.stdout


def test_info_on_the_reference(reference):
    done = layers("info", str(reference))
    assert done.returncode == 0, done.stderr
    assert "namespace 'robot'" in done.stdout and "robot/filter/belief" in done.stdout
    d = json.loads(layers("info", str(reference), "--json").stdout)
    assert d["messages"] == recording_info(reference).messages
    assert {c["topic"]: c["messages"] for c in d["channels"]}["robot/filter/belief"] == \
        len(stamps(reference, "filter/belief"))


def test_replay_publishes_the_reference_to_a_subscriber(router, client, reference):
    got: dict[str, list] = {"belief": [], "decision": [], "clock": []}
    lock = threading.Lock()

    def keep(kind):
        def add(m) -> None:
            with lock:
                got[kind].append(m.stamp_ns)
        return add

    client.subscribe("filter/belief", Belief, keep("belief"))
    client.subscribe("reasoner/decision", Decision, keep("decision"))
    client.subscribe("clock", Clock, keep("clock"))
    done = layers("replay", str(reference), "--rate", "max", "--connect", router, timeout_s=60)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "replayed" in done.stderr
    # reliable keys (clock, belief, decision: state and event streams) arrive whole and in order
    deadline = threading.Event()
    for _ in range(50):
        with lock:
            if len(got["belief"]) >= len(stamps(reference, "filter/belief")):
                break
        deadline.wait(0.1)
    with lock:
        assert got["belief"] == stamps(reference, "filter/belief")
        assert got["decision"] == stamps(reference, "reasoner/decision")
        assert got["clock"] == stamps(reference, "clock")


def test_check_with_another_filter_mode_reports_the_first_divergence(reference):
    done = layers("replay", str(reference), "--check", "--controller", "pomdp")
    assert done.returncode == 1, done.stdout + done.stderr[-2000:]
    # both modes run the same feature filters: the features agree, the beliefs part at a tick
    assert "divergence on 'filter/belief' at stamp" in done.stdout, done.stdout
    assert "recorded:" in done.stdout and "recomputed:" in done.stdout and "largest difference" in done.stdout


def test_check_errors_name_the_problem(tmp_path):
    done = layers("replay", str(tmp_path / "none.mcap"), "--check")
    assert done.returncode == 2 and "none.mcap: no such file" in done.stderr
    if REFERENCE.is_file():
        done = layers("replay", str(REFERENCE), "--check", "--controller", "fpomdb")
        assert done.returncode == 2 and "unknown controller 'fpomdb'; did you mean 'fpomdp'?" in done.stderr
