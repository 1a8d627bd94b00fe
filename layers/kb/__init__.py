"""The knowledge base: scenario files (TOML) -> typed objects -> a rule-compiled POMDP.

- :func:`find` / :func:`find_model` find a scenario or a model by path or by name: the user's
  ``$LAYERS_KB`` folders, then the ones shipped inside the package (:mod:`layers.kb.library`).
- :func:`load` reads ``kb/{scenario}/*.toml`` into a validated, frozen :class:`Scenario`
  (format: :mod:`layers.kb.loader`; rules: :mod:`layers.kb.rule`).
- :func:`compile_model` applies the model rules (seed 001, section V) and returns the
  :class:`~layers.pomdp.model.Pomdp` and a :class:`CompileReport` (rules applied and their
  effect, sizes, non-zeros, and the per-feature factors for the simulator).

Every problem in a kb file raises :class:`KbError`, naming file, line, key and what was expected.
"""

from layers.kb.errors import KbError
from layers.kb.library import find, find_model, scenarios
from layers.kb.loader import load, load_hierarchy
from layers.kb.rules import CompileReport, Factor, RuleEffect, compile_model
from layers.kb.scenario import Scenario

__all__ = ["KbError", "find", "find_model", "scenarios", "load", "load_hierarchy", "compile_model", "CompileReport", "Factor", "RuleEffect", "Scenario"]
