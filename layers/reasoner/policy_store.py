"""Where the reasoner's policy comes from: a given file, the cache, the kb, or a fresh solve.

This is the reasoner's one module with file I/O. A policy is tied to the model it was solved
for by the model's fingerprint (:func:`layers.pomdp.model.fingerprint`, a SHA-256 of names and
numbers), which :func:`save` writes into the policy's meta beside the solver's name::

    {cache}/{fingerprint[:16]}-{solver}.npz      the cache file of one model and solver

:func:`load_or_solve` looks, in this order, for

1. ``policy_file`` if given: it must fit the model (state and action names, sizes) and, when it
   records a fingerprint, carry the model's; otherwise :class:`PolicyMismatch` is raised (never
   a silent fallback: the user asked for that file);
2. the cache file of (model, solver);
3. the policy shipped with the scenario (``kb/{scenario}/policy.npz``, and
   ``policy-hpomdp.npz`` for the hpomdp controller's hierarchical policy), if its fingerprint
   is the model's (a kb edited since it was solved is not used);
4. a fresh solve by ``solver`` for ``time_limit_s`` seconds, written to the cache (atomically:
   a temporary file renamed into place, so a reader never sees half a file).

A cache or kb file that is unreadable or does not match is logged and skipped, not fatal.
The result, :class:`Loaded`, says which source it was (``file``, ``cache``, ``kb``, ``solved``).
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

from layers.errors import PartsError
from layers.pomdp import hpomdp, policy_file, solvers
from layers.pomdp.anytime import Stop
from layers.pomdp.hpomdp import HierarchicalPolicy, with_meta
from layers.pomdp.model import Pomdp, fingerprint
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

ENV = "LAYERS_CACHE"
"""Environment variable naming the cache directory (``--cache`` overrides it)."""

DEFAULT_CACHE = Path("~/.cache/layers/policies")

POINT_BASED = (solvers.DEFAULT, "sarsop", "hsvi", "perseus", "pbvi")
"""Point-based solvers, best first (``layers solve``'s default first); the reasoner's default
solver is the first registered one, else ``fib``."""

SOURCES = ("file", "cache", "kb", "solved")
"""Where a policy came from (the reasoner adds "improved" for one swapped in by --improve)."""

PRECISION = 1e-6
"""The precision the reasoner solves to, whatever the solver: its time limit is what stops a
point-based solver (the precision the registry's limits gave by default before they took a Stop)."""


def limits(time_limit_s: float | None) -> solvers.Limits:
    """The limits of the reasoner's solves: :data:`PRECISION` within ``time_limit_s``."""
    return solvers.Limits(Stop(time_limit_s, PRECISION))


class PolicyMismatch(PartsError):
    """A policy file does not belong to the model; names the file and the difference."""

    _parts = ("path", "problem")

    def __init__(self, path: str | os.PathLike, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


@dataclass(frozen=True)
class Loaded:
    """A policy, where it came from (one of :data:`SOURCES`), its file and solver."""

    policy: AlphaPolicy | HierarchicalPolicy
    source: str
    path: Path | None
    solver: str
    fingerprint: str


def default_solver(registered: Mapping[str, object] | None = None) -> str:
    """The best registered point-based solver (:data:`POINT_BASED` order), else ``fib``."""
    registered = solvers.SOLVERS if registered is None else registered
    return next((s for s in POINT_BASED if s in registered), "fib")


def cache_dir(given: str | os.PathLike | None = None, env: Mapping[str, str] | None = None) -> Path:
    """``given`` (``--cache``), else ``$LAYERS_CACHE``, else ``~/.cache/layers/policies``."""
    env = os.environ if env is None else env
    raw = given if given is not None else env.get(ENV) or DEFAULT_CACHE
    return Path(raw).expanduser()


def cache_path(directory: str | os.PathLike, model_fingerprint: str, solver: str) -> Path:
    """``{directory}/{fingerprint[:16]}-{solver}.npz``."""
    if not solver or "/" in solver or solver.startswith("."):
        raise ValueError(f"solver name {solver!r} cannot name a cache file")
    return Path(directory) / f"{model_fingerprint[:16]}-{solver}.npz"


def save(policy: AlphaPolicy | HierarchicalPolicy, path: str | os.PathLike, model: Pomdp, solver: str,
         model_fingerprint: str | None = None) -> Path:
    """Write ``policy`` for ``model`` to ``path`` (atomically), its meta recording the model's
    fingerprint and the solver; creates the directory. Returns the path."""
    path = Path(path)
    fp = model_fingerprint or fingerprint(model)
    meta = {**policy.meta, "fingerprint": fp, "solver": policy.meta.get("solver", solver)}
    meta.setdefault("model", model.name)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o644)  # mkstemp makes it private; a policy is no secret
    try:
        if isinstance(policy, HierarchicalPolicy):
            policy_file.save_hierarchical(with_meta(policy, **meta), tmp, model=model)
        else:
            policy_file.save(AlphaPolicy(policy.vectors, policy.actions, meta), tmp, model=model)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    log.info("saved policy (%d vectors, solver %s) to %s", len(policy), meta["solver"], path)
    return path


def load_checked(path: str | os.PathLike, model: Pomdp, model_fingerprint: str, *,
                 require_fingerprint: bool) -> AlphaPolicy | HierarchicalPolicy:
    """Read ``path`` and check it is ``model``'s policy, else :class:`PolicyMismatch`.

    Names and sizes are checked by :func:`policy_file.load`; the fingerprint, when the file
    records one, must be the model's; with ``require_fingerprint`` it must be recorded.
    """
    try:
        policy = policy_file.load_any(path, model=model)
    except FileNotFoundError:
        raise PolicyMismatch(path, "no such policy file") from None
    except (policy_file.PolicyFileError, ValueError) as exc:
        raise PolicyMismatch(path, f"does not fit model '{model.name}': {exc}") from None
    recorded = policy.meta.get("fingerprint")
    if recorded is None:
        if require_fingerprint:
            raise PolicyMismatch(path, "records no model fingerprint, so it cannot be matched to the model")
        log.warning("%s: records no model fingerprint; its state and action names fit model '%s', "
                    "its numbers cannot be checked", path, model.name)
    elif recorded != model_fingerprint:
        raise PolicyMismatch(path, f"was solved for a model with fingerprint {str(recorded)[:16]}..., not "
                             f"model '{model.name}' ({model_fingerprint[:16]}...): the model changed since; "
                             "solve it again or drop --policy")
    return policy


def load_or_solve(model: Pomdp, *, solver: str, time_limit_s: float | None, cache: str | os.PathLike,
                  policy_path: str | os.PathLike | None = None, kb_policy: str | os.PathLike | None = None,
                  solve: Callable[[Pomdp, str, solvers.Limits], solvers.Solved] = solvers.solve,
                  ) -> Loaded:
    """The policy of ``model``: from ``policy_path``, the cache, ``kb_policy`` or ``solve`` (see
    the module doc). ``solve`` is :func:`layers.pomdp.solvers.solve` unless a test counts calls."""
    fp = fingerprint(model)
    if policy_path is not None:
        p = load_checked(policy_path, model, fp, require_fingerprint=False)
        return Loaded(p, "file", Path(policy_path), str(p.meta.get("solver", "unknown")), fp)
    cached = cache_path(cache, fp, solver)
    for source, path in (("cache", cached), ("kb", kb_policy)):
        if path is None or not Path(path).is_file():
            continue
        try:
            p = load_checked(path, model, fp, require_fingerprint=True)
        except PolicyMismatch as exc:
            log.warning("not using the %s policy: %s", source, exc)
            continue
        if source == "kb" and p.meta.get("solver") not in (None, solver):
            log.info("using the kb policy solved by %s (asked for %s): %s", p.meta.get("solver"), solver, path)
        log.info("policy from %s: %s", source, path)
        return Loaded(p, source, Path(path), str(p.meta.get("solver", solver)), fp)
    log.info("solving model '%s' with %s for at most %s s", model.name, solver,
             "unlimited" if time_limit_s is None else f"{time_limit_s:g}")
    solved = solve(model, solver, limits(time_limit_s))
    meta = {**solved.policy.meta, "lower": solved.lower, "upper": solved.upper, "fingerprint": fp}
    meta.setdefault("solver", solver)
    policy = _with_meta(solved.policy, meta)
    try:
        save(policy, cached, model, solver, fp)
    except OSError as exc:
        log.warning("cannot cache the policy in %s: %s", cached, exc)
    return Loaded(policy, "solved", cached, solver, fp)


def _with_meta(policy: AlphaPolicy | HierarchicalPolicy, meta: dict) -> AlphaPolicy | HierarchicalPolicy:
    if isinstance(policy, HierarchicalPolicy):
        return with_meta(policy, **meta)
    return AlphaPolicy(policy.vectors, policy.actions, meta)


def hierarchical_solve(root: str | os.PathLike) -> Callable[[Pomdp, str, solvers.Limits], solvers.Solved]:
    """A ``solve`` for :func:`load_or_solve` that solves scenario ``root``'s action hierarchy
    (its ``[hierarchy]`` table) bottom-up, each subtask for at most the time limit."""
    from layers import kb

    sc = kb.load(Path(root))
    hierarchy = sc.hierarchy
    if hierarchy is None:
        raise PolicyMismatch(Path(root), "the scenario has no [hierarchy] table, which the hpomdp controller needs "
                             "(add one: hierarchy.toml)")

    def solve(model: Pomdp, _solver: str, limits: solvers.Limits) -> solvers.Solved:
        p = hpomdp.solve(model, hierarchy, hpomdp.Settings(stop=Stop(limits.stop.time_limit_s)))
        return solvers.Solved(p, None, None)  # type: ignore[arg-type]  # Solved.policy is typed flat (pomdp/solvers.py)

    return solve


def ship(root: str | os.PathLike, solver: str, time_limit_s: float | None) -> Loaded:
    """Solve scenario ``root`` (a kb directory) with ``solver`` and write ``root/policy.npz``,
    the policy the reasoner uses when its fingerprint is the model's."""
    from layers import kb

    model, _ = kb.compile_model(kb.load(Path(root)))
    solved = solvers.solve(model, solver, limits(time_limit_s))
    meta = {**solved.policy.meta, "lower": solved.lower, "upper": solved.upper}
    policy = AlphaPolicy(solved.policy.vectors, solved.policy.actions, meta)
    path = save(policy, Path(root) / "policy.npz", model, solver)
    return Loaded(load_checked(path, model, fingerprint(model), require_fingerprint=True), "solved", path, solver,
                  fingerprint(model))


def main(argv: list[str] | None = None) -> int:
    """``python -m layers.reasoner.policy_store kb/waiter --solver fib --time-limit 60``: ship a policy."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m layers.reasoner.policy_store",
        description="Solve a kb scenario and write its policy.npz (with the model's fingerprint).")
    parser.add_argument("scenario", help="kb scenario directory, e.g. kb/waiter")
    parser.add_argument("--solver", default=None,
                        help="solver (default: the best registered point-based one, else fib)")
    parser.add_argument("--time-limit", type=float, default=60.0, metavar="S")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    got = ship(args.scenario, args.solver or default_solver(), args.time_limit)
    p = got.policy
    print(f"{got.path}: {len(p)} vectors by {got.solver}, lower {p.meta.get('lower')}, upper {p.meta.get('upper')}, "
          f"fingerprint {got.fingerprint[:16]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
