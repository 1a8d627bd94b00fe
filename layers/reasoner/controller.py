"""Controllers by name: a belief in, an action and its value out (DESIGN.md, "Controllers").

======== ============================================================ ===========================
name     decision                                                      policy it needs
======== ============================================================ ===========================
fpomdp   a* = actions[argmax_k alpha_k · b], V(b) = max_k alpha_k · b    alpha vectors (any solver)
pomdp    the same policy; only the belief differs (the filter's Bayes
         update with the static model instead of fused feature filters)
mdp      s* = argmax_s b(s); a* = argmax_a Q[a, s*], V = Q[a*, s*]      Q of the ``mdp`` solver
hpomdp   top-down through the action hierarchy (seed 000, 3.4): at     a hierarchical policy
         each task the local policy's child at b, until a primitive;   (``--solver hpomdp``)
         V = the root's value; the tasks traversed are ``path``
fsm      no reasoner: the sequencer runs the ``fsm`` program
======== ============================================================ ===========================

Ties go to the lowest index (vector, then state, then action). :meth:`Controller.decide`
checks the belief where it enters: the state names must be the model's, in the model's order,
and the probabilities a distribution; otherwise :class:`BeliefError` names the first problem.
Pure: no I/O, no clock.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from layers import controllers
from layers.pomdp.hpomdp import HierarchicalPolicy
from layers.pomdp.model import Pomdp
from layers.suggest import suggest
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

PROB_TOLERANCE = 1e-6


class ControllerError(ValueError):
    """A controller cannot be built: unknown name, not available, or the wrong kind of policy."""


class BeliefError(ValueError):
    """A belief does not fit the model: wrong state names or order, or not a distribution.

    ``reason`` is a short fixed phrase (a counter key); the message has the details.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"belief {reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Choice:
    """The action chosen (index and name), the value the policy gives the belief, and for a
    hierarchical policy the abstract tasks traversed to it (root first)."""

    action: int
    name: str
    value: float
    path: tuple[str, ...] = ()


def check_belief(states: Sequence[str], expected: Sequence[str], probs: Sequence[float]) -> np.ndarray:
    """The belief as an array (S,) in the model's state order; :class:`BeliefError` unless
    ``states`` is ``expected`` and ``probs`` is a distribution (finite, >= 0, sums to 1)."""
    if tuple(states) != tuple(expected):
        if len(states) != len(expected):
            raise BeliefError("has the wrong states",
                              f"{len(states)} states, the model has {len(expected)}")
        i = next(i for i, (a, b) in enumerate(zip(states, expected)) if a != b)
        if set(states) == set(expected):
            raise BeliefError("has the states in another order",
                              f"state {i} is '{states[i]}', the model's is '{expected[i]}'")
        unknown = next(s for s in states if s not in expected)
        raise BeliefError("names an unknown state",
                          f"'{unknown}' is not a state of the model{suggest(unknown, list(expected))}")
    b = np.asarray(probs, dtype=float)
    if b.shape != (len(expected),):
        raise BeliefError("is not a distribution", f"{b.size} probabilities for {len(expected)} states")
    if not np.all(np.isfinite(b)):
        bad = expected[int(np.argmin(np.isfinite(b)))]
        raise BeliefError("is not a distribution", f"probability of '{bad}' is not finite")
    if np.any(b < 0.0):
        k = int(np.argmin(b))
        raise BeliefError("is not a distribution", f"probability of '{expected[k]}' is {float(b[k])!r} < 0")
    total = float(b.sum())
    if abs(total - 1.0) > PROB_TOLERANCE:
        raise BeliefError("is not a distribution", f"probabilities sum to {total!r}, expected 1")
    return b


