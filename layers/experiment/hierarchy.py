"""H-POMDP against the flat POMDP and the MDP heuristic on the three domains of seed 000, section 4.

For each domain of :data:`DOMAINS` (``kb/models/``; every number in them is ours, as each file
says) three policies are made:

- ``MDP``: value iteration on the underlying MDP (the ``mdp`` solver), executed on the most
  likely state, as the paper's MDP heuristic;
- ``H-POMDP``: the domain's action hierarchy solved bottom-up (:mod:`layers.pomdp.hpomdp`),
  every subtask by ``--solver`` at ``--precision``, with the automatic abstraction (3.5);
- ``POMDP``: the flat model by the same solver at the same precision;

and each is scored (table 1) by the CPU time of its solve (``time.process_time``, the solver's
own process; the machine's load does not count), its average reward per action and its goal
success rate, over ``--runs`` simulated runs of the domain's horizon from b_0, the same random
draws for every policy (one seed).

Scoring a run: a domain with a goal names a goal state and a failure state (taxi: delivered and
stranded; dialogue: served and failed). A run's episode ends at the step that enters either; it
succeeds if that is the goal state, and fails if it is the failure state or if the run ends
first. The reward per action is the sum of the rewards of all episodes' steps (up to and with
the step that ends each) divided by the number of those steps. Manufacturing has no goal: all
its steps count and its goal rate is ``None``.

For manufacturing, each of the seven ways to split the four actions into two groups under the
root (figure 3) is solved and scored too; the domain's H-POMDP row is the first of them.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from layers.kb.library import shipped
from layers.pomdp import hpomdp, simulate, solvers
from layers.pomdp.anytime import Stop
from layers.pomdp.hierarchy import Hierarchy
from layers.pomdp.model import Pomdp
from layers.pomdp.policy import Policy

METHODS = ("MDP", "H-POMDP", "POMDP")

EPILOG = """example:
  layers experiment hierarchy                          (all domains, 5000 runs each, prints table 1)
  layers experiment hierarchy --domain taxi --runs 500 --json
  layers experiment hierarchy --domain manufacturing --plot figure3.png
