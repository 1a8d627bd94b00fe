"""The simulated world of a kb scenario: its people, recognisers and background conditions.

The world is fixed before controllers are compared and lives in one place, the scenario's
``[world]`` table (``kb/waiter/world.toml``): the people's behaviour (:class:`HumanBehaviour`),
the speech and activity recognisers' accuracy models (:class:`~sim.recognizer.Accuracy`) and the
ambient noise and occlusion processes (:class:`~sim.ambient.Ambient`). It is not the robot's
model (``[params]``, the HMMs), which may change to make the robot decide better.

``[world.variants.NAME]`` tables override the base numbers key by key (a dotted path such as
``ambient.noise.mean``); :func:`world_for` picks one by name (``--world``), else ``default``.
A scenario without a ``[world]`` table gets the simulator's defaults. Pure: a
:class:`layers.kb.Scenario` in, a :class:`WorldSpec` out; every error is a
:class:`~layers.kb.KbError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from layers.kb import KbError, Scenario
from layers.suggest import suggest
from sim.ambient import Ambient, OrnsteinUhlenbeck
from sim.people import HumanBehaviour, PeopleError
from sim.recognizer import Accuracy, RecognizerError, activity_accuracy, speech_accuracy

DEFAULT = "cafeteria"

SPEECH_KEYS = ("bias", "distance_weight", "noise_weight", "sigma", "q_min", "q_max")
ACTIVITY_KEYS = ("bias", "range_weight", "occlusion_weight", "sigma", "q_min", "q_max")
PROCESS_KEYS = ("mean", "reversion_per_s", "sigma")
SECTIONS = ("people", "speech", "activity", "ambient")


@dataclass(frozen=True)
class WorldSpec:
    """One world: its name, the people, both recognisers' accuracy and the ambient processes."""

    name: str
    behaviour: HumanBehaviour
    speech: Accuracy
    activity: Accuracy
    noise: OrnsteinUhlenbeck
    occlusion: OrnsteinUhlenbeck

    def ambient(self) -> Ambient:
        """The ambient conditions at the start of a run (each at its process's mean)."""
        return Ambient(self.noise.mu, self.occlusion.mu, self.noise, self.occlusion)


def default_world() -> WorldSpec:
    """The simulator's own defaults (a scenario without a ``[world]`` table)."""
    a = Ambient()
    return WorldSpec("default", HumanBehaviour(), speech_accuracy(), activity_accuracy(), a.noise_process,
                     a.occlusion_process)


def names(scenario: Scenario) -> tuple[str, ...]:
    """The variants the scenario's world defines."""
    world = scenario.reserved.get("world")
    variants = world.get("variants", {}) if isinstance(world, Mapping) else {}
    return tuple(variants) if isinstance(variants, Mapping) else ()


def world_for(scenario: Scenario, name: str | None = None) -> WorldSpec:
    """The world ``name`` of ``scenario`` (its ``default`` if None); see the module docstring."""
    world = scenario.reserved.get("world")
    if world is None:
        if name not in (None, "default"):
            raise KbError(scenario.root, ("world",), f"no [world] table, so there is no world '{name}'")
        return default_world()
    path = _file(scenario)
    if not isinstance(world, Mapping):
        raise KbError(path, ("world",), "expected a table")
    for k in world:
        if k not in ("default", "variants", *SECTIONS):
            raise KbError(path, ("world", k), f"unknown key '{k}'{suggest(k, ('default', 'variants', *SECTIONS))}")
    variants = world.get("variants", {})
    if not isinstance(variants, Mapping):
        raise KbError(path, ("world", "variants"), "expected a table of variants")
    chosen = name if name is not None else world.get("default", DEFAULT)
    if chosen not in variants:
        raise KbError(path, ("world", "variants"), f"no world '{chosen}'{suggest(str(chosen), list(variants))}; "
                      f"expected one of {list(variants)}")
    base = {k: world[k] for k in SECTIONS if k in world}
    merged = _merge(path, base, variants[chosen], ("world", "variants", str(chosen)))
    return _spec(path, str(chosen), merged)


