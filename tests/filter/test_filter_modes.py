"""The comparison modes (seed 001, VI.B): fpomdp, pomdp and mdp beliefs on simulated time."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from layers import kb
from layers.filter import features, modes
from layers.filter.fusion import Fusion, fuse
from layers.filter import tracker
from layers.filter.modes import observe
from layers.filter.tracker import Rejected, TimeConfig

KB = Path(__file__).resolve().parents[2] / "kb" / "waiter"
TICK = 50_000_000
COV = ((0.01, 0.0, 0.0), (0.0, 0.01, 0.0), (0.0, 0.0, 0.01))
WAIT = (1.5, 2.5, 0.0)  # the middle of the waiting spot's first cell


@pytest.fixture(scope="module")
def scenario() -> kb.Scenario:
    return kb.load(KB)


@pytest.fixture(scope="module")
def ff(scenario) -> features.FeatureFilters:
    return features.build(scenario)


@pytest.fixture(scope="module")
def model(scenario):
    return kb.compile_model(scenario)[0]


def _is_distribution(p: np.ndarray) -> bool:
    p = np.asarray(p)
    return bool(np.isfinite(p).all() and (p >= 0).all() and abs(p.sum() - 1.0) < 1e-9)


# -------------------------------------------------------------------------- a generative process


def _calibrated_report(true: np.ndarray, n: int, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A recogniser: top hypothesis h = true w.p. q else uniform among the others; the report
    is the exact posterior P(m | h, q) under a uniform prior (calibrated by construction)."""
    wrong = (true + rng.integers(1, n, size=true.shape)) % n
    h = np.where(rng.random(true.shape) < q, true, wrong)
    report = np.repeat(((1.0 - q) / (n - 1))[:, None], n, axis=1)
    report[np.arange(len(h)), h] = q
    return report


def _world(ff: features.FeatureFilters, seconds: float, seed: int, speak_per_tick: float = 0.05) -> dict:
    """The person of the kb's HMMs, tick by tick: the dialogue state follows the dialogue HMM's
    idle transitions; the activity is none while nobody is there and idle otherwise. In a tick
    the person says something with probability ``speak_per_tick``, drawn from the dialogue
    HMM's O(m | s) (what is heard when anything is heard); otherwise the recogniser hears
    nothing and reports so (top hypothesis silence). The camera reports every tick a label
    drawn from the activity HMM's O(m | s). Each report comes from a recogniser whose accuracy
    q ~ U(0.3, 0.98) is drawn per sample."""
    rng = np.random.default_rng(seed)
    d, a = ff.hmm_for("speech").hmm, ff.hmm_for("activity").hmm
    n = int(seconds * 20)
    dialogue = np.zeros(n, dtype=int)
    T = d.T[d.idle_index]
    for t in range(1, n):
        dialogue[t] = rng.choice(len(d.states), p=T[dialogue[t - 1]])
    activity = np.where(dialogue == d.states.index("absent"), a.states.index("none"), a.states.index("idle"))
    said = np.array([rng.choice(len(d.human_acts), p=d.O[:, s]) for s in dialogue])
    said = np.where(rng.random(n) < speak_per_tick, said, d.human_acts.index("silence"))
    shown = np.array([rng.choice(len(a.human_acts), p=a.O[:, s]) for s in activity])
    speech = _calibrated_report(said, len(d.human_acts), rng.uniform(0.3, 0.98, n), rng)
    act = _calibrated_report(shown, len(a.human_acts), rng.uniform(0.3, 0.98, n), rng)
    truth = [state_of(ff, {"location": "wait", "holding": "none", "dialogue": d.states[s_d],
                            "activity": a.states[s_a]}) for s_d, s_a in zip(dialogue, activity)]
    return {"n": n, "speech": speech, "activity": act, "truth": np.array(truth), "rng": rng}


def state_of(ff: features.FeatureFilters, combo: dict[str, str]) -> int:
    """The kb state whose box holds ``combo`` (one category per feature), through the fusion's
    factors: one-hot location and holding, and the joint HMM state of dialogue and activity."""
    onehot = []
    for name, cats in zip(ff.fusion.features, ff.fusion.categories):
        want = "|".join(combo[f] for f in name.split("+"))
        onehot.append(np.array([1.0 if c == want else 0.0 for c in cats]))
    return int(np.argmax(fuse(ff.fusion, onehot)))


