"""The simulated world of a kb scenario: its map and its people, from the knowledge base.

The simulator and the model must describe the same cafeteria, so the world is built from the
scenario the filter and the reasoner load (pure: a :class:`layers.kb.Scenario` in, plain data
out; no file is read here):

- :func:`layout_for`: the base layout (:func:`sim.layout.default_layout`: room, furniture,
  cups, landmarks) with the kb's navigation graph (``navigation.toml``) as the robot's graph, so
  ``DriveToPos`` drives to exactly the kb's nodes along the kb's edges;
- the people, recognisers and ambient conditions are the scenario's world (:mod:`sim.worlds`,
  ``[world]``), not its model's ``[params]``: the robot's model may change, the world may not;
- :func:`true_categories`: the kb categories of what really is (ground truth under
  ``sim/truth/...``), for scoring beliefs against the truth;
- :func:`check_vocabulary`: the kb's observation sources ``speech`` and ``activity`` use
  exactly the labels of the simulated recognisers (:mod:`sim.recognizer`), or a
  :class:`~layers.kb.KbError` names the file, the source and the difference.
"""

from __future__ import annotations

import logging

from layers.kb import KbError, Scenario
from layers.suggest import suggest
from sim.layout import Layout, LayoutError, default_layout
from sim.recognizer import ACTIVITY_LABELS, SPEECH_LABELS

log = logging.getLogger(__name__)

RECOGNIZER_LABELS: dict[str, tuple[str, ...]] = {"speech": SPEECH_LABELS, "activity": ACTIVITY_LABELS}
"""kb observation source -> the labels of the simulated recogniser that produces it."""

def layout_for(scenario: Scenario, base: Layout | None = None) -> Layout:
    """``base`` (default: :func:`default_layout`) with the scenario's navigation graph.

    Node positions and edges come from the kb; each node keeps the base layout's heading if it
    has one (else it faces the furniture it serves, see :meth:`Layout.with_graph`). A scenario
    without a navigation graph gets ``base`` unchanged.
    """
    base = base or default_layout()
    nav = scenario.navigation
    if nav is None:
        log.info("scenario '%s' has no navigation graph: the simulator keeps its own", scenario.name)
        return base
    nodes = {n.name: (n.x_m, n.y_m) for n in nav.nodes}
    edges = tuple((e.a, e.b) for e in nav.edges)
    try:
        return base.with_graph(nodes, edges)
    except LayoutError as e:
        raise nav.where.error(f"the navigation graph does not fit the simulated room: {e}") from None


INTENT_CATEGORY = {"absent": "absent", "none": "no_cup", "cup_a": "cup_a", "cup_b": "cup_b"}
"""sim/truth/intent (sim/people.py; "absent" while nobody is there) -> the kb's dialogue category."""
GESTURE_CATEGORY = {"leave": "none", "idle": "idle", "wave": "wave", "point_a": "point_a", "point_b": "point_b"}
"""sim/truth/gesture -> the kb's activity category (a person leaving or gone is no activity)."""


def true_categories(location: str, holding: bool, intent: str, gesture: str) -> dict[str, str]:
    """The waiter kb's category of each feature for the simulator's truth: ``location`` (the
    category of the region the true pose is in), whether the robot holds a cup, the person's
    intent and gesture (names of :mod:`sim.people`). Unknown names raise ``ValueError``."""
    if intent not in INTENT_CATEGORY or gesture not in GESTURE_CATEGORY:
        raise ValueError(f"truth: intent '{intent}' or gesture '{gesture}' unknown (expected one of "
                         f"{list(INTENT_CATEGORY)} and {list(GESTURE_CATEGORY)})")
    activity = "none" if intent == "absent" else GESTURE_CATEGORY[gesture]
    return {"location": location, "holding": "cup" if holding else "none",
            "dialogue": INTENT_CATEGORY[intent], "activity": activity}


def check_vocabulary(scenario: Scenario) -> None:
    """Raise :class:`KbError` unless sources ``speech`` and ``activity`` have the recognisers' labels.

    Order does not matter (the recognisers publish label -> probability); every label must be
    there and nothing else.
    """
    names = [s.name for s in scenario.sources]
    for source, labels in RECOGNIZER_LABELS.items():
        if source not in names:
            raise KbError(_file(scenario, "sources"), "sources",
                          f"no observation source '{source}'{suggest(source, names)} (sources: {names}); the "
                          f"simulated {source} recogniser publishes labels {list(labels)}")
        src = scenario.source(source)
        missing = [c for c in labels if c not in src.categories]
        extra = [c for c in src.categories if c not in labels]
        if missing or extra:
            parts = []
            if extra:
                hints = "".join(suggest(c, missing) for c in extra[:1])
                parts.append(f"unknown to the recogniser: {extra}{hints}")
            if missing:
                parts.append(f"missing: {missing}")
            raise src.where.error(f"categories {list(src.categories)} differ from the simulated {source} "
                                  f"recogniser's labels {list(labels)} ({'; '.join(parts)})", "categories")


def _file(scenario: Scenario, section: str):
    path = scenario.files.get(section) if scenario.files else None
    return path if path is not None else scenario.root
