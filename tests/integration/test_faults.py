"""The behaviour under faults (README, "Faults"): the whole system launched with a fault plan
over a real router on the loopback, each outcome asserted from the recording.

Two launches serve the module:

- ``links``, at ``--rate max``, in lockstep (the simulator waits each tick for the filter and the
  sequencer, :func:`layers.clock.lockstep`): corrupted speech and localisation, duplicated
  activity, delayed force-torque, then speech and localisation silent for 25 s, then (from 50 s)
  the filter's output lost, the sequencer's status delayed and the clock reordered, 3 s each. No process
  waits for a stream under a fault that loses or holds back its payloads (the fault's effect
  report says so), so the run never stalls for the simulator's watchdog;
- ``processes``, at ``--rate 1``: the simulator runs free, as the world does, whatever happens to
  the processes: the filter, a recogniser, the recorder, the reasoner and the simulator killed
  and restarted, and the belief blacked out for 4 s.

Times in the assertions are simulated.
"""

from __future__ import annotations

import json
import math

import pytest

from layers.transport import registry
from layers.transport.recording import read_recording, recording_info
from tests.integration.conftest import check_schemas, launch

S = 1_000_000_000
STALE_BOUND_NS = S            # the sequencer's --stale-after default
MANIPULATION = {"pick", "place", "goto_table_a", "goto_table_b"}

LINKS = """
seed = 5
[[faults]]
at = 5
kind = "corrupt"
target = "control/speech"
for = 10
p = 0.3

[[faults]]
at = 5
kind = "corrupt"
target = "control/localization"
for = 10
p = 0.2

[[faults]]
at = 5
kind = "duplicate"
target = "control/activity"
for = 10
p = 0.3

[[faults]]
at = 5
kind = "delay"
target = "control/force_torque"
for = 10
delay = "120ms"
jitter = "40ms"

[[faults]]
id = "silent_speech"
at = 20
kind = "blackout"
target = "control/speech"
for = 25

[[faults]]
id = "silent_localization"
at = 20
kind = "blackout"
target = "control/localization"
for = 25

[[faults]]
id = "belief_lost"
at = 50
kind = "blackout"
target = "filter/**"
for = 3

[[faults]]
id = "status_late"
at = 53
kind = "delay"
target = "sequencer/status"
for = 3
delay = "150ms"

[[faults]]
id = "clock_reordered"
at = 56
kind = "reorder"
target = "clock"
for = 3
p = 0.3
"""

PROCESSES = """
[[faults]]
id = "filter"
at = 15
kind = "kill"
target = "filter"
down = 2

[[faults]]
id = "speech"
at = 30
kind = "kill"
target = "speech"
down = 2

[[faults]]
id = "recorder"
at = 45
kind = "kill"
target = "recorder"
down = 1

[[faults]]
id = "belief"
at = 55
kind = "blackout"
target = "filter/belief"
for = 4

[[faults]]
id = "reasoner"
at = 65
kind = "kill"
target = "reasoner"
down = 5

[[faults]]
id = "sim"
at = 80
kind = "kill"
target = "sim"
down = 2
"""


def _run(tmp_path_factory, name: str, plan: str, minutes: float, rate: str):
    tmp = tmp_path_factory.mktemp(name)
    (tmp / "plan.toml").write_text(plan)
    record = tmp / "run.mcap"
    summary, _ = launch(record, tmp / "logs", "--minutes", str(minutes), "--rate", rate, "--seed", "0",
                        "--faults", str(tmp / "plan.toml"), timeout_s=240.0)
    files = [record] + sorted(tmp.glob("run-restart*.mcap"))
    rows, seen = [], set()
    for f in files:
        for t, k, d in read_recording(f)[1]:
            if k.startswith("faults/"):   # latched: a restarted recorder receives them again
                if (k, d) in seen:
                    continue
                seen.add((k, d))
            rows.append((t, k, json.loads(d)))
    return summary, files, rows


@pytest.fixture(scope="module")
def links(tmp_path_factory):
    return _run(tmp_path_factory, "links", LINKS, 1.0, "max")


@pytest.fixture(scope="module")
def processes(tmp_path_factory):
    return _run(tmp_path_factory, "processes", PROCESSES, 1.6, "1")


def on(rows, key: str) -> list[dict]:
    return [m for _, k, m in rows if k == key]


def effect(rows, fault_id: str, process: str) -> dict:
    """The final effect report of ``fault_id`` by ``process`` (what it did)."""
    (e,) = [m for m in on(rows, f"faults/effect/{process}/{fault_id}") if not m["active"]]
    assert e["params"]["id"] == fault_id
    return e["params"]


def window(rows, process: str) -> tuple[int, int]:
    """(killed at, restarted at) of the planned kill of ``process``, from its fault events."""
    (back,) = [m for m in on(rows, f"faults/process/{process}") if not m["active"]]
    return back["params"]["down_from_ns"], back["params"]["down_to_ns"]


def entropy(dist: dict) -> float:
    return -sum(p * math.log(p) for p in dist.values() if p > 0)