def _run(mode: modes.Mode, ff: features.FeatureFilters, w: dict, step_ticks: int = 100) -> tuple[np.ndarray, list[int]]:
    """Feed the world to ``mode``; the robot asks for a cup every ``step_ticks``. Returns the
    belief at every tick and the ticks right after each decision step."""
    d, a = ff.hmm_for("speech").hmm, ff.hmm_for("activity").hmm
    rng = np.random.default_rng(7)
    beliefs, decisions = [], []
    start = 0
    for t in range(w["n"]):
        ns = t * TICK
        mode.on_localization(ns, WAIT, COV)
        mode.on_labels("speech", ns, d.human_acts, w["speech"][t])
        mode.on_labels("activity", ns, a.human_acts, w["activity"][t])
        mode.on_force_torque(ns, (0.0, 0.0, float(rng.normal(0.0, 0.15))) + (0.0, 0.0, 0.0))
        if t and t % step_ticks == 0:
            mode.on_executed("ask_want_cup", "succeeded", start, ns)
            decisions.append(t)
            start = ns + TICK
        beliefs.append(mode.tick(ns)[1])
    return np.array(beliefs), decisions


def _log_loss(beliefs: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return -np.log(np.maximum(beliefs[np.arange(len(truth)), truth], 1e-300))


def _per_step(ff: features.FeatureFilters, heard: float) -> features.FeatureFilters:
    """The speech channel with O(m | s) per 50 ms step for a person heard with probability
    ``heard`` per step: O_step = (1 - heard) [m = silence] + heard O(m | s)."""
    g = ff.group_for("speech")
    ch = g.channels["speech"]
    O = heard * ch.O
    O[ch.label_index["silence"]] += 1.0 - heard
    group = dataclasses.replace(g, channels={**g.channels, "speech": dataclasses.replace(ch, O=O)})
    return dataclasses.replace(ff, groups=tuple(group if x is g else x for x in ff.groups))


def _compare(ff, model, seeds, seconds, speak_per_tick) -> tuple[np.ndarray, ...]:
    at_f, at_p, all_f, all_p = [], [], [], []
    for seed in seeds:
        w = _world(ff, seconds, seed=seed, speak_per_tick=speak_per_tick)
        bf, dec = _run(modes.make("fpomdp", ff), ff, w)
        bp, _ = _run(modes.make("pomdp", ff, model), ff, w)
        for b in (bf, bp):
            assert np.isfinite(b).all() and np.allclose(b.sum(axis=1), 1.0)
        lf, lp = _log_loss(bf, w["truth"]), _log_loss(bp, w["truth"])
        at_f.append(lf[dec])
        at_p.append(lp[dec])
        all_f.append(lf)
        all_p.append(lp)
    return tuple(np.concatenate(x) for x in (at_f, at_p, all_f, all_p))


@pytest.mark.parametrize(("speak_per_tick", "seeds", "seconds"), [(1.0, (0, 1, 2), 120.0), (0.05, (0, 1), 90.0)],
                         ids=["heard-every-step", "heard-now-and-then"])
def test_fpomdp_has_lower_log_loss_than_pomdp(ff, model, speak_per_tick, seeds, seconds):
    """Seed 001's argument, measured: with per-sample uncertainty, the fused filters' belief
    gives the true state a higher probability than the classic POMDP's belief, updated with
    the most likely observations and the static model (the robot asks for a cup every 5 s).
    Compared at the decision steps (the beliefs the reasoner acts on) and at every tick.

    Two worlds: the person is heard at every step, with the kb's dialogue O(m | s) as it is;
    or heard with probability 0.05 per step (the recogniser reporting "heard nothing" in
    between, as sim/recognizer_node.py does), with the filter's O made per step to match."""
    fff = ff if speak_per_tick == 1.0 else _per_step(ff, speak_per_tick)
    at_f, at_p, all_f, all_p = _compare(fff, model, seeds, seconds, speak_per_tick)
    msg = (f"mean log loss (nats) at {at_f.size} decision steps: fpomdp {at_f.mean():.4f}, pomdp {at_p.mean():.4f}; "
           f"over all {all_f.size} ticks: fpomdp {all_f.mean():.4f}, pomdp {all_p.mean():.4f}")
    print(msg)
    assert at_f.mean() < at_p.mean(), msg
    assert all_f.mean() < all_p.mean(), msg


# ------------------------------------------------------------------------------ feature tracker


def _feed(m, t: int, speech=None, activity=("idle", 1.0), loc=WAIT, ft=0.0) -> None:
    ns = t * TICK
    if loc is not None:
        m.on_localization(ns, loc, COV)
    if speech is not None:
        m.on_labels("speech", ns, ("silence", speech[0]), (1.0 - speech[1], speech[1]))
    if activity is not None:
        others = [x for x in ("idle", "leave", "wave") if x != activity[0]][:1]
        m.on_labels("activity", ns, (activity[0], *others), (activity[1], 1.0 - activity[1]))
    if ft is not None:
        m.on_force_torque(ns, (0.0, 0.0, -ft, 0.0, 0.0, 0.0))


def test_ticks_predict_the_hmms_with_the_idle_act(ff):
    """No measurement: one transition of the joint dialogue-activity HMM with the idle act per
    tick (eq. 5 without evidence)."""
    tr = tracker.FeatureTracker(ff)
    g = ff.group_for("speech")
    i = ff.factor(g.name)
    tr.tick(0)
    before = tr.factors[i].copy()
    tr.tick(TICK)
    np.testing.assert_allclose(tr.factors[i], before @ g.T[0])
    tr.tick(4 * TICK)  # a clock that skipped two ticks: three transitions
    np.testing.assert_allclose(tr.factors[i], before @ np.linalg.matrix_power(g.T[0], 4))
    np.testing.assert_allclose(tr.probs[ff.index("dialogue")], g.marginal(tr.factors[i], 0))


def test_a_measurement_is_the_ticks_transition(ff):
    """A measurement updates with eq. 5 (transition and likelihood); the next tick does not
    predict again."""
    tr = tracker.FeatureTracker(ff)
    g = ff.group_for("speech")
    i = ff.factor(g.name)
    tr.tick(0)
    f0 = tr.factors[i].copy()
    p_m = tr.on_labels("speech", TICK, ("silence", "want"), (0.4, 0.6))
    expected = (p_m @ g.channels["speech"].O) * (f0 @ g.T[0])
    np.testing.assert_allclose(tr.factors[i], expected / expected.sum())
    tr.tick(TICK)
    np.testing.assert_allclose(tr.factors[i], expected / expected.sum())


def test_the_robot_s_act_drives_the_next_transition(ff):
    """Asked where, people who want a cup point: the joint HMM's next step uses that act's T
    (read off the robot's utterance, not the executed action), once."""
    plain, asked = tracker.FeatureTracker(ff), tracker.FeatureTracker(ff)
    for tr in (plain, asked):
        for t in range(40):
            _feed(tr, t, activity=("idle", 0.95))
            tr.tick(t * TICK)
    g = ff.group_for("activity")
    i = ff.factor(g.name)
    for tr in (plain, asked):
        tr.tick(40 * TICK)
    asked.on_executed("ask_where", "succeeded")        # an executed action is no act here ...
    np.testing.assert_array_equal(asked.factors[i], plain.factors[i])
    asked.on_act(40 * TICK, "ask_where")                # ... the robot's utterance is
    before = asked.factors[i].copy()
    for tr in (plain, asked):
        tr.tick(41 * TICK)
    np.testing.assert_allclose(asked.factors[i], before @ g.T[g.act("ask_where")])
    j = ff.index("activity")
    point = ff.categories[j].index("point_a")
    assert asked.probs[j][point] > plain.probs[j][point] + 0.01
    asked.tick(42 * TICK)  # the act drives one transition only; then idle again
    np.testing.assert_allclose(asked.factors[i], (before @ g.T[g.act("ask_where")]) @ g.T[0])


def _there(ff, holding="none"):
    """A tracker at the waiting spot with a person there who waved (the camera saw them)."""
    tr = tracker.FeatureTracker(ff)
    for t in range(40):
        _feed(tr, t, activity=("idle", 0.9), ft=0.25 * 9.81 if holding == "cup" else 0.0)
        tr.tick(t * TICK)
    return tr


def _p(tr, ff, feature, category):
    return float(tr.probs[ff.index(feature)][ff.categories[ff.index(feature)].index(category)])


def test_an_answer_is_measured_with_its_question_s_table(ff):
    """Within the answer window, 'yes' after 'to table A?' supports A; the plain table (the
    same 'yes' unprompted) cannot tell A from B."""
    prompted, unprompted = _there(ff, "cup"), _there(ff, "cup")
    prompted.on_act(40 * TICK, "verify_a")
    for tr in (prompted, unprompted):
        tr.tick(41 * TICK)
        tr.on_labels("speech", 60 * TICK, ("yes", "no", "silence"), (0.8, 0.15, 0.05))   # 1 s after the question
        tr.tick(60 * TICK)
    assert _p(prompted, ff, "dialogue", "cup_a") > 3 * _p(prompted, ff, "dialogue", "cup_b")
    assert _p(unprompted, ff, "dialogue", "cup_a") == pytest.approx(_p(unprompted, ff, "dialogue", "cup_b"), rel=1e-9)


def test_a_question_nobody_answers_is_evidence_that_nobody_is_there(ff):
    """No answer within the window (3 s): once, the answer table's silence column: a person
    there answers 19 times in 20, nobody never."""
    tr = _there(ff)
    before = _p(tr, ff, "dialogue", "absent")
    tr.on_act(40 * TICK, "ask")
    t = 41
    for t in range(41, 105):                        # heard nothing for more than 3 s (60 ticks) after it
        tr.on_labels("speech", t * TICK, ("silence",), (1.0,), heard=False)
        tr.tick(t * TICK)
    after = _p(tr, ff, "dialogue", "absent")
    assert after > 5 * before
    g = ff.group_for("speech")
    i = ff.factor(g.name)
    then = tr.factors[i].copy()
    for t in range(105, 140):                       # the silence counts once: later reports are no evidence
        tr.on_labels("speech", t * TICK, ("silence",), (1.0,), heard=False)
        tr.tick(t * TICK)
    np.testing.assert_allclose(tr.factors[i], then @ np.linalg.matrix_power(g.T[0], 35))


def test_said_b_once_and_pointed_at_b_three_times_the_belief_says_b(ff):
    """Evidence must add up across speech and gestures. A person who wants a cup, the robot
    holding it and asking where: heard "b" once and seen pointing at B three times, each report
    as sure as the simulated recognisers are at the waiting spot (0.75 and 0.8, benchmarks/
    recognizers.py): P(cup_b) above 0.9 at the end, after the gesture is over (the product of
    separate filters forgot the pointing as soon as the activity filter did)."""
    tr = _there(ff, "cup")
    tr.tick(40 * TICK)
    tr.on_act(40 * TICK, "ask_where")
    t0 = 41
    for t in range(t0, t0 + 100):
        ns = t * TICK
        tr.on_localization(ns, WAIT, COV)
        tr.on_force_torque(ns, (0.0, 0.0, -0.25 * 9.81, 0.0, 0.0, 0.0))
        if t == t0 + 28:
            tr.on_labels("speech", ns, ("b", "a", "silence"), (0.75, 0.15, 0.1))
        else:
            tr.on_labels("speech", ns, ("silence",), (1.0,), heard=False)
        if t in (t0 + 20, t0 + 30, t0 + 40):
            tr.on_labels("activity", ns, ("point_b", "point_a", "idle"), (0.8, 0.1, 0.1))
        else:
            tr.on_labels("activity", ns, ("idle",), (1.0,), heard=False)
        tr.tick(ns)
    b = fuse(ff.fusion, tr.factors)
    p_b = sum(p for s, p in zip(ff.fusion.states, b) if s.endswith("cup_for_b"))
    assert p_b > 0.9
    assert _p(tr, ff, "activity", "point_b") < 0.5       # the gesture is over: activity stays transient


def test_a_cup_put_on_the_table_a_person_wants_serves_them(ff):
    """The robot put the cup on table B (the act ``serve_b``, read off a succeeded PlaceObject
    goal): a person who wanted it at B takes it and goes, anyone else stays as they were; a
    cup on table A serves nobody who wanted B. Without this act the filter kept 'wants a cup
    at B' after the delivery and the robot fetched another cup for a person already served."""
    g = ff.group_for("speech")
    i = ff.factor(g.name)
    served, other = _there(ff, "cup"), _there(ff, "cup")
    for tr in (served, other):
        tr.tick(40 * TICK)
        tr.on_act(40 * TICK, "ask_where")
        tr.tick(41 * TICK)
        tr.on_labels("speech", 60 * TICK, ("b", "a", "silence"), (0.8, 0.1, 0.1))
        tr.tick(60 * TICK)
    p = {c: _p(served, ff, "dialogue", c) for c in ("absent", "no_cup", "cup_a", "cup_b")}
    assert p["cup_b"] > 0.7
    served.on_act(61 * TICK, "serve_b")
    other.on_act(61 * TICK, "serve_a")
    before = served.factors[i].copy()
    for tr in (served, other):
        tr.tick(61 * TICK)
        tr.tick(62 * TICK)
    np.testing.assert_allclose(served.factors[i], (before @ g.T[g.act("serve_b")]) @ g.T[0])
    assert _p(served, ff, "dialogue", "absent") == pytest.approx(p["absent"] + p["cup_b"], abs=3e-3)  # less arrivals
    assert _p(served, ff, "dialogue", "cup_a") == pytest.approx(p["cup_a"], abs=1e-3)
    assert _p(other, ff, "dialogue", "cup_b") == pytest.approx(p["cup_b"], abs=1e-3)


def test_holding_follows_force_torque_and_grasps(ff):
    tr = tracker.FeatureTracker(ff)
    k = ff.index("holding")
    cup = ff.categories[k].index("cup")
    tr.tick(0)
    tr.on_executed("pick", "succeeded")
    after_pick = tr.probs[k][cup]
    assert after_pick > 0.9  # attempt success p_grasp = 0.9, then a reliable 'succeeded'
    tr.on_force_torque(TICK, (0.0, 0.0, -0.3 * 9.81, 0.0, 0.0, 0.0))
    assert tr.probs[k][cup] > after_pick
    for t in (2, 3, 4):  # the cup is gone: a few unloaded readings outweigh the grasp
        tr.on_force_torque(t * TICK, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert tr.probs[k][cup] < 0.01


def test_a_silent_sensor_goes_stale_and_keeps_predicting(ff):
    cfg = TimeConfig(stale_after_ns=1_000_000_000, location_diffusion_m2_per_s=0.5)
    tr = tracker.FeatureTracker(ff, cfg)
    for t in range(10):
        _feed(tr, t, speech=("want", 0.5))
        assert tr.tick(t * TICK).stale == ()
    loc = ff.index("location")
    at_wait = tr.probs[loc][0]
    # localisation and speech fall silent; activity and force-torque go on
    reports = []
    for t in range(10, 60):
        _feed(tr, t, speech=None, loc=None)
        reports.append(tr.tick(t * TICK))
    stale_at = {t: r.stale for t, r in zip(range(10, 60), reports)}
    assert stale_at[29] == ()  # 1.0 s after the last measurement at tick 9: not yet
    assert stale_at[30] == ("location", "dialogue")  # 1.05 s
    assert stale_at[59] == ("location", "dialogue")
    assert tr.probs[loc][0] < at_wait  # the Gaussian has spread (0.5 m^2/s for 2.5 s)
    assert all(_is_distribution(p) for p in tr.probs)
    _feed(tr, 60, speech=("want", 0.5))
    assert tr.tick(60 * TICK).stale == ()


def test_staleness_counts_from_the_first_tick(ff):
    tr = tracker.FeatureTracker(ff, TimeConfig(stale_after_ns=200_000_000))
    assert tr.tick(10 * TICK).stale == ()
    assert tr.tick(15 * TICK).stale == ff.features  # nothing ever measured, 250 ms later


def test_without_diffusion_a_stale_gaussian_is_kept(ff):
    tr = tracker.FeatureTracker(ff, TimeConfig(location_diffusion_m2_per_s=0.0))
    tr.on_localization(0, (2.15, 2.5, 0.0), COV)  # near the edge of the waiting spot
    first = tr.tick(0).state.probs[ff.index("location")].copy()
    later = tr.tick(100 * TICK).state.probs[ff.index("location")]
    np.testing.assert_array_equal(first, later)
    spread = tracker.FeatureTracker(ff, TimeConfig(location_diffusion_m2_per_s=0.05))
    spread.on_localization(0, (2.15, 2.5, 0.0), COV)
    assert spread.tick(100 * TICK).state.probs[ff.index("location")][0] < first[0]


# ---------------------------------------------------------------------------------- rejection

BAD = [
    ("unknown utterance", lambda m: m.on_labels("speech", 0, ("silence", "wnat"), (0.5, 0.5)), r"'wnat'.*did you mean 'want'"),
    ("unknown activity", lambda m: m.on_labels("activity", 0, ("idle", "dance"), (0.5, 0.5)), r"'dance' is not one of the kb's activity labels"),
    ("not a distribution", lambda m: m.on_labels("speech", 0, ("silence", "want"), (0.5, 0.6)), r"sum 1.1"),
    ("not finite", lambda m: m.on_labels("activity", 0, ("idle", "wave"), (float("nan"), 0.5)), r"probabilities"),
    ("not finite", lambda m: m.on_localization(0, (float("nan"), 0.0, 0.0), COV), r"not finite"),
    ("covariance not positive semi-definite",
     lambda m: m.on_localization(0, WAIT, ((0.01, 0.02, 0), (0.02, 0.01, 0), (0, 0, 0.01))), r"covariance"),
    ("outside every region", lambda m: m.on_localization(0, (-50.0, -50.0, 0.0), COV), r"inside the region cells"),
    ("not finite", lambda m: m.on_force_torque(0, (0.0, 0.0, float("inf"), 0.0, 0.0, 0.0)), r"wrench"),
    ("bad wrench", lambda m: m.on_force_torque(0, (0.0, 0.0)), r"wrench has shape"),
    ("unknown action", lambda m: m.on_executed("ask_want_cpu", "succeeded"), r"did you mean 'ask_want_cup'"),
    ("unknown outcome", lambda m: m.on_executed("idle", "exploded"), r"'exploded'"),
]


@pytest.mark.parametrize("mode_name", modes.MODES)
@pytest.mark.parametrize(("reason", "call", "match"), BAD, ids=[f"{i}-{b[0]}" for i, b in enumerate(BAD)])
def test_bad_input_is_rejected_and_changes_nothing(ff, model, mode_name, reason, call, match):
    m = modes.make(mode_name, ff, model)
    for t in range(5):
        _feed(m, t, speech=("want", 0.3))
        m.tick(t * TICK)
    probs = [p.copy() for p in m.tracker.probs]
    with pytest.raises(Rejected, match=match) as e:
        call(m)
    assert e.value.reason == reason
    for a, b in zip(probs, m.tracker.probs):
        np.testing.assert_array_equal(a, b)


def test_a_measurement_making_every_state_impossible_is_rejected(ff):
    """With no state at table A, a certain localisation at table A leaves no state possible."""
    keep = [k for k, s in enumerate(ff.fusion.states) if not s.startswith("table_a")]
    fusion = Fusion(ff.fusion.features, ff.fusion.categories, tuple(ff.fusion.states[k] for k in keep),
                    tuple(mask[keep] for mask in ff.fusion.membership))
    tr = tracker.FeatureTracker(dataclasses.replace(ff, fusion=fusion))
    tr.tick(0)
    before = [p.copy() for p in tr.probs]
    with pytest.raises(Rejected, match="inconsistent with every state") as e:
        tr.on_localization(TICK, (6.3, 1.5, 0.0), ((1e-6, 0, 0), (0, 1e-6, 0), (0, 0, 1e-6)))
    assert e.value.reason == "every state impossible"
    for a, b in zip(before, tr.probs):
        np.testing.assert_array_equal(a, b)


def test_the_clock_must_not_go_backwards(ff):
    m = modes.make("fpomdp", ff)
    m.tick(10 * TICK)
    with pytest.raises(Rejected, match="backwards"):
        m.tick(9 * TICK)


# ----------------------------------------------------------------------------- pomdp and mdp


def test_observe_picks_the_most_frequent_label():
    assert observe(np.array([0, 0, 0, 2, 2, 1]), 3, background=0) == 2  # background ignored
    assert observe(np.array([0, 0, 0]), 3, background=0) == 0  # ... unless it is all there is
    assert observe(np.array([1, 2, 2, 1]), 3, background=None) == 1  # a tie: the one seen last
    assert observe(np.array([0, 0, 1]), 3, background=None) == 0


def test_pomdp_step_is_bayes_with_the_joint_observation(ff, model, scenario):
    m = modes.make("pomdp", ff, model)
    b0 = m.tick(0)[1].copy()
    for t in range(1, 101):
        ns = t * TICK
        m.on_localization(ns, WAIT, COV)
        m.on_labels("speech", ns, ("silence", "want"), (0.3, 0.7) if t % 10 == 0 else (0.9, 0.1))
        m.on_labels("activity", ns, ("idle", "leave"), (0.8, 0.2))
        np.testing.assert_array_equal(m.tick(ns)[1], b0)  # no decision step yet: unchanged
    m.on_executed("ask_want_cup", "succeeded", TICK, 100 * TICK)
    assert m.last_observation == ("wait", "want", "idle")
    o = scenario.observation_names().index("wait-want-idle")
    a = model.actions.index("ask_want_cup")
    expected = (b0 @ model.T[a]) * model.Z[a][:, o]
    np.testing.assert_allclose(m.tick(101 * TICK)[1], expected / expected.sum())


def test_pomdp_sums_out_a_silent_source(ff, model):
    m = modes.make("pomdp", ff, model)
    b0 = m.tick(0)[1].copy()
    for t in range(1, 21):
        m.on_localization(t * TICK, WAIT, COV)
        m.on_labels("speech", t * TICK, ("silence", "no"), (0.2, 0.8))
    m.on_executed("ask_want_cup", "succeeded", TICK, 20 * TICK)
    assert m.last_observation == ("wait", "no", None)
    a = model.actions.index("ask_want_cup")
    Z = model.Z[a].reshape(model.n_states, 4, 6, 5)[:, 0, 2, :].sum(axis=1)
    expected = (b0 @ model.T[a]) * Z
    np.testing.assert_allclose(m.tick(21 * TICK)[1], expected / expected.sum())


def test_mdp_publishes_the_most_likely_pomdp_state(ff, model):
    p, d = modes.make("pomdp", ff, model), modes.make("mdp", ff, model)
    for m in (p, d):
        for t in range(1, 41):
            m.on_localization(t * TICK, (6.3, 4.0, 0.0), COV)  # table B
            m.on_labels("activity", t * TICK, ("idle", "leave"), (0.1, 0.9))
        m.on_executed("goto_table_b", "succeeded", TICK, 40 * TICK)
    bp, bd = p.tick(41 * TICK)[1], d.tick(41 * TICK)[1]
    k = int(np.argmax(bp))
    assert ff.fusion.states[k] == "table_b_absent"
    expected = np.zeros_like(bp)
    expected[k] = 1.0
    np.testing.assert_array_equal(bd, expected)


def test_make_names_the_modes(ff, model):
    with pytest.raises(ValueError, match="unknown mode 'fpmodp'; did you mean 'fpomdp'"):
        modes.make("fpmodp", ff)
    with pytest.raises(ValueError, match="needs the kb's compiled POMDP"):
        modes.make("pomdp", ff)


# --------------------------------------------------------------------------------- property

_labels = {"speech": ("silence", "want", "no", "a", "b", "yes"), "activity": ("point_a", "point_b", "wave", "idle", "leave")}


@st.composite
def _events(draw):
    kind = draw(st.sampled_from(("loc", "speech", "activity", "ft", "executed", "act", "tick")))
    if kind == "act":
        return kind, draw(st.sampled_from(("ask", "ask_where", "verify_a", "verify_b", "idle", "greet")))
    if kind == "loc":
        x, y = draw(st.floats(-1, 9)), draw(st.floats(-1, 7))
        a, b, c = draw(st.floats(1e-4, 2.0)), draw(st.floats(1e-4, 2.0)), draw(st.floats(-0.99, 0.99))
        cxy = c * (a * b) ** 0.5
        return kind, ((x, y, 0.0), ((a, cxy, 0.0), (cxy, b, 0.0), (0.0, 0.0, 0.1)))
    if kind in ("speech", "activity"):
        labels = _labels[kind]
        chosen = draw(st.lists(st.sampled_from(labels), min_size=1, max_size=len(labels), unique=True))
        if kind == "speech" and "silence" not in chosen:
            chosen.append("silence")
        w = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=len(chosen), max_size=len(chosen)))) + 1e-9
        return kind, (tuple(chosen), tuple(w / w.sum()))
    if kind == "ft":
        return kind, (0.0, 0.0, draw(st.floats(-20, 20)), 0.0, 0.0, 0.0)
    if kind == "executed":
        return kind, (draw(st.sampled_from(ACTIONS)), draw(st.sampled_from(tracker.OUTCOMES)))
    return kind, draw(st.integers(0, 40))


