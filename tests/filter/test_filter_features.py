"""Building the feature filters from a kb scenario (layers.filter.features)."""

from __future__ import annotations

import dataclasses

import shutil
from pathlib import Path

import numpy as np
import pytest

from layers import kb
from layers.filter import features
from layers.filter.features import FeatureError
from layers.kb.errors import KbError
from layers.filter.fusion import fuse
from layers.filter.region import occupancy

KB = Path(__file__).resolve().parents[2] / "kb" / "waiter"
# the labels of the simulated recognisers (sim/recognizer.py), as the recogniser would announce them
SPEECH = ("silence", "want", "no", "a", "b", "yes")
ACTIVITY = ("point_a", "point_b", "wave", "idle", "leave")


@pytest.fixture(scope="module")
def scenario() -> kb.Scenario:
    return kb.load(KB)


@pytest.fixture(scope="module")
def ff(scenario) -> features.FeatureFilters:
    return features.build(scenario, vocabulary={"speech": SPEECH, "activity": ACTIVITY})


def test_features_follow_the_kb(ff, scenario):
    assert ff.features == ("location", "holding", "dialogue", "activity")
    assert ff.categories == tuple(f.categories for f in scenario.features)
    assert ff.fusion.states == scenario.state_names
    # the belief's factors: location, holding, and dialogue with activity (given it), jointly
    assert ff.factors == ("location", "holding", "dialogue+activity")
    for i, f in enumerate(("location", "holding")):
        np.testing.assert_array_equal(ff.fusion.membership[i], scenario.membership(f).astype(bool))
    g = ff.groups[0]
    assert g.features == ("dialogue", "activity")
    assert [(a.skill, a.param, dict(a.rename)) for a in g.act_skills] == [
        ("SpeakText", "utterance", {}), ("PlaceObject", "location", {"table_a": "serve_a", "table_b": "serve_b"})]
    # the joint states are the pairs the coverage allows: nobody and no activity, or somebody doing something
    assert g.names[0] == "absent|none" and len(g.names) == 1 + 3 * 4
    d, a = scenario.membership("dialogue").astype(bool), scenario.membership("activity").astype(bool)
    np.testing.assert_array_equal(ff.fusion.membership[2], d[:, g.states[:, 0]] & a[:, g.states[:, 1]])


def test_the_joint_hmm_couples_pointing_to_the_wanted_table(ff):
    """Asked where, a person wanting A points at A (0.95 * 0.7 * 0.9 of them), at B (0.95 * 0.7
    * 0.1); wanting no cup, nobody points; nobody there does nothing (the kb's p_answer, p_point,
    p_point_consistent, and p_leave_per_question = 0.05 leaving instead)."""
    g = ff.groups[0]
    row = dict(zip(g.names, g.T[g.act("ask_where"), g.names.index("cup_a|idle")]))
    stay = 1 - 0.05
    assert row["cup_a|point_a"] == pytest.approx(stay * 0.95 * 0.7 * 0.9)
    assert row["cup_a|point_b"] == pytest.approx(stay * 0.95 * 0.7 * 0.1)
    assert row["absent|none"] == pytest.approx(0.05)
    row = dict(zip(g.names, g.T[g.act("ask_where"), g.names.index("no_cup|idle")]))
    assert row == pytest.approx({**{n: 0.0 for n in g.names}, "no_cup|idle": stay, "absent|none": 0.05})
    np.testing.assert_allclose(g.T.sum(axis=2), 1.0)


def test_hmms_take_the_kb_tables_with_o_transposed(ff, scenario):
    d = ff.hmm_for("speech")
    k = scenario.hmms["dialogue"]
    assert (d.feature, d.source, d.stream) == ("dialogue", "speech", "speech")
    np.testing.assert_array_equal(d.hmm.T, k.T)
    np.testing.assert_array_equal(d.hmm.O, np.asarray(k.O).T)  # O[m, s] from the kb's O[s, m]
    assert d.hmm.O[d.hmm.human_acts.index("want"), d.hmm.states.index("cup_a")] == pytest.approx(0.25)
    assert d.hmm.idle == "idle" and d.step_ns == 50_000_000
    assert d.label_index["yes"] == SPEECH.index("yes")
    assert d.act_of["ask_want_cup"] == d.hmm.robot_acts.index("ask")
    assert d.act_of["goto_counter"] == d.hmm.idle_index  # an action the table does not list says nothing
    a = ff.hmm_for("activity")
    assert a.act_of["ask_where"] == a.hmm.robot_acts.index("ask_where")


def test_location_maps_regions_to_categories(ff):
    loc = ff.location
    assert loc.feature == "location"
    assert loc.regions.names == ("wait", "counter", "table_a", "table_b")  # outside = "renormalise"
    p = occupancy(loc.regions, np.array([4.0, 4.6, 0.0]), np.diag([1e-4, 1e-4, 1e-4]))
    assert p[loc.category_index.tolist().index(1)] == pytest.approx(1.0)  # the counter


