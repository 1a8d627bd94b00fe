# PYTHON_ARGCOMPLETE_OK
"""The ``layers`` command: one entry point, one subcommand per job.

Only this module (and each layer's ``node.py``) touches files, the clock and the terminal; the
math it calls takes arrays and returns arrays.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Sequence

# One BLAS thread: the solvers multiply many small matrices, which threaded OpenBLAS made a
# hundred times slower on a loaded two-core machine (12 ms instead of 60 us). Set before numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from layers.runtime.vocabulary import scenario_argument  # noqa: E402

log = logging.getLogger("layers")

EPILOG_SOLVE = """example:
  layers solve tiger --out tiger.npz                (a shipped model by name: layers kb list; the default solver, hybrid)
  layers solve tiger --solver qmdp --out tiger-qmdp.npz
  layers solve taxi --solver hpomdp --out taxi.npz      (with the model's hierarchy, taxi.hierarchy.toml)
  layers solve waiter --solver hpomdp --out waiter-h.npz      (a scenario: its rules, and its [hierarchy])
  layers solve my/Hallway2.pomdp --time-limit 10 --json      (a .POMDP file of yours)
"""
EPILOG_EVALUATE = """example:
  layers evaluate tiger tiger.npz --runs 5000 --horizon 100 --seed 1     (after layers solve tiger --out tiger.npz)
  layers evaluate my/Hallway.pomdp hallway.policy --json     (your model and a SARSOP .policy file)
"""


class CliError(ValueError):
    """A problem the user can fix; printed as one line, exit status 2."""


# models and policies ---------------------------------------------------------------------
def load_model(path: str):
    """A model from a Cassandra ``.POMDP`` file or a kb scenario directory (compiled by its rules)."""
    from layers.pomdp import cassandra

    from layers import kb

    p = Path(path)
    if not p.exists() and p.parent == Path("."):   # a name: a shipped or $LAYERS_KB scenario, else a model
        names = [f.name for f in kb.scenarios()]
        p = kb.find(path) if path in names else kb.find_model(path)
    if p.is_dir():
        model, _ = kb.compile_model(kb.load(p))
        return model
    if not p.exists():
        raise CliError(f"{path}: no such file or scenario directory")
    return cassandra.read(p)


HIERARCHICAL = "hpomdp"
"""The solver name of H-POMDP (seed 000): the subtasks of a hierarchy, each by its own solver."""


def load_hierarchy(model_path: str, model, given: str | None):
    """The action hierarchy for ``model``: the file ``given`` (--hierarchy), else the scenario's
    ``[hierarchy]`` table (a kb directory), else ``NAME.hierarchy.toml`` beside ``NAME.pomdp``."""
    from layers import kb

    if given is not None:
        return kb.load_hierarchy(given, model.actions, model.states)
    p = Path(model_path)
    if p.is_dir():
        h = kb.load(p).hierarchy
        if h is None:
            raise CliError(f"{model_path}: the scenario has no [hierarchy] table; add one (hierarchy.toml) "
                           "or give --hierarchy FILE")
        return h
    beside = p.with_name(f"{p.stem}.hierarchy.toml")
    if beside.is_file():
        return kb.load_hierarchy(beside, model.actions, model.states)
    others = sorted(x.name for x in p.parent.glob(f"{p.stem}.*.toml"))
    raise CliError(f"{model_path}: --solver {HIERARCHICAL} needs an action hierarchy: give --hierarchy FILE or "
                   f"write {beside.name} beside the model" + (f" (found {', '.join(others)})" if others else ""))


def _write_policy(policy, path: str, model, lower: float | None = None, upper: float | None = None) -> None:
    from layers.pomdp import policy_file
    from layers.pomdp.hpomdp import HierarchicalPolicy, with_meta
    from layers.pomdp.model import fingerprint
    from layers.pomdp.policy import AlphaPolicy

    if isinstance(policy, HierarchicalPolicy):
        if path.endswith(".policy"):
            raise CliError(f"{path}: SARSOP's .policy format holds one set of alpha vectors, not a hierarchy of "
                           "them; write it in our format instead (e.g. policy.npz)")
        policy_file.save_hierarchical(with_meta(policy, fingerprint=fingerprint(model)), path, model=model)
        return
    if path.endswith(".policy"):
        if policy.meta.get("execution") == "most-likely-state":
            raise CliError(f"{path}: this policy is executed on the most likely state, which SARSOP's "
                           ".policy format cannot record; write it in our format instead (e.g. policy.npz)")
        policy_file.write_sarsop(policy, path, model_name=model.name)
    else:
        # the model's fingerprint lets the reasoner take this file as the policy of that model
        meta = {**policy.meta, "fingerprint": fingerprint(model), "lower": lower, "upper": upper}
        policy_file.save(AlphaPolicy(policy.vectors, policy.actions, meta), path, model=model)


# solve -----------------------------------------------------------------------------------
class _Progress:
    """Prints a progress line at most once a second, to stderr, for long solves."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.last = time.monotonic()

    def __call__(self, iteration: int, gap: float, elapsed_s: float, **extra: float) -> None:
        now = time.monotonic()
        if self.enabled and now - self.last >= 1.0:
            self.last = now
            more = "".join(f"  {k} {v:.6g}" if isinstance(v, float) else f"  {k} {v}" for k, v in extra.items())
            print(f"  {elapsed_s:7.1f} s  iteration {iteration:6d}  gap {gap:.3g}{more}", file=sys.stderr)


def cmd_solve(args: argparse.Namespace) -> int:
    from layers.pomdp import solvers
    from layers.pomdp.anytime import Stop

    args.solver = args.solver or solvers.DEFAULT
    names = [*solvers.SOLVERS, HIERARCHICAL]
    if args.solver not in names:
        from layers.suggest import suggest

        raise CliError(
            f"--solver: unknown solver '{args.solver}'{suggest(args.solver, names)}; expected one of {', '.join(names)}"
        )
    if args.hierarchy is not None and args.solver != HIERARCHICAL:
        raise CliError(f"--hierarchy: only --solver {HIERARCHICAL} uses an action hierarchy")
    t0 = time.perf_counter()
    model = load_model(args.model)
    t_load = time.perf_counter() - t0
    if not args.json:
        print(f"{args.model}: {model.n_states} states, {model.n_actions} actions, "
              f"{model.n_observations} observations, discount {model.discount:g} (read in {t_load:.2f} s)")
    if model.discount >= 1.0 and args.horizon is None:
        raise CliError(f"{args.model}: discount is 1, so no infinite-horizon value exists; "
                       "give --horizon H to solve for H steps")
    if args.solver == HIERARCHICAL:
        return _solve_hierarchical(args, model)
    precision = args.precision if args.precision is not None else solvers.default_precision(args.solver)
    lim = solvers.Limits(Stop(args.time_limit, precision, progress=_Progress(not args.json)), args.horizon)
    t1 = time.perf_counter()
    result = solvers.solve(model, args.solver, lim)
    elapsed = time.perf_counter() - t1
    if args.out:
        _write_policy(result.policy, args.out, model, result.lower, result.upper)
    compact = result.policy.meta.get("compact") or {}
    summary = {
        "model": args.model,
        "solver": args.solver,
        "states": model.n_states,
        "actions": model.n_actions,
        "observations": model.n_observations,
        "lower": result.lower,
        "upper": result.upper,
        "time_s": round(elapsed, 6),
        "alpha_vectors": len(result.policy),
        "alpha_vectors_solved": compact.get("from", len(result.policy)),
        "compact_s": compact.get("time_s"),
        "policy": args.out,
        "value": result.policy.value(model.initial),
        "bound": result.policy.meta.get("bound"),
        "converged": result.policy.meta.get("converged"),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        fmt = lambda v: "unknown" if v is None else f"{v:.6g}"  # noqa: E731
        print(f"{args.solver}: lower {fmt(result.lower)}, upper {fmt(result.upper)} at the initial belief, "
              f"{len(result.policy)} alpha vectors, {elapsed:.2f} s"
              + ("" if summary["converged"] in (None, True) else " (stopped before converging)"))
        if compact:
            print(f"  compacted from {compact['from']} vectors in {compact['time_s']:.2f} s (included above): the "
                  f"first maxima at {compact['beliefs']} beliefs of {compact['rounds']} rounds of simulated runs")
        if args.out:
            print(f"policy written to {args.out}")
    return 0


def _solve_hierarchical(args: argparse.Namespace, model) -> int:
    """``solve --solver hpomdp``: every subtask bottom-up, then a table of their sizes."""
    from layers.pomdp import hpomdp
    from layers.pomdp.anytime import Stop

    if args.horizon is not None:
        raise CliError(f"--horizon: --solver {HIERARCHICAL} solves the discounted infinite-horizon subtasks")
    h = load_hierarchy(args.model, model, args.hierarchy)
    settings = hpomdp.Settings(stop=Stop(args.time_limit, args.precision))
    t1 = time.perf_counter()
    policy = hpomdp.solve(model, h, settings)
    elapsed = time.perf_counter() - t1
    if args.out:
        _write_policy(policy, args.out, model)
    keys = ("task", "solver", "precision", "actions", "states", "reduced_states", "observations",
            "reduced_observations", "vectors", "time_s")
    subtasks = [{k: r[k] for k in keys} for r in policy.meta["subtasks"]]
    summary = {
        "model": args.model, "solver": HIERARCHICAL, "states": model.n_states, "actions": model.n_actions,
        "observations": model.n_observations, "lower": None, "upper": None, "time_s": round(elapsed, 6),
        "alpha_vectors": len(policy), "policy": args.out, "value": policy.value(model.initial),
        "bound": None, "converged": None, "root": h.root, "subtasks": subtasks,
    }
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{'task':<16} {'solver':<8} {'actions':>7} {'states':>12} {'observations':>14} {'vectors':>7} {'time':>9}")
    for r in subtasks:
        print(f"{r['task']:<16} {r['solver']:<8} {r['actions']:>7} {r['states']:>5} -> {r['reduced_states']:<4} "
              f"{r['observations']:>6} -> {r['reduced_observations']:<5} {r['vectors']:>7} {r['time_s']:>8.3f}s")
    print(f"{HIERARCHICAL}: {len(subtasks)} subtasks solved bottom-up in {elapsed:.2f} s, {len(policy)} alpha vectors; "
          f"root value {summary['value']:.6g} at the initial belief (an estimate on the root's abstract model, "
          "not a bound)")
    if args.out:
        print(f"policy written to {args.out}")
    return 0


# evaluate --------------------------------------------------------------------------------
def cmd_evaluate(args: argparse.Namespace) -> int:
    from layers.pomdp import policy_file, simulate, solvers

    model = load_model(args.model)
    if not Path(args.policy).exists():
        raise CliError(f"{args.policy}: no such file")
    policy = policy_file.load_any(args.policy)
    policy.check(model.n_states, model.n_actions)
    rule = solvers.execution_policy(policy)  # type: ignore[arg-type]  # a hierarchical one passes through (typed flat in pomdp/solvers.py)
    t0 = time.perf_counter()
    ev = simulate.evaluate(model, rule, runs=args.runs, horizon=args.horizon, rng=np.random.default_rng(args.seed))
    elapsed = time.perf_counter() - t0
    out = {"mean": ev.mean, "ci95": ev.ci95, "runs": ev.runs, "horizon": ev.horizon,
           "seed": args.seed, "time_s": round(elapsed, 6)}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{args.policy} on {args.model}: mean discounted return {ev.mean:.6g} ± {ev.ci95:.3g} (95%), "
              f"{ev.runs} runs of {ev.horizon} steps, seed {args.seed}, {elapsed:.2f} s")
    return 0


# kb --------------------------------------------------------------------------------------
def cmd_kb_list(args: argparse.Namespace) -> int:
    from layers import kb
    from layers.kb.library import ENV, models as shipped_models, search_path

    found = kb.scenarios()
    models = [{"name": m.stem, "path": str(m)} for m in shipped_models()]
    if args.json:
        print(json.dumps({"scenarios": [{"name": f.name, "path": str(f.path), "description": f.description}
                                        for f in found], "models": models,
                          "search_path": [str(p) for p in search_path()]}))
        return 0
    width = max((len(f.name) for f in found), default=4)
    print("scenarios:")
    for f in found:
        print(f"  {f.name:{width}s}  {f.description}  ({f.path})")
    print("models: " + ", ".join(m["name"] for m in models))
    print(f"search path (${ENV} first, then the shipped ones): " + os.pathsep.join(str(p) for p in search_path()))
    return 0


def cmd_kb_check(args: argparse.Namespace) -> int:
    from layers import kb

    root = kb.find(args.scenario)
    t0 = time.perf_counter()
    model, report = kb.compile_model(kb.load(root))
    elapsed = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"scenario": str(root), "states": list(model.states), "actions": list(model.actions),
                          "observations": list(model.observations), **report.to_dict(), "time_s": round(elapsed, 6)}))
    else:
        print(f"{root}: loaded and compiled in {elapsed:.2f} s")
        for line in report.lines():
            print(line)
    return 0


