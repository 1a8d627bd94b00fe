"""Hierarchical POMDPs (seed 000, sections 3.3 to 3.5): bottom-up solving, top-down execution.

Indexing follows :mod:`layers.pomdp.model`: ``T[a, s, s']``, ``Z[a, s', o]``, ``R[a, s]``.

Bottom-up solving (3.3). The tasks of a :class:`~layers.pomdp.hierarchy.Hierarchy` are solved
children first. The subtask P_i of task i is the model restricted to i's children: a primitive
child keeps its rows of T, Z and R; an abstract child ā_j, whose own subtask P_j is already
solved with policy π_j, is parameterised state by state from π_j at the point belief e_s:

    p(s' | s, ā_j) := p(s' | s, π_j(s))        (eq. 5)
    p(o | s, ā_j)  := p(o | s, π_j(s))         (eq. 6)
    R(s, ā_j)      := R(s, π_j(s))             (eq. 7)

where π_j(s) is the primitive action that top-down execution from j reaches at e_s (the action
π_j picks there, followed down while it is abstract; the rows of an abstract action of P_j are
themselves those of that primitive, so this is the paper's recursion). In eq. 6, s is the state
the observation is made in (the arrival state s' of ``Z``), as the paper writes it.

Each subtask may be solved by any solver of :mod:`layers.pomdp.solvers`. A subtask below the
root is queried wherever execution takes the belief (3.4) and at every point belief e_s
(eqs. 5-7), not only where its own actions lead from b_0 (a Put subtask that cannot pick up
would never see a passenger aboard), so by default it is solved from the uniform belief: a
point-based solver optimises the beliefs reachable from its start, and exact solvers do not
care. The root is solved from b_0. With
``Hierarchy.abstraction`` it is first minimised (3.5, :mod:`layers.pomdp.abstraction`), solved
on the smaller model, and its alpha vectors are lifted back to the full state space, so that
every local policy is defined over the full belief space (3.4).

Top-down execution (3.4). At every step, from the root, the local policy of the current task is
queried on the full current belief; its action is either primitive, and executed, or abstract,
and then the policy of that task is queried, until a primitive action comes out. Beliefs are
tracked on the full model (eq. 2) with the primitive action executed. A
:class:`HierarchicalPolicy` is a :class:`~layers.pomdp.policy.Policy` like any other (``act``);
:meth:`HierarchicalPolicy.decide` also gives the abstract actions traversed and the root's value.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Mapping, NamedTuple

import numpy as np

from layers.pomdp import solvers
from layers.pomdp.abstraction import minimise
from layers.pomdp.anytime import Stop
from layers.pomdp.hierarchy import Hierarchy, unmatched_done
from layers.pomdp.model import ModelError, Pomdp, dense_stack
from layers.pomdp.policy import AlphaPolicy
from layers.suggest import suggest

log = logging.getLogger(__name__)

DEFAULT_SOLVER = "exact"
"""The paper's: incremental pruning for every subtask (3.3)."""


class Traversal(NamedTuple):
    """One top-down decision: the primitive action's index, the abstract actions traversed from
    the root down to it (root first, ending before the primitive), and the root's value V(b)."""

    action: int
    path: tuple[str, ...]
    value: float


@dataclass(frozen=True, eq=False)
class LocalPolicy:
    """The policy of one subtask: ``policy``'s vectors are over the model's full state space and
    its actions index ``children`` (names of tasks or of the model's primitive actions)."""

    task: str
    children: tuple[str, ...]
    policy: AlphaPolicy

    def choose(self, B: np.ndarray) -> np.ndarray:
        """Index of the child chosen at each belief (N, S), by the rule the solver asks for
        (alpha vectors, or the most likely state for the ``mdp`` solver)."""
        return np.asarray(solvers.execution_policy(self.policy).act(B)).reshape(-1)