ACTIONS = ("idle", "goto_wait", "goto_counter", "goto_table_a", "goto_table_b", "ask_want_cup", "ask_where",
           "verify_a", "verify_b", "monitor_activity", "pick", "place")


@settings(max_examples=40, deadline=None)
@given(events=st.lists(_events(), min_size=1, max_size=40), mode_name=st.sampled_from(modes.MODES))
def test_any_valid_input_keeps_the_belief_a_distribution(ff, model, events, mode_name):
    m = modes.make(mode_name, ff, model)
    now = 0
    start = 0
    for kind, arg in events:
        try:
            if kind == "loc":
                m.on_localization(now, *arg)
            elif kind == "speech":
                m.on_labels("speech", now, *arg)
            elif kind == "activity":
                m.on_labels("activity", now, *arg)
            elif kind == "ft":
                m.on_force_torque(now, arg)
            elif kind == "executed":
                m.on_executed(*arg, start, now)
                start = now
            elif kind == "act":
                m.on_act(now, arg)
            else:
                now += arg * TICK
        except Rejected:
            pass  # refused inputs change nothing; what is left must still be a distribution
        report, b = m.tick(now)
        assert _is_distribution(b)
        assert all(_is_distribution(p) for p in report.state.probs)


def test_a_report_without_an_utterance_only_keeps_the_stream_alive():
    """Eq. 5 steps per utterance: a 'heard nothing' report (Speech.heard False) must not count as
    a measurement, however its n-best reads, while a heard utterance moves the dialogue."""
    from layers import kb
    from layers.filter import features, modes

    ff = features.build(kb.load(kb.find("waiter")))
    quiet, heard, none = (modes.make("fpomdp", ff) for _ in range(3))
    quiet.on_labels("speech", 0, ("silence", "want"), (0.1, 0.9), heard=False)
    heard.on_labels("speech", 0, ("silence", "want"), (0.1, 0.9), heard=True)
    dialogue = [m.tick(0)[0].state["dialogue"] for m in (quiet, heard, none)]
    assert dialogue[0] == dialogue[2]
    assert dialogue[1]["cup_a"] > 2 * dialogue[2]["cup_a"]


def test_an_activity_report_the_camera_did_not_see_is_no_evidence():
    """Activity is reported every tick; one with ``seen=False`` is the recogniser's prior and
    must leave the activity filter predicting (fpomdp) and be no observation (pomdp)."""
    from layers import kb
    from layers.filter import features, modes

    sc = kb.load(kb.find("waiter"))
    ff = features.build(sc)
    blind, looked, none = (modes.make("fpomdp", ff) for _ in range(3))
    blind.on_labels("activity", 0, ("idle", "leave"), (0.9, 0.1), heard=False)
    looked.on_labels("activity", 0, ("idle", "leave"), (0.9, 0.1), heard=True)
    activity = [m.tick(0)[0].state["activity"] for m in (blind, looked, none)]
    assert activity[0] == activity[2] and activity[1] != activity[2]
    classic = modes.make("pomdp", ff, kb.compile_model(sc)[0])
    classic.on_labels("activity", 0, ("idle", "leave"), (0.9, 0.1), heard=False)
    assert classic.observation(0, 50_000_000)[[s.name for s in ff.sources].index("activity")] is None