def _merge(path, base: Mapping, over: Any, key: tuple) -> dict:
    """``base`` with ``over``'s leaves put in, each of which must exist in ``base``."""
    if not isinstance(over, Mapping):
        raise KbError(path, key, "expected a table of overrides")
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.items()}
    for k, v in over.items():
        if k not in out:
            raise KbError(path, (*key, k), f"overrides '{k}', which the base world does not define"
                          f"{suggest(k, list(out))}")
        out[k] = _merge(path, out[k], v, (*key, k)) if isinstance(out[k], Mapping) else v
    return out


def _number(path, key: tuple, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise KbError(path, key, f"{value!r} is not a finite number")
    return float(value)


def _table(path, key: tuple, value: Any, allowed: tuple[str, ...]) -> dict[str, float]:
    if not isinstance(value, Mapping):
        raise KbError(path, key, "expected a table")
    for k in value:
        if k not in allowed:
            raise KbError(path, (*key, k), f"unknown key '{k}'{suggest(k, allowed)}; expected one of {list(allowed)}")
    missing = [k for k in allowed if k not in value]
    if missing:
        raise KbError(path, key, f"missing {missing}")
    return {k: _number(path, (*key, k), value[k]) for k in allowed}


def _spec(path, name: str, w: Mapping) -> WorldSpec:
    d = default_world()
    behaviour = d.behaviour
    if "people" in w:
        fields = tuple(f.name for f in dataclasses.fields(HumanBehaviour))
        people = w["people"]
        if not isinstance(people, Mapping):
            raise KbError(path, ("world", "people"), "expected a table")
        given = {}
        for k, v in people.items():
            if k not in fields:
                raise KbError(path, ("world", "people", k), f"not a behaviour of the simulated people"
                              f"{suggest(k, fields)}; expected one of {list(fields)}")
            given[k] = _number(path, ("world", "people", k), v)
            try:
                dataclasses.replace(behaviour, **{k: given[k]})
            except PeopleError as e:
                raise KbError(path, ("world", "people", k), str(e)) from None
        behaviour = dataclasses.replace(behaviour, **given)
    speech, activity = d.speech, d.activity
    try:
        if "speech" in w:
            s = _table(path, ("world", "speech"), w["speech"], SPEECH_KEYS)
            speech = Accuracy(s["bias"], (s["distance_weight"], s["noise_weight"]), s["sigma"], s["q_min"], s["q_max"])
        if "activity" in w:
            a = _table(path, ("world", "activity"), w["activity"], ACTIVITY_KEYS)
            activity = Accuracy(a["bias"], (a["range_weight"], a["occlusion_weight"]), a["sigma"], a["q_min"],
                                a["q_max"])
    except RecognizerError as e:
        raise KbError(path, ("world",), str(e)) from None
    noise, occlusion = d.noise, d.occlusion
    if "ambient" in w:
        amb = w["ambient"]
        if not isinstance(amb, Mapping):
            raise KbError(path, ("world", "ambient"), "expected a table")
        for k in amb:
            if k not in ("noise", "occlusion"):
                raise KbError(path, ("world", "ambient", k), f"unknown process '{k}'"
                              f"{suggest(k, ('noise', 'occlusion'))}; expected noise or occlusion")
        procs = {}
        for k in ("noise", "occlusion"):
            if k in amb:
                p = _table(path, ("world", "ambient", k), amb[k], PROCESS_KEYS)
                if not (0.0 <= p["mean"] <= 1.0 and p["reversion_per_s"] > 0 and p["sigma"] >= 0):
                    raise KbError(path, ("world", "ambient", k), f"mean {p['mean']:g} must be in [0, 1], "
                                  f"reversion_per_s {p['reversion_per_s']:g} > 0 and sigma {p['sigma']:g} >= 0")
                procs[k] = OrnsteinUhlenbeck(p["mean"], p["reversion_per_s"], p["sigma"])
        noise, occlusion = procs.get("noise", noise), procs.get("occlusion", occlusion)
    return WorldSpec(name, behaviour, speech, activity, noise, occlusion)


def _file(scenario: Scenario):
    path = scenario.files.get("world") if scenario.files else None
    return path if path is not None else scenario.root