def test_holding_and_sources(ff):
    h = ff.holding
    assert h.feature == "holding"
    assert [ff.categories[ff.index("holding")][j] for j in h.order] == ["cup", "none"]
    assert h.model.attempt_success == pytest.approx(0.9)  # the kb's p_grasp
    assert dict(h.skill_of) == {"pick": "grasp", "place": "place"}
    assert [(s.name, s.stream, s.background) for s in ff.sources] == [
        ("localisation", "localization", None), ("speech", "speech", "silence"), ("activity", "activity", None)]
    assert dict(ff.feature_of_stream) == {"localization": "location", "force_torque": "holding",
                                          "speech": "dialogue", "activity": "activity"}


def test_initial_feature_state_fuses_to_the_kb_initial_belief(ff, scenario):
    np.testing.assert_allclose(fuse(ff.fusion, ff.initial), scenario.initial_belief())


def test_build_is_a_pure_function(scenario):
    a, b = features.build(scenario), features.build(scenario)
    for x, y in zip(a.initial, b.initial):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.location.regions.cells, b.location.regions.cells)
    np.testing.assert_array_equal(a.hmms[0].hmm.T, b.hmms[0].hmm.T)


def test_a_recogniser_vocabulary_that_differs_from_the_kb_is_an_error(scenario):
    with pytest.raises(FeatureError, match=r"scenario.toml:\d+: \[sources.speech\] the speech recogniser's labels "
                                           r".* not recognised \['yes'\], unknown to the kb \['maybe'\]"):
        features.build(scenario, vocabulary={"speech": SPEECH[:-1] + ("maybe",)})
    with pytest.raises(FeatureError, match="vocabulary for unknown stream 'speeech'; did you mean 'speech'"):
        features.build(scenario, vocabulary={"speeech": SPEECH})


def test_holding_takes_the_kb_sensor_model(ff):
    m = ff.holding.model
    # kb/waiter/holding.toml: the simulated cup's mass and the sensor's noise, not the defaults
    assert (m.cup_mass_kg, m.force_sigma_n, m.slip, m.reliability) == (0.25, 0.5, 0.001, 0.9)


def test_the_holding_filter_is_the_kbs(scenario, ff):
    """Its categories, the held mass and which programs grasp or place: kb/waiter/holding.toml."""
    assert ff.holding.model.categories == ("cup", "none")
    assert dict(ff.holding.skill_of) == {"pick": "grasp", "place": "place"}
    with pytest.raises(FeatureError, match=r"no \[holding\] table: the holding filter of feature\(s\) \['holding'\]"):
        features.build(dataclasses.replace(scenario, holding=None))


def test_the_kb_reads_the_attempts_the_holding_filter_knows():
    from layers.filter import holding
    from layers.kb import loader

    assert loader.HOLDING_ATTEMPTS == holding.ATTEMPTS == ("grasp", "place")


def test_a_holding_program_no_action_runs_is_an_error(tmp_path):
    root = _copy_kb(tmp_path)
    text = (root / "holding.toml").read_text().replace('grasp = ["pick"]', 'grasp = ["pik"]')
    (root / "holding.toml").write_text(text)
    with pytest.raises(KbError, match=r"holding.toml:\d+: \[holding.grasp\] 'pik' is the program of no action; "
                                           r"did you mean 'pick'\?"):
        features.build(kb.load(root))


def test_a_stream_without_an_hmm_is_an_error(scenario):
    with pytest.raises(FeatureError, match=r"no \[hmm.NAME\] table has source 'gaze'"):
        features.build(scenario, streams={"speech": "speech", "activity": "activity", "gaze": "gaze"})


def _copy_kb(tmp_path: Path) -> Path:
    root = tmp_path / "waiter"
    shutil.copytree(KB, root)
    return root


def test_a_kb_without_regions_is_an_error(tmp_path):
    root = _copy_kb(tmp_path)
    (root / "regions.toml").unlink()
    with pytest.raises(FeatureError, match=r"no \[regions\] table"):
        features.build(kb.load(root))


def test_outside_elsewhere_gives_the_rest_to_the_elsewhere_category(tmp_path):
    root = _copy_kb(tmp_path)
    text = (root / "regions.toml").read_text()
    text = text.replace('outside = "renormalise"', 'outside = "elsewhere"\nelsewhere = "wait"')
    text = "\n".join(line for line in text.splitlines() if 'category = "wait"' not in line) + "\n"
    (root / "regions.toml").write_text(text)
    ff = features.build(kb.load(root))
    loc = ff.location
    assert loc.regions.names == ("counter", "table_a", "table_b", "elsewhere")
    assert loc.category_index.tolist() == [1, 2, 3, 0]
    p = occupancy(loc.regions, np.array([0.0, 0.0, 0.0]), np.diag([1e-4, 1e-4, 1e-4]))
    assert p[3] == pytest.approx(1.0)  # far from every cell: 'elsewhere', which is the kb's 'wait'