class Controller:
    """Decides with an alpha-vector policy (``alpha``), on the most likely state (``mls``) or
    top-down through a hierarchical policy (``hierarchical``)."""

    def __init__(self, name: str, states: Sequence[str], actions: Sequence[str], *,
                 vectors: np.ndarray | None = None, vector_actions: np.ndarray | None = None,
                 Q: np.ndarray | None = None, hierarchical: HierarchicalPolicy | None = None) -> None:
        self.name = name
        self.states = tuple(states)
        self.actions = tuple(actions)
        if sum(x is not None for x in (vectors, Q, hierarchical)) != 1:
            raise ControllerError(f"controller '{name}': give alpha vectors, Q or a hierarchical policy (one of them)")
        self.kind = "alpha" if vectors is not None else "mls" if Q is not None else "hierarchical"
        self._H = hierarchical
        if vectors is not None:
            self._V = np.ascontiguousarray(vectors, dtype=float)
            self._A = np.asarray(vector_actions, dtype=np.int64)
        else:
            self._Q = np.ascontiguousarray(Q, dtype=float)

    def decide(self, states: Sequence[str], probs: Sequence[float]) -> Choice:
        """The choice for the belief ``probs`` over ``states`` (checked, see :func:`check_belief`)."""
        b = check_belief(states, self.states, probs)
        return self.decide_array(b)

    def decide_array(self, b: np.ndarray) -> Choice:
        """The choice for a checked belief array (S,) in the model's state order."""
        if self._H is not None:  # kind 'hierarchical'
            a, path, value = self._H.decide(b)
            return Choice(a, self.actions[a], value, path)
        if self.kind == "alpha":
            scores = self._V @ b  # alpha_k · b for every k
            k = int(np.argmax(scores))
            a, value = int(self._A[k]), float(scores[k])
        else:
            s = int(np.argmax(b))
            a = int(np.argmax(self._Q[:, s]))
            value = float(self._Q[a, s])
        return Choice(a, self.actions[a], value)


def check_controller(name: str) -> str:
    """``name`` if the reasoner can run that controller (layers.controllers), else
    :class:`ControllerError` saying why."""
    try:
        c = controllers.controller(name)
    except controllers.UnknownController as e:
        raise ControllerError(str(e)) from None
    if not c.reasoner:
        raise ControllerError(f"controller '{name}' needs no reasoner: the sequencer runs it on its own")
    return name


def make_controller(name: str, policy: AlphaPolicy | HierarchicalPolicy, model: Pomdp) -> Controller:
    """The controller ``name`` over ``policy`` for ``model`` (see the module doc)."""
    check_controller(name)
    policy.check(model.n_states, model.n_actions)
    if (name == "hpomdp") != isinstance(policy, HierarchicalPolicy):
        raise ControllerError(
            f"controller 'hpomdp' needs a hierarchical policy (solve with --solver hpomdp)" if name == "hpomdp" else
            f"controller '{name}' needs a flat policy, got a hierarchical one (it is the hpomdp controller's)")
    if isinstance(policy, HierarchicalPolicy):
        if tuple(policy.actions) != tuple(model.actions):
            raise ControllerError(f"hierarchical policy: made for actions {list(policy.actions)}, the model has "
                                  f"{list(model.actions)}")
        return Controller(name, model.states, model.actions, hierarchical=policy)
    mls = policy.meta.get("execution") == "most-likely-state"
    if name == "mdp":
        if not mls:
            raise ControllerError(
                f"controller 'mdp' needs the MDP's Q-values (a policy of solver 'mdp'), got a policy of solver "
                f"'{policy.meta.get('solver', 'unknown')}'; solve with --solver mdp")
        Q = np.full((model.n_actions, model.n_states), -np.inf)
        Q[policy.actions] = policy.vectors
        missing = [model.actions[a] for a in range(model.n_actions) if np.isneginf(Q[a, 0])]
        if missing:
            raise ControllerError(f"controller 'mdp': the policy has no Q-values for action(s) {', '.join(missing)}")
        return Controller(name, model.states, model.actions, Q=Q)
    if mls:
        log.warning("controller '%s' with an MDP policy: its Q-values are read as alpha vectors (QMDP)", name)
    return Controller(name, model.states, model.actions, vectors=policy.vectors, vector_actions=policy.actions)