@dataclass(frozen=True, eq=False)
class HierarchicalPolicy:
    """Local policies of every task under ``root``, executed top-down (module doc).

    ``actions`` are the model's primitive action names; ``meta`` says how the hierarchy was
    solved (per subtask: solver, sizes before and after abstraction, time, bounds).
    """

    root: str
    local: Mapping[str, LocalPolicy]
    actions: tuple[str, ...]
    meta: dict = field(default_factory=dict)
    # per task, each child as a task name or the index of a primitive action
    _index: dict[str, list[str | int]] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.root not in self.local:
            raise ModelError(f"hierarchical policy: root '{self.root}' has no local policy")
        sizes = {lp.policy.n_states for lp in self.local.values()}
        if len(sizes) != 1:
            raise ModelError(f"hierarchical policy: local policies have vectors of different lengths {sorted(sizes)}")
        for lp in self.local.values():
            if int(lp.policy.actions.max()) >= len(lp.children):
                raise ModelError(f"hierarchical policy: task '{lp.task}' has an action index "
                                 f"{int(lp.policy.actions.max())} for {len(lp.children)} children")
            kinds: list[str | int] = []
            for c in lp.children:
                if c in self.local:
                    kinds.append(c)
                elif c in self.actions:
                    kinds.append(self.actions.index(c))
                else:
                    raise ModelError(f"hierarchical policy: child '{c}' of task '{lp.task}' is neither a "
                                     "solved task nor a primitive action")
            self._index[lp.task] = kinds

    # sizes ----------------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        return self.local[self.root].policy.n_states

    def __len__(self) -> int:
        """Alpha vectors over all local policies."""
        return sum(len(lp.policy) for lp in self.local.values())

    def check(self, n_states: int, n_actions: int) -> None:
        """Raise unless this policy fits a model of these sizes."""
        if self.n_states != n_states:
            raise ModelError(f"hierarchical policy: vectors have {self.n_states} entries, the model has {n_states} states")
        if len(self.actions) != n_actions:
            raise ModelError(f"hierarchical policy: made for {len(self.actions)} actions, the model has {n_actions}")

    # execution (3.4) ---------------------------------------------------------------------
    def descend(self, task: str, B: np.ndarray) -> np.ndarray:
        """The primitive action reached top-down from ``task`` at each belief of B (N, S)."""
        B = np.atleast_2d(np.asarray(B, dtype=float))
        pick = self.local[task].choose(B)
        out = np.empty(B.shape[0], dtype=np.int64)
        for j in np.unique(pick):
            rows = np.flatnonzero(pick == j)
            child = self._index[task][int(j)]
            out[rows] = self.descend(child, B[rows]) if isinstance(child, str) else child
        return out

    def act(self, B: np.ndarray) -> np.ndarray:
        """One primitive action per belief: (N, S) -> (N,); (S,) -> a scalar array."""
        B = np.asarray(B, dtype=float)
        a = self.descend(self.root, B)
        return a if B.ndim == 2 else a[0]

    def action(self, b: np.ndarray) -> int:
        return int(self.descend(self.root, b)[0])

    def decide(self, b: np.ndarray) -> Traversal:
        """The primitive action at belief b (S,), the tasks traversed (root first) and V_root(b)."""
        b = np.asarray(b, dtype=float)
        path: list[str] = []
        task: str | int = self.root
        while isinstance(task, str):
            path.append(task)
            task = self._index[task][int(self.local[task].choose(b[None, :])[0])]
        return Traversal(int(task), tuple(path), self.value(b))

    def values(self, B: np.ndarray) -> np.ndarray:
        """The root subtask's value V(b) = max_k alpha_k · b."""
        return self.local[self.root].policy.values(B)

    def value(self, b: np.ndarray) -> float:
        return float(self.values(np.asarray(b, dtype=float)))


# bottom-up solving (3.3) -------------------------------------------------------------------
def subtask_model(m: Pomdp, h: Hierarchy, task: str, below: Mapping[str, LocalPolicy]) -> Pomdp:
    """The subtask of ``task``: its children as actions, abstract ones parameterised by eqs. 5-7
    from the already solved policies ``below`` (which must hold every task under ``task``); the
    states where the task is ``done`` absorbing with reward 0 (an extension, module doc of
    :mod:`layers.pomdp.hierarchy`)."""
    children = h.tasks[task].children
    T, Z = dense_stack(m, "T"), dense_stack(m, "Z")
    states = np.arange(m.n_states)
    Ts, Zs, Rs = [], [], []
    for c in children:
        if c in h.tasks:
            pi = HierarchicalPolicy(c, below, m.actions).descend(c, np.eye(m.n_states))  # π_c(s) at e_s
            Ts.append(T[pi, states, :])                  # eq. 5
            Zs.append(Z[pi, states, :])                  # eq. 6 (s the state observed in)
            Rs.append(m.R[pi, states])                   # eq. 7
        else:
            a = m.actions.index(c)
            Ts.append(T[a])
            Zs.append(Z[a])
            Rs.append(m.R[a])
    T_sub, R_sub = np.stack(Ts), np.stack(Rs)
    done = list(h.done_states(task, m.states))
    if done:
        T_sub[:, done, :] = 0.0
        T_sub[:, done, done] = 1.0
        R_sub[:, done] = 0.0
    return Pomdp(states=m.states, actions=children, observations=m.observations, T=T_sub,
                 Z=np.stack(Zs), R=R_sub, discount=m.discount, initial=m.initial,
                 name=f"{m.name}/{task}")