"""


@dataclass(frozen=True)
class Domain:
    """A domain of the experiment: its model and hierarchies (files in kb/models; the first
    hierarchy is the domain's H-POMDP), its goal and failure states (None: no goal) and the
    number of steps of a run."""

    name: str
    model: str
    hierarchies: tuple[str, ...]
    goal: str | None
    failure: str | None
    horizon: int


DOMAINS = {
    "manufacturing": Domain("manufacturing", "manufacturing.pomdp",
                            tuple(f"manufacturing.split{i}.hierarchy.toml" for i in range(1, 8)), None, None, 50),
    "taxi": Domain("taxi", "taxi.pomdp", ("taxi.hierarchy.toml",), "delivered", "stranded", 50),
    "dialogue": Domain("dialogue", "dialogue.pomdp", ("dialogue.hierarchy.toml",), "served", "failed", 60),
}


@dataclass(frozen=True)
class Score:
    """One policy's figures: solve CPU seconds, reward per action, goal rate (None without a goal),
    and the runs and actions they were counted over."""

    cpu_s: float
    reward_per_action: float
    goal_rate: float | None
    runs: int
    actions: int


@dataclass(frozen=True)
class Blocked:
    """A policy queried ``block`` beliefs at a time (policies of many vectors on many runs would
    otherwise build an (N, K) array of values at once)."""

    policy: Policy
    block: int = 256

    def act(self, B: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(self.policy.act(B[i:i + self.block])).reshape(-1)
                               for i in range(0, B.shape[0], self.block)])


def score_rollout(ro: simulate.Rollout, goal: int | None, failure: int | None) -> tuple[float, float | None, int]:
    """(reward per action, goal rate, actions counted) of a rollout, scored as in the module doc."""
    N, H = ro.actions.shape
    if goal is None:
        return float(ro.rewards.mean()), None, N * H
    ends = [goal] if failure is None else [goal, failure]
    ended = np.isin(ro.states[:, 1:], ends)  # ended[i, t]: step t entered goal or failure
    has = ended.any(axis=1)
    last = np.where(has, np.argmax(ended, axis=1), H - 1)  # the last step counted
    counted = np.arange(H)[None, :] <= last[:, None]
    success = has & (ro.states[np.arange(N), last + 1] == goal)
    steps = int(counted.sum())
    return float(ro.rewards[counted].sum() / steps), float(success.mean()), steps


def evaluate(m: Pomdp, policy: Policy, cpu_s: float, *, goal: str | None, failure: str | None, runs: int,
             horizon: int, seed: int) -> Score:
    """Score ``policy`` on ``runs`` runs of ``horizon`` steps (module doc)."""
    ro = simulate.rollout(m, Blocked(policy), runs=runs, horizon=horizon, rng=np.random.default_rng(seed))
    g = None if goal is None else m.index("state", goal)
    f = None if failure is None else m.index("state", failure)
    rpa, rate, steps = score_rollout(ro, g, f)
    return Score(cpu_s, rpa, rate, runs, steps)


def _timed(fn):
    start = time.process_time()
    out = fn()
    return out, time.process_time() - start


def solve_all(m: Pomdp, hierarchies: Sequence[Hierarchy], *, solver: str, precision: float,
              time_limit_s: float | None = None, seed: int = 0) -> dict[str, tuple[Policy, float, dict]]:
    """The MDP, the flat POMDP and one H-POMDP per hierarchy, each with its solve CPU time and a
    report: {"MDP": (policy, cpu_s, {}), "POMDP": ..., "H-POMDP 1": (policy, cpu_s, meta), ...}."""
    mdp, t_mdp = _timed(lambda: solvers.solve(m, "mdp", solvers.Limits(Stop(time_limit_s, 1e-6))))
    stop = Stop(time_limit_s, precision)
    flat, t_flat = _timed(lambda: solvers.solve(m, solver, solvers.Limits(stop, seed=seed)))
    out = {"MDP": (solvers.execution_policy(mdp.policy), t_mdp, {}),
           "POMDP": (flat.policy, t_flat, {"vectors": len(flat.policy), "lower": flat.lower, "upper": flat.upper})}
    settings = hpomdp.Settings(solver=solver, stop=stop, seed=seed)
    for i, h in enumerate(hierarchies, start=1):
        hp, t_h = _timed(lambda h=h: hpomdp.solve(m, h, settings))
        out[f"H-POMDP {i}"] = (hp, t_h, {"vectors": len(hp), "description": h.description,
                                         "subtasks": hp.meta["subtasks"]})
    return out


def compare(m: Pomdp, domain: Domain, hierarchies: Sequence[Hierarchy], *, solver: str, precision: float,
            runs: int, seed: int, time_limit_s: float | None = None) -> dict:
    """Table 1's figures of one domain, and (several hierarchies) figure 3's.

    Returns {"MDP": {...}, "H-POMDP": {...}, "POMDP": {...}} (each :class:`Score` as a dict, with
    the solver's report), plus "decompositions": [{...}, ...] when there is more than one hierarchy.
    """
    solved = solve_all(m, hierarchies, solver=solver, precision=precision, time_limit_s=time_limit_s, seed=seed)
    scores = {}
    for name, (policy, cpu, report) in solved.items():
        s = evaluate(m, policy, cpu, goal=domain.goal, failure=domain.failure, runs=runs, horizon=domain.horizon,
                     seed=seed)
        scores[name] = {**asdict(s), **report}
    out: dict[str, dict | list[dict]] = {"MDP": scores["MDP"], "H-POMDP": scores["H-POMDP 1"], "POMDP": scores["POMDP"]}
    if len(hierarchies) > 1:
        out["decompositions"] = [{"hierarchy": i, **scores[f"H-POMDP {i}"]} for i in range(1, len(hierarchies) + 1)]
    return out


# the command ------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--domain", choices=list(DOMAINS), action="append", default=None, metavar="NAME",
                        help=f"a domain ({', '.join(DOMAINS)}); repeat for several (default: all)")
    parser.add_argument("--runs", type=int, default=5000, metavar="N", help="simulated runs per policy (default 5000)")
    parser.add_argument("--solver", default="perseus", metavar="NAME",
                        help="the solver of the flat POMDP and of every subtask (default perseus)")
    parser.add_argument("--precision", type=float, default=0.1, metavar="EPS",
                        help="its precision, the same for both (default 0.1)")
    parser.add_argument("--time-limit", type=float, default=None, metavar="SEC", help="limit of each solve")
    parser.add_argument("--seed", type=int, default=0, metavar="K", help="seed of the solvers and the runs")
    parser.add_argument("--models", default=None, metavar="DIR",
                        help="where the domain files are (default: the shipped models' folder, layers kb list)")
    parser.add_argument("--plot", default="hierarchy-manufacturing.png", metavar="PNG",
                        help="where to draw figure 3 (manufacturing; default hierarchy-manufacturing.png)")
    parser.add_argument("--no-plot", action="store_true", help="draw no figure")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")


def _load(directory: Path, d: Domain) -> tuple[Pomdp, list[Hierarchy]]:
    from layers import kb
    from layers.pomdp import cassandra

    m = cassandra.read(directory / d.model)
    return m, [kb.load_hierarchy(directory / h, m.actions, m.states) for h in d.hierarchies]


def table(results: dict) -> list[str]:
    """Table 1 (and figure 3's numbers) as lines of text."""
    lines = [f"{'domain':<14} {'method':<8} {'CPU s':>9} {'reward/action':>14} {'goal %':>7}"]
    for name, r in results["domains"].items():
        for method in METHODS:
            s = r[method]
            goal = "-" if s["goal_rate"] is None else f"{100 * s['goal_rate']:.1f}"
            lines.append(f"{name:<14} {method:<8} {s['cpu_s']:>9.3f} {s['reward_per_action']:>14.4f} {goal:>7}")
        for sub in r["H-POMDP"].get("subtasks", []):
            lines.append(f"{'':<14}   {sub['task']:<14} {sub['actions']:>2} actions, states {sub['states']} -> "
                         f"{sub['reduced_states']}, observations {sub['observations']} -> {sub['reduced_observations']}, "
                         f"{sub['cpu_s']:.3f} s")
        for dec in r.get("decompositions", []):
            lines.append(f"{'':<14}   decomposition {dec['hierarchy']} ({dec['description']}): reward/action "
                         f"{dec['reward_per_action']:.4f}, {dec['cpu_s']:.3f} s")
    return lines


def plot(result: dict, path: str) -> None:
    """Figure 3: the reward per action of each decomposition, best first, beside the flat POMDP
    and the MDP, as a PNG (matplotlib, without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    decs = sorted(result["decompositions"], key=lambda d: -d["reward_per_action"])
    fig, ax = plt.subplots(figsize=(9, 4))
    y = list(range(len(decs)))[::-1]                       # best on top
    ax.barh(y, [d["reward_per_action"] for d in decs], color="tab:blue", label="H-POMDP")
    ax.set_yticks(y, [f"{d['hierarchy']}: {d['description']}" for d in decs], fontsize=7)
    ax.axvline(result["POMDP"]["reward_per_action"], color="tab:green", label="POMDP")
    ax.axvline(result["MDP"]["reward_per_action"], color="tab:red", linestyle="--", label="MDP")
    lo = min(min(d["reward_per_action"] for d in decs), result["MDP"]["reward_per_action"])
    hi = max(max(d["reward_per_action"] for d in decs), result["POMDP"]["reward_per_action"])
    ax.set_xlim(lo - 0.1 * (hi - lo + 1e-9), hi + 0.1 * (hi - lo + 1e-9))
    ax.set_xlabel("average reward per action")
    ax.set_title("Manufacturing: the seven decompositions (seed 000, figure 3)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    if args.runs < 1:
        raise ValueError(f"--runs: {args.runs}, expected at least 1")
    if args.solver not in solvers.SOLVERS:
        from layers.suggest import suggest

        raise ValueError(f"--solver: unknown solver '{args.solver}'{suggest(args.solver, list(solvers.SOLVERS))}")
    names = args.domain or list(DOMAINS)
    results: dict = {"domains": {}, "settings": {"solver": args.solver, "precision": args.precision,
                                                  "runs": args.runs, "seed": args.seed, "time_limit_s": args.time_limit}}
    for name in names:
        d = DOMAINS[name]
        m, hs = _load(Path(args.models) if args.models else shipped() / "models", d)
        results["domains"][name] = compare(m, d, hs, solver=args.solver, precision=args.precision, runs=args.runs,
                                           seed=args.seed, time_limit_s=args.time_limit)
    figure = results["domains"].get("manufacturing")
    if figure is not None and "decompositions" in figure and not args.no_plot:
        plot(figure, args.plot)
        results["plot"] = args.plot
    if args.json:
        print(json.dumps(results))
    else:
        print("\n".join(table(results)))
        if "plot" in results:
            print(f"figure 3 written to {results['plot']}")
    return 0
