"""The ``reasoner`` process: answers ``{ns}/reasoner/decide`` with the scenario's policy.

``layers run reasoner --scenario waiter --controller fpomdp`` compiles the scenario's model
(:func:`layers.kb.compile_model`), gets its policy (:mod:`layers.reasoner.policy_store`: the
``--policy`` file, else the cache, else ``kb/{scenario}/policy.npz`` if it was solved for this
very model, else a solve by ``--solver`` for ``--time-limit`` seconds, then cached), and serves:

- ``reasoner/decide`` (queryable): :class:`DecideRequest` in, :class:`Decision` out, with the
  action's name, the policy's value of the belief and the belief's stamp;
- ``reasoner/decision``: every decision made, published as it is answered.

A belief that does not fit the model (other state names or order, not a distribution) is
answered with the bus's error reply (the querier gets :class:`~layers.transport.bus.QueryError`)
and counted in :attr:`ReasonerNode.rejected`; the node goes on. With ``--improve``, an
:class:`Improver` keeps solving in a background thread and swaps in each policy guaranteed to be
better (it competes for the CPU and the GIL with the decisions: see benchmarks/reasoner.py).

The shipped policy is written, with the model's fingerprint, by
``python -m layers.reasoner.policy_store kb/waiter --solver NAME --time-limit S``; it must be
written again whenever the kb changes the model (tests/reasoner checks that it still matches).
"""

from __future__ import annotations

import argparse
import logging
import threading
from pathlib import Path

from layers.pomdp import solvers
from layers.pomdp.model import Pomdp
from layers.suggest import suggest
from layers.pomdp.policy import AlphaPolicy
from layers.reasoner import policy_store
from layers.reasoner.controller import (
    BeliefError, Controller, ControllerError, check_controller, make_controller,
)
from layers.transport.bus import Bus, Handle
from layers.transport.messages import DecideRequest, Decision
from layers.transport.node import Node

log = logging.getLogger(__name__)

DECIDE = "reasoner/decide"
DECISION = "reasoner/decision"
HIERARCHICAL = "hpomdp"
"""The solver name of H-POMDP policies (``layers solve --solver hpomdp``)."""
HIERARCHICAL_POLICY = "policy-hpomdp.npz"
"""The hierarchical policy shipped with a scenario, beside its flat ``policy.npz``."""


class ReasonerNode(Node):
    """Serves decisions of ``controller`` (built over ``loaded.policy`` for ``model``)."""

    name = "reasoner"

    def __init__(self, model: Pomdp, controller: Controller, loaded: policy_store.Loaded,
                 improver: "Improver | None" = None) -> None:
        self.model = model
        self.controller = controller
        self.loaded = loaded
        self.improver = improver
        self.decisions = 0
        self.improvements = 0
        self.rejected: dict[str, int] = {}
        self._bus: Bus | None = None
        self._handles: list[Handle] = []

    def swap(self, policy: AlphaPolicy) -> None:
        """Use ``policy`` from now on (called from the improver's thread: one assignment, so a
        decision is made wholly with the old controller or wholly with the new one)."""
        controller = make_controller(self.controller.name, policy, self.model)
        self.loaded = policy_store.Loaded(policy, "improved", self.loaded.path, str(policy.meta.get("solver")),
                                          self.loaded.fingerprint)
        self.controller = controller
        self.improvements += 1

    @property
    def source(self) -> str:
        """Where the policy came from: ``file``, ``cache``, ``kb``, ``solved`` or ``improved``."""
        return self.loaded.source

    def start(self, bus: Bus) -> None:
        self._bus = bus
        self._handles.append(bus.queryable(DECIDE, DecideRequest, self._decide))
        if self.improver is not None:
            self.improver.start(self.swap)
        log.info("reasoner (%s, policy from %s, solver %s, %d vectors) answers %s/%s", self.controller.name,
                 self.loaded.source, self.loaded.solver, len(self.loaded.policy), bus.namespace, DECIDE)

    def _decide(self, request: DecideRequest) -> Decision:
        belief = request.belief
        controller = self.controller  # read once: the improver may swap it meanwhile
        try:
            choice = controller.decide(belief.states, belief.probs)
        except BeliefError as exc:
            self.rejected[exc.reason] = self.rejected.get(exc.reason, 0) + 1
            log.warning("decide at %d ns: %s", request.stamp_ns, exc)
            raise  # the bus counts it and sends the error reply
        decision = Decision(stamp_ns=request.stamp_ns, action=choice.name, value=choice.value,
                            belief_stamp_ns=belief.stamp_ns, path=choice.path)
        self.decisions += 1
        if self._bus is not None:
            self._bus.publish(DECISION, decision)
        return decision

    def close(self) -> None:
        if self.improver is not None:
            self.improver.stop()
        for h in reversed(self._handles):
            h.close()
        self._handles.clear()
        self._bus = None


