"""The controllers a run can be under (DESIGN.md, "Controllers"; seed 001, VI.B): one table.

========== =============================== =========== ================================================
controller belief the filter makes          reasoner    decision
========== =============================== =========== ================================================
fsm        fused feature filters (fpomdp)  no          a finite state machine (the kb's ``fsm`` program)
mdp        classic POMDP's, most likely    yes         MDP policy on the most likely state
pomdp      classic POMDP's (Bayes, static) yes         POMDP policy
fpomdp     fused feature filters           yes         the same POMDP policy
hpomdp     fused feature filters           yes         hierarchical policy, top-down (seed 000)
========== =============================== =========== ================================================

Everything else (the filter's mode, whether launch starts a reasoner, what the sequencer does,
the experiments' list) is read from :data:`CONTROLLERS`.
"""

from __future__ import annotations

from dataclasses import dataclass

from layers.suggest import suggest


@dataclass(frozen=True)
class Controller:
    name: str
    filter_mode: str
    """The filter's mode for this controller: ``fpomdp``, ``pomdp`` or ``mdp`` (layers.filter.modes)."""
    reasoner: bool
    """Whether a reasoner decides (else the sequencer runs the finite state machine)."""
    label: str
    """How tables and plots name it (the paper's spelling)."""
    available: bool = True
    """False while the controller is designed but not built (say so instead of failing later)."""


CONTROLLERS: dict[str, Controller] = {c.name: c for c in (
    Controller("fsm", "fpomdp", False, "FSM"),
    Controller("mdp", "mdp", True, "MDP"),
    Controller("pomdp", "pomdp", True, "POMDP"),
    Controller("fpomdp", "fpomdp", True, "fPOMDP"),
    Controller("hpomdp", "fpomdp", True, "H-POMDP"),
)}
DEFAULT = "fpomdp"


class UnknownController(ValueError):
    """A controller name that is not in the table, or one that is not built yet."""


def controller(name: str) -> Controller:
    """The controller ``name``; :class:`UnknownController` with a suggestion, or saying it is not built."""
    c = CONTROLLERS.get(name)
    if c is None:
        raise UnknownController(f"unknown controller '{name}'{suggest(name, CONTROLLERS)}; expected one of "
                                f"{', '.join(CONTROLLERS)}")
    if not c.available:
        raise UnknownController(f"controller '{name}' is not available yet: the hierarchical policy (H-POMDP, "
                                f"seed 000) is not built; use one of "
                                f"{', '.join(n for n, k in CONTROLLERS.items() if k.available)}")
    return c


def available() -> tuple[str, ...]:
    """The names of the controllers that can be run."""
    return tuple(n for n, c in CONTROLLERS.items() if c.available)
