"""The knowledge base: scenario files (TOML) -> typed objects -> a rule-compiled POMDP.

- :func:`load` reads ``kb/{scenario}/*.toml`` into a validated, frozen :class:`Scenario`
  (format: :mod:`layers.kb.loader`; rules: :mod:`layers.kb.rule`).
- :func:`compile_model` applies the model rules (seed 001, section V) and returns the
  :class:`~layers.pomdp.model.Pomdp` and a :class:`CompileReport` (rules applied and their
  effect, sizes, non-zeros, and the per-feature factors for the simulator).

Every problem in a kb file raises :class:`KbError`, naming file, line, key and what was expected.
"""

from layers.kb.errors import KbError
from layers.kb.loader import find, load, load_hierarchy
from layers.kb.rules import CompileReport, Factor, RuleEffect, compile_model
from layers.kb.scenario import Scenario

__all__ = ["KbError", "find", "load", "load_hierarchy", "compile_model", "CompileReport", "Factor", "RuleEffect", "Scenario"]