class Improver:
    """``--improve``: solve again in a background thread, the time limit doubling each round
    (``first_limit_s`` * 2, * 4, ... for ``rounds`` rounds, or until a policy says it converged),
    and hand each policy that is *guaranteed* better to ``swap``, after caching it.

    Guaranteed: the new policy is a lower bound (meta ``bound`` = ``lower``, as point-based
    solvers give) and its value at the initial belief beats that of the policy in use (which
    counts as -inf unless it is a lower bound itself). The solvers of :mod:`layers.pomdp.solvers`
    cannot be interrupted, so :meth:`stop` lets a running round finish in its daemon thread and
    drops its result.
    """

    def __init__(self, model: Pomdp, solver: str, first_limit_s: float, current: AlphaPolicy, *,
                 cache_file: Path | None, fingerprint: str, rounds: int = 6, solve=solvers.solve) -> None:
        self.model, self.solver, self.first_limit_s = model, solver, first_limit_s
        self.cache_file, self.fingerprint, self.rounds, self._solve = cache_file, fingerprint, rounds, solve
        self.best = _guaranteed(current, model)
        self.rounds_done = 0
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, swap) -> None:
        self._thread = threading.Thread(target=self._run, args=(swap,), name="reasoner-improve", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def _run(self, swap) -> None:
        try:
            limit = self.first_limit_s
            for _ in range(self.rounds):
                limit *= 2
                solved = self._solve(self.model, self.solver, policy_store.limits(limit))
                self.rounds_done += 1
                if self._stop.is_set():
                    return
                value = _guaranteed(solved.policy, self.model)
                if value > self.best:
                    log.info("improved policy (%s, %g s): value %.6g > %.6g at the initial belief",
                             self.solver, limit, value, self.best)
                    self.best = value
                    policy = AlphaPolicy(solved.policy.vectors, solved.policy.actions,
                                         {**solved.policy.meta, "fingerprint": self.fingerprint, "solver": self.solver})
                    if self.cache_file is not None:
                        try:
                            policy_store.save(policy, self.cache_file, self.model, self.solver, self.fingerprint)
                        except OSError as exc:
                            log.warning("cannot cache the improved policy in %s: %s", self.cache_file, exc)
                    swap(policy)
                if solved.policy.meta.get("converged"):
                    return
        except Exception:  # a failing solver must not take the serving process down
            log.exception("improving the policy failed; the policy in use stays")
        finally:
            self.done.set()


def _guaranteed(policy: AlphaPolicy, model: Pomdp) -> float:
    """The value at the initial belief that ``policy`` is guaranteed to reach (-inf if unknown)."""
    return policy.value(model.initial) if policy.meta.get("bound") == "lower" else float("-inf")


# -- the process ---------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The reasoner's own flags (the run's ``--scenario`` and ``--controller``, its decision rule,
    come from the process registry)."""
    parser.add_argument("--solver", default=None, metavar="NAME",
                        help="solver when no policy is found (default: the best point-based solver "
                             "registered, else fib; 'mdp' for --controller mdp)")
    parser.add_argument("--time-limit", type=float, default=60.0, metavar="S",
                        help="seconds the solver may take (default: %(default)s)")
    parser.add_argument("--policy", default=None, metavar="FILE", help="use this policy file (must fit the model)")
    parser.add_argument("--improve", action="store_true",
                        help="keep solving in the background (time limit doubling) and switch to each policy "
                             "guaranteed to be better (a point-based solver's lower bound)")
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help=f"policy cache directory (default: ${policy_store.ENV}, "
                             f"else {policy_store.DEFAULT_CACHE})")


def build(scenario: str | Path, controller: str, *, solver: str | None = None, time_limit_s: float | None = 60.0,
          policy: str | Path | None = None, cache: str | Path | None = None, improve: bool = False,
          solve=None) -> ReasonerNode:
    """A :class:`ReasonerNode` for ``scenario`` (the policy is found or solved here, before any bus)."""
    from layers import kb

    check_controller(controller)
    if improve and controller == "mdp":
        raise ControllerError("--improve: the mdp controller's policy is exact; there is nothing to improve")
    root = kb.find(scenario)
    model, _ = kb.compile_model(kb.load(root))
    if controller == "mdp":
        if solver not in (None, "mdp"):
            raise ControllerError(f"controller 'mdp' runs the MDP policy; --solver {solver} does not give one "
                                  "(leave --solver out, or use --solver mdp)")
        solver = "mdp"
    if controller == "hpomdp":
        if solver not in (None, HIERARCHICAL):
            raise ControllerError(f"controller 'hpomdp' runs a hierarchical policy; --solver {solver} does not "
                                  "give one (leave --solver out: each subtask is solved as the hierarchy says)")
        if improve:
            raise ControllerError("--improve: the hpomdp controller's hierarchical policy is not improved in the "
                                  "background; solve it with 'layers solve SCENARIO --solver hpomdp'")
        solver = HIERARCHICAL
        if solve is None:
            try:
                solve = policy_store.hierarchical_solve(root)
            except policy_store.PolicyMismatch as exc:
                raise ControllerError(str(exc)) from None
    solver = solver or policy_store.default_solver()
    if solver not in solvers.SOLVERS and solver != HIERARCHICAL:
        raise ControllerError(f"--solver: unknown solver '{solver}'{suggest(solver, list(solvers.SOLVERS))}; "
                              f"expected one of {', '.join(solvers.SOLVERS)}")
    kb_policy = {"mdp": None, "hpomdp": root / HIERARCHICAL_POLICY}.get(controller, root / "policy.npz")
    kwargs = {} if solve is None else {"solve": solve}
    loaded = policy_store.load_or_solve(model, solver=solver, time_limit_s=time_limit_s,
                                        cache=policy_store.cache_dir(cache), policy_path=policy,
                                        kb_policy=kb_policy, **kwargs)
    improver = None
    if improve:
        if not isinstance(loaded.policy, AlphaPolicy):
            raise ControllerError(f"--improve: the policy from {loaded.path} is hierarchical; only a flat "
                                  "policy is improved in the background")
        cache_file = policy_store.cache_path(policy_store.cache_dir(cache), loaded.fingerprint, solver)
        improver = Improver(model, solver, time_limit_s or 1.0, loaded.policy, fingerprint=loaded.fingerprint,
                            cache_file=cache_file, **({} if solve is None else {"solve": solve}))
    return ReasonerNode(model, make_controller(controller, loaded.policy, model), loaded, improver)


def make_node(args: argparse.Namespace) -> ReasonerNode:
    """The node of ``layers run reasoner`` from its parsed flags."""
    return build(args.scenario, args.controller, solver=args.solver, time_limit_s=args.time_limit,
                 policy=args.policy, cache=args.cache, improve=args.improve)