def last_diagnostics(rows, process: str) -> dict:
    return on(rows, f"diagnostics/{process}")[-1]


def no_goal_on_a_stale_belief(rows) -> int:
    """Every skill goal started was issued on a belief at most the bound old (the latest one
    recorded before it); the number of goals checked."""
    belief_ns, checked = None, 0
    for _, k, m in sorted(rows, key=lambda r: (r[0], r[1] != "filter/belief")):
        if k == "filter/belief":
            belief_ns = max(belief_ns or 0, m["stamp_ns"])
        elif k.startswith("control/skill/") and k.endswith("/goal") and not m["cancel"]:
            assert belief_ns is not None and m["stamp_ns"] - belief_ns <= STALE_BOUND_NS, (m, belief_ns)
            checked += 1
    return checked


# -- links -----------------------------------------------------------------------------------------


def test_malformed_payloads_are_rejected_where_they_enter_counted_and_never_reach_a_belief(links):
    summary, files, rows = links
    assert all(p["restarts"] == 0 and p["exit"] in (0, None) for p in summary["processes"].values())
    for key, fault in (("control/speech", "f0"), ("control/localization", "f1")):
        sent = effect(rows, fault, "speech" if key == "control/speech" else "sim")["affected"]
        rejected = {r: n for r, n in last_diagnostics(rows, "filter")["rejected"].items() if r.startswith(key + ":")}
        assert sent > 10
        # each corrupted payload is refused by the filter (best effort: a rare one may be lost on the way)
        assert 0.9 * sent <= sum(rejected.values()) <= sent, (sent, rejected)
        assert any("invalid JSON" in r for r in rejected) and any("must" in r or "Expected" in r for r in rejected)
        # a huge one (1 MiB of padding) is refused by its size, before it is decoded
        assert rejected.get(f"{key}: {registry.type_for(key).__name__}.$: payload too large", 0) >= 1, rejected
        assert not any("padding" in r for r in rejected), rejected
    check_schemas(files[0])   # every recorded message (each belief among them) is valid
    beliefs = [m["stamp_ns"] for m in on(rows, "filter/belief")]
    assert all(b - a == 50_000_000 for a, b in zip(beliefs, beliefs[1:]) if a >= 5 * S and b <= 15 * S)


def test_in_lockstep_lost_and_delayed_reports_never_stall_the_run(links):
    summary, _, rows = links
    assert summary["events"] == [], summary["events"]          # no watchdog fired
    assert summary["simulated_s"] >= 59.9
    for fault, process in (("belief_lost", "filter"), ("status_late", "sequencer"), ("clock_reordered", "sim")):
        assert effect(rows, fault, process)["affected"] > 0
    beliefs = [m["stamp_ns"] for m in on(rows, "filter/belief")]
    gaps = [(a, b) for a, b in zip(beliefs, beliefs[1:]) if b - a != 50_000_000]
    # beliefs are missing only where they were lost, and where a reordered clock came late (refused)
    assert all(49.9 * S <= a and b <= 53.1 * S or 55.9 * S <= a and b <= 59.1 * S for a, b in gaps), gaps
    assert last_diagnostics(rows, "filter")["rejected"].get("clock: clock went backwards", 0) >= 1


def test_duplicated_reports_are_refused_and_delayed_ones_still_count(links):
    _, _, rows = links
    duplicated = effect(rows, "f2", "activity")["affected"]
    rejected = last_diagnostics(rows, "filter")["rejected"]
    assert duplicated > 5
    assert rejected.get("control/activity: duplicate or out of order", 0) == duplicated
    delayed = effect(rows, "f3", "sim")["affected"]
    assert delayed > 100
    # delayed 80-160 ms, so some overtake others: the older one of a pair is refused, the rest used
    late = {r: n for r, n in rejected.items() if r.startswith("control/force_torque")}
    assert set(late) <= {"control/force_torque: duplicate or out of order"} and sum(late.values()) < delayed / 2


def test_a_silent_sensor_is_predicted_its_uncertainty_grows_and_nothing_is_done_on_stale_certainty(links):
    _, _, rows = links
    silent = [m for m in on(rows, "filter/features") if 21.5 * S <= m["stamp_ns"] < 45 * S]
    assert silent and all({"location", "dialogue"} <= set(m["stale"]) for m in silent)
    # (from 50 s other faults follow: while the filter's output is lost the simulator does not wait for
    # it, and a filter that falls behind may report a stream stale)
    after = [m for m in on(rows, "filter/features") if 46 * S <= m["stamp_ns"] < 50 * S]
    assert after and not any({"location", "dialogue"} & set(m["stale"]) for m in after)
    # the localisation filter predicts: its pose variance grows, so the region probabilities spread
    h = [entropy(m["features"]["location"]) for m in silent]
    assert all(b >= a - 1e-9 for a, b in zip(h, h[1:])), "location uncertainty fell while nothing was measured"
    assert h[-1] > h[0] + 0.1
    # no manipulation or delivery decided while speech and localisation were stale
    decided = [m["action"] for m in on(rows, "reasoner/decision") if 21 * S <= m["belief_stamp_ns"] <= 45 * S]
    assert not MANIPULATION & set(decided), decided