START = ("uniform", "initial")


@dataclass(frozen=True)
class Settings:
    """How each subtask is solved when the hierarchy does not say: the solver, and when it stops
    (``stop``'s precision, if given, where the hierarchy gives none; its time limit and iteration
    cap for every subtask), with the seed passed to every subtask's solver; ``start`` is the
    belief the subtasks below the root are solved from ("uniform", or the model's "initial" b_0;
    module doc)."""

    solver: str = DEFAULT_SOLVER
    stop: Stop = Stop()
    seed: int = 0
    start: str = "uniform"

    def __post_init__(self) -> None:
        if self.start not in START:
            raise ValueError(f"start: {self.start!r}, expected one of {START}")


def solve_subtask(sub: Pomdp, solver: str, precision: float, settings: Settings, abstraction: bool
                  ) -> tuple[AlphaPolicy, dict]:
    """Solve one subtask model (minimised first when ``abstraction``) to ``precision`` within the
    rest of ``settings.stop``; the policy's vectors are over ``sub``'s states. Returns it and a
    report (sizes before and after, solver, times, bounds)."""
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    ab = minimise(sub) if abstraction else None
    model = ab.model if ab is not None else sub
    lim = solvers.Limits(replace(settings.stop, precision=precision), seed=settings.seed)
    s = solvers.solve(model, solver, lim)
    vectors = ab.lift(s.policy.vectors) if ab is not None else s.policy.vectors
    report = {
        "solver": solver, "precision": float(precision),
        "states": sub.n_states, "observations": sub.n_observations, "actions": sub.n_actions,
        "reduced_states": model.n_states, "reduced_observations": model.n_observations,
        "vectors": int(vectors.shape[0]), "lower": s.lower, "upper": s.upper,
        "time_s": time.perf_counter() - start_wall, "cpu_s": time.process_time() - start_cpu,
    }
    meta = {**s.policy.meta, "model": sub.name, "abstraction": report}
    return AlphaPolicy(vectors, s.policy.actions, meta), report


def solve(m: Pomdp, h: Hierarchy, settings: Settings = Settings()) -> HierarchicalPolicy:
    """Solve every subtask of ``h`` bottom-up on ``m`` and return the hierarchical policy.

    Each task's solver and precision are the hierarchy's (per task, else its default), else
    ``settings.stop``'s; the default precision is the solver's (:func:`solvers.default_precision`).
    ``meta["subtasks"]`` lists each subtask's report in solving order.
    """
    if tuple(m.actions) != h.actions:
        raise ModelError(f"hierarchy: made for actions {list(h.actions)}, model '{m.name}' has {list(m.actions)}")
    missed = unmatched_done(h.tasks.values(), m.states)
    if missed is not None:   # a hierarchy built without the model's states (hierarchy.build)
        t, _, p = missed
        raise ModelError(f"hierarchy: task '{t.name}' is done in '{p}', which matches no state of model "
                         f"'{m.name}'{suggest(p, m.states)}")
    local: dict[str, LocalPolicy] = {}
    reports = []
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    uniform = np.full(m.n_states, 1.0 / m.n_states)
    for task in h.bottom_up():
        sub = subtask_model(m, h, task, local)
        if task != h.root and settings.start == "uniform":
            sub = sub.replace(initial=uniform)
        solver = h.solver_of(task, settings.solver)
        given = settings.stop.precision
        precision = h.precision_of(task, given if given is not None else solvers.default_precision(solver))
        policy, report = solve_subtask(sub, solver, precision, settings, h.abstraction)
        local[task] = LocalPolicy(task, h.tasks[task].children, policy)
        reports.append({"task": task, "children": list(h.tasks[task].children), **report})
        log.info("hpomdp: %s: %d -> %d states, %d -> %d observations, %s in %.3f s", task, report["states"],
                 report["reduced_states"], report["observations"], report["reduced_observations"], solver,
                 report["time_s"])
    meta = {
        "solver": "hpomdp", "model": m.name, "root": h.root, "abstraction": h.abstraction,
        "subtasks": reports, "time_s": time.perf_counter() - start_wall,
        "cpu_s": time.process_time() - start_cpu,
    }
    return HierarchicalPolicy(h.root, local, m.actions, meta)


def with_meta(p: HierarchicalPolicy, **extra: object) -> HierarchicalPolicy:
    """The same policy with ``extra`` added to its meta."""
    return replace(p, meta={**p.meta, **extra}, _index={})