def cmd_kb_export(args: argparse.Namespace) -> int:
    from layers import kb
    from layers.pomdp import cassandra

    root = kb.find(args.scenario)
    model, _ = kb.compile_model(kb.load(root))
    cassandra.write(model, args.out)
    print(f"{root}: {model.n_states} states, {model.n_actions} actions, {model.n_observations} observations "
          f"written to {args.out} (Cassandra .POMDP)")
    return 0


# the parser ------------------------------------------------------------------------------
def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: expected an integer >= 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    from layers.pomdp import solvers

    parser = argparse.ArgumentParser(
        prog="layers",
        description="A distributed three-layer decision-making system for a service robot.",
        epilog="run 'layers COMMAND --help' for the options and an example of each command",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    from layers import __version__

    parser.add_argument("--version", action="version", version=f"layers {__version__} (distribution layers-robot)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("solve", help="compute a policy for a POMDP", epilog=EPILOG_SOLVE,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Solve MODEL with a solver: " + "; ".join(
                           f"{k}: {d}" for k, (_, d) in solvers.SOLVERS.items()))
    s.add_argument("model", metavar="MODEL", help="a Cassandra .POMDP file or a kb scenario directory")
    s.add_argument("--solver", default=None, metavar="NAME",
                   help=f"one of: {', '.join(solvers.SOLVERS)} (default: {solvers.DEFAULT}); or {HIERARCHICAL}: "
                        "H-POMDP (seed 000), each subtask of an action hierarchy by the solver the hierarchy "
                        "names")
    s.add_argument("--hierarchy", default=None, metavar="FILE",
                   help=f"the action hierarchy for --solver {HIERARCHICAL} (a TOML file with a [hierarchy] table; "
                        "default: the scenario's [hierarchy], or NAME.hierarchy.toml beside NAME.pomdp)")
    s.add_argument("--time-limit", type=float, default=None, metavar="SEC", help="stop after SEC seconds")
    s.add_argument("--precision", type=float, default=None, metavar="EPS",
                   help="stop when upper - lower at the initial belief is below EPS (default: 1e-6 for the "
                        "value-iteration solvers qmdp, mdp, fib, blind; 1e-3 for the others)")
    s.add_argument("--horizon", type=_positive_int, default=None, metavar="H",
                   help="a finite horizon of H steps: the H-step problem for 'exact'; for the "
                        "value-iteration solvers, the step count of an undiscounted model (required there)")
    s.add_argument("--out", default=None, metavar="POLICY",
                   help="write the policy: ours (.npz) or SARSOP's XML when the name ends in .policy "
                        f"(a {HIERARCHICAL} policy: our hierarchical .npz only)")
    s.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    s.set_defaults(func=cmd_solve)

    e = sub.add_parser("evaluate", help="Monte-Carlo evaluation of a policy", epilog=EPILOG_EVALUATE,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Simulate POLICY on MODEL and report the mean discounted return with its 95% interval.")
    e.add_argument("model", metavar="MODEL", help="a Cassandra .POMDP file or a kb scenario directory")
    e.add_argument("policy", metavar="POLICY", help="a policy file: ours (.npz, flat or hierarchical) or SARSOP's .policy XML")
    e.add_argument("--runs", type=_positive_int, default=1000, metavar="N", help="number of runs (default 1000)")
    e.add_argument("--horizon", type=_positive_int, default=100, metavar="H", help="steps per run (default 100)")
    e.add_argument("--seed", type=int, default=0, metavar="K", help="random seed (default 0)")
    e.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")
    e.set_defaults(func=cmd_evaluate)

    k = sub.add_parser("kb", help="check or export a knowledge-base scenario",
                       description="Load a scenario of kb/, compile its rules into T, O and R, and report or export it.")
    ksub = k.add_subparsers(dest="kb_command", required=True, metavar="ACTION")
    kl = ksub.add_parser("list", help="list the scenarios and models found (yours in $LAYERS_KB, then the shipped ones)",
                         epilog="example:\n  layers kb list\n  LAYERS_KB=~/my-kb layers kb list --json",
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    kl.add_argument("--json", action="store_true", help="print one JSON object: scenarios, models, search_path")
    kl.set_defaults(func=cmd_kb_list)
    kc = ksub.add_parser("check", help="load, compile and report sizes, non-zeros and the rules' effect",
                         epilog="example:\n  layers kb check waiter\n  layers kb check ~/my-kb/kitchen --json   (a scenario directory of yours)",
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    scenario_argument(kc.add_argument("scenario", metavar="SCENARIO",
                                       help="a scenario directory (kb/waiter) or name (waiter)"))
    kc.add_argument("--json", action="store_true", help="print one JSON object: states, actions, observations, ...")
    kc.set_defaults(func=cmd_kb_check)
    ke = ksub.add_parser("export", help="write the compiled model in Cassandra's .POMDP format",
                         epilog="example:\n  layers kb export waiter --format pomdp waiter.pomdp",
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    scenario_argument(ke.add_argument("scenario", metavar="SCENARIO",
                                       help="a scenario directory (kb/waiter) or name (waiter)"))
    ke.add_argument("--format", choices=["pomdp"], default="pomdp",
                    help="output format (default: pomdp, Cassandra's .POMDP)")
    ke.add_argument("out", metavar="OUT", help="the file to write")
    ke.set_defaults(func=cmd_kb_export)

    from layers.experiment.commands import add_commands as add_experiment_commands  # report, experiment
    from layers.runtime.commands import add_commands  # run, router, launch, demo, record, replay, info

    from layers.faults.commands import add_commands as add_fault_commands  # inject

    add_commands(sub)
    add_experiment_commands(sub)
    add_fault_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    _complete(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except CliError as exc:
        print(f"layers {args.command}: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:  # model, format and policy errors name their file and line
        print(f"layers {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"layers {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head and closed early
        sys.stderr.close()
        return 0


def _complete(parser: argparse.ArgumentParser) -> None:
    """Shell completion: when the shell asks (``_ARGCOMPLETE`` set by ``register-python-argcomplete
    layers``), print the completions and exit; otherwise nothing."""
    if "_ARGCOMPLETE" not in os.environ:
        return
    import argcomplete

    argcomplete.autocomplete(parser)


if __name__ == "__main__":
    sys.exit(main())