def test_no_skill_goal_is_issued_on_a_stale_belief_under_link_faults(links):
    _, _, rows = links
    assert no_goal_on_a_stale_belief(rows) >= 2


# -- processes -------------------------------------------------------------------------------------


def test_every_planned_fault_is_carried_out_and_recorded(processes):
    summary, files, rows = processes
    kinds = {(f["process"], f["kind"]) for f in summary["faults"]}
    for name in ("filter", "speech", "recorder", "reasoner", "sim"):
        assert {(name, "kill"), (name, "restarted")} <= kinds
        assert summary["processes"][name]["restarts"] == 1
    assert summary["events"] == [] and summary["simulated_s"] >= 95.9
    assert len(files) == 2     # the recorder's own file and the one it wrote after its restart
    for name in ("filter", "speech", "reasoner", "sim"):
        down_from, down_to = window(rows, name)
        assert down_to >= down_from
    assert [m["params"]["id"] for m in on(rows, "faults/inject/belief")] == ["belief", "belief"]


def test_the_reasoner_dies_the_sequencer_runs_the_safe_action_and_resumes(processes):
    _, _, rows = processes
    down_from, down_to = window(rows, "reasoner")
    decisions = [m["stamp_ns"] for m in on(rows, "reasoner/decision")]
    assert not [t for t in decisions if down_from + 100_000_000 < t < down_to]
    assert [t for t in decisions if t > down_to], "no decision after the reasoner came back"
    # a program decided before the kill runs to its end; every one started after it is the safe action
    started = [m for m in on(rows, "sequencer/executed") if down_from < m["start_ns"] and m["end_ns"] < down_to]
    assert started and {m["action"] for m in started} == {"idle"}, started


def test_the_filter_restarts_and_its_belief_recovers_within_a_second(processes):
    _, _, rows = processes
    down_from, down_to = window(rows, "filter")
    feats = on(rows, "filter/features")
    before = [m for m in feats if m["stamp_ns"] <= down_from][-1]
    after = [m for m in feats if m["stamp_ns"] > down_to]
    first = after[0]["stamp_ns"]
    # from the prior: within one simulated second of its first tick the belief's sensed features are back
    recovered = [m for m in after if m["stamp_ns"] <= first + S][-1]
    for feature in ("location", "holding"):
        mode_before = max(before["features"][feature], key=before["features"][feature].get)
        assert max(recovered["features"][feature], key=recovered["features"][feature].get) == mode_before
    beliefs = [m["stamp_ns"] for m in on(rows, "filter/belief") if first <= m["stamp_ns"] <= first + 2 * S]
    assert len(beliefs) >= 40 and all(b - a == 50_000_000 for a, b in zip(beliefs, beliefs[1:]))


def test_a_recogniser_and_the_simulator_restart_and_the_system_resumes_by_itself(processes):
    _, _, rows = processes
    _, speech_back = window(rows, "speech")
    speech = [m["stamp_ns"] for m in on(rows, "control/speech") if m["stamp_ns"] > speech_back]
    assert speech, "no speech report after the recogniser's restart"
    dialogue_fresh = [m for m in on(rows, "filter/features")
                      if m["stamp_ns"] > speech[0] + S and "dialogue" not in m["stale"]]
    assert dialogue_fresh
    sim_from, _ = window(rows, "sim")
    clocks = [m["stamp_ns"] for m in on(rows, "clock")]
    assert clocks == sorted(clocks) and len(set(clocks)) == len(clocks)   # time never went back
    assert max(clocks) >= 95 * S and [t for t in clocks if t > sim_from + 5 * S]
    assert [m for m in on(rows, "reasoner/decision") if m["stamp_ns"] > sim_from + S], "no decision after it"


def test_the_recorder_killed_leaves_a_file_with_at_most_the_last_second_lost(processes):
    _, files, rows = processes
    killed_at, _ = window(rows, "recorder")
    info = recording_info(files[0])
    assert not info.indexed                     # recovered from an interrupted recording
    _, first = read_recording(files[0])
    last_clock = max(json.loads(d)["stamp_ns"] for _, k, d in first if k == "clock")
    assert killed_at - last_clock <= S, (killed_at, last_clock)
    assert recording_info(files[1]).indexed


def test_no_skill_goal_is_issued_on_a_stale_belief_under_process_faults(processes):
    _, _, rows = processes
    assert no_goal_on_a_stale_belief(rows) >= 2
    blackout = [m for m in on(rows, "faults/inject/belief") if m["active"]]
    start, end = blackout[0]["params"]["start_ns"], blackout[0]["params"]["end_ns"]
    goals = [m for _, k, m in rows if k.endswith("/goal") and not m["cancel"]]
    assert not [g for g in goals if start + STALE_BOUND_NS < g["stamp_ns"] < end]
