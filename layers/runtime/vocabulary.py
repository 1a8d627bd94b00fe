"""The run's shared flags, defined once: every process and command that takes one takes this one.

A run is described by a few words that several processes need: the scenario, the controller,
the seed, the rate, the simulated minutes, the world and the speech recogniser's backend.
:data:`RUN_FLAGS` defines each (spelling, type, default, help) once; the process registry
(:mod:`layers.runtime.processes`) says which of them each process takes, ``layers run NAME``
adds exactly those to its parser and ``layers launch`` passes exactly those on.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from typing import Any

from layers.controllers import CONTROLLERS, DEFAULT


def parse_rate(text: str) -> float | None:
    """``--rate``: a positive factor of real time (``1``, ``20``) or ``max`` (None: as fast as the
    system follows, DESIGN.md "Time")."""
    if text == "max":
        return None
    try:
        rate = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number or 'max'") from None
    if not (rate > 0 and math.isfinite(rate)):
        raise argparse.ArgumentTypeError(f"rate must be > 0 (or 'max'), got {text}")
    return rate


def parse_minutes(text: str) -> float:
    try:
        minutes = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number of minutes") from None
    if not (minutes > 0 and math.isfinite(minutes)):
        raise argparse.ArgumentTypeError(f"minutes must be > 0, got {text}")
    return minutes


SPEECH_BACKENDS = ("calibrated", "sphinx")
"""The speech process's recognisers (``sim.recognizer_node``): the calibrated generative model
(``sim.recognizer``) or PocketSphinx on synthesised speech (``sim.sphinx_node``)."""


@dataclass(frozen=True)
class RunFlag:
    """One flag of the run: ``--{name}`` with these argparse keywords; ``none`` is how a parsed
    value of None is written on a command line (``--rate max``), if it means something."""

    name: str
    kwargs: dict[str, Any] = field(default_factory=dict)
    none: str | None = None

    def text(self, value: object) -> str | None:
        """``value`` (parsed) as it is given on a command line; None: not given."""
        if value is None:
            return self.none
        return str(value)

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def dest(self) -> str:
        return self.name.replace("-", "_")


RUN_FLAGS: dict[str, RunFlag] = {f.name: f for f in (
    RunFlag("scenario", dict(default="waiter", metavar="SCENARIO",
                             help="kb scenario: a name (layers kb list) or a directory (default: %(default)s)")),
    RunFlag("controller", dict(default=DEFAULT, choices=tuple(CONTROLLERS),
                               help="the run's controller (DESIGN.md, Controllers): "
                                    + ", ".join(CONTROLLERS) + " (default: %(default)s)")),
    RunFlag("seed", dict(type=int, default=0, metavar="K",
                         help="seed of the run's random numbers (default: %(default)s)")),
    RunFlag("rate", dict(type=parse_rate, default=1.0, metavar="R|max",
                         help="at most R simulated seconds per wall second, or 'max' (default: 1, real time)"),
            none="max"),
    RunFlag("minutes", dict(type=parse_minutes, default=None, metavar="M",
                            help="stop after M minutes of simulated time (default: run until stopped)")),
    RunFlag("world", dict(default=None, metavar="NAME",
                          help="the scenario's world variant (world.toml: e.g. quiet, cafeteria, loud; "
                               "default: the scenario's default)")),
    RunFlag("speech_backend", dict(default=None, choices=SPEECH_BACKENDS,
                                   help="the speech recogniser: calibrated, the generative model (default), or "
                                        "sphinx, PocketSphinx on synthesised speech in cafeteria noise "
                                        "(pip install '.[asr]', apt-get install espeak-ng)")),
)}


def complete_scenarios(prefix: str = "", **_: Any) -> list[str]:
    """Shell completion of a scenario argument (argcomplete's completer protocol): the names of
    the scenarios on the search path (``layers kb list``) starting with ``prefix``."""
    from layers.kb.library import scenarios

    return [s.name for s in scenarios() if s.name.startswith(prefix)]


def scenario_argument(action: argparse.Action) -> argparse.Action:
    """``action`` (a scenario argument) completed with the known scenario names."""
    setattr(action, "completer", complete_scenarios)
    return action


def add_run_flags(parser: argparse.ArgumentParser, names: tuple[str, ...], title: str = "the run",
                  **defaults: Any) -> None:
    """Add the run flags ``names`` (keys of :data:`RUN_FLAGS`) to ``parser``, in one group;
    ``defaults`` overrides some defaults (``layers demo`` runs 3 minutes at ``--rate max``)."""
    g = parser.add_argument_group(title)
    for name in names:
        f = RUN_FLAGS[name]
        kwargs = dict(f.kwargs)
        if name in defaults:
            kwargs["default"] = defaults[name]
            kwargs["help"] = kwargs["help"].split(" (default")[0] + " (default: %(default)s)"
        action = g.add_argument(f.flag, dest=f.dest, **kwargs)
        if name == "scenario":
            scenario_argument(action)


def values(args: argparse.Namespace) -> dict[str, object]:
    """The run flags ``args`` has, by name (their parsed values)."""
    return {name: getattr(args, f.dest) for name, f in RUN_FLAGS.items() if hasattr(args, f.dest)}


def describe(vals: dict[str, object]) -> dict[str, str]:
    """The run's description (``name -> text``) for a recording's metadata, from parsed values."""
    out = {}
    for name, value in vals.items():
        text = RUN_FLAGS[name].text(value)
        if text is not None:
            out[name] = text
    return out
