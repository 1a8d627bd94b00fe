"""Where an H-POMDP loses reward against the flat POMDP: a transplant table (not a test).

    python benchmarks/hpomdp_loss.py [--domain taxi] [--runs 5000] [--solver perseus]
                                     [--precision 0.1] [--time-limit SEC] [--seed 0]

For one domain of ``layers experiment hierarchy`` (:data:`layers.experiment.hierarchy.DOMAINS`)
the flat POMDP and the domain's first hierarchy are solved as the experiment solves them, then
scored as it scores them (reward per action and goal rate over the same runs) in these forms:

- the H-POMDP as it is (top-down execution, seed 000, 3.4);
- for each task T below the root: the H-POMDP whose subtree under T is replaced by the flat
  policy (wherever top-down execution reaches T, the flat policy's action at the full belief is
  executed instead of T's descent);
- the flat POMDP.

A transplant that closes most of the gap names the subtask whose local policy loses the reward;
the most frequent action sequences of each form show how. The figures of 2026-12-18 (taxi and
dialogue, perseus 0.1, 5000 runs) and what they mean are in the commit that added this file.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np

from layers.experiment import hierarchy as ex
from layers.kb.library import shipped
from layers.pomdp import simulate
from layers.pomdp.hpomdp import HierarchicalPolicy
from layers.pomdp.policy import Policy


class Transplant:
    """``hp`` executed top-down, except that reaching a task of ``replaced`` hands the belief to
    ``flat`` (a policy over the same model's primitive actions)."""

    def __init__(self, hp: HierarchicalPolicy, flat: Policy, replaced: frozenset[str]) -> None:
        self.hp, self.flat, self.replaced = hp, flat, replaced

    def _descend(self, task: str, B: np.ndarray) -> np.ndarray:
        if task in self.replaced:
            return np.asarray(self.flat.act(B)).reshape(-1)
        pick = self.hp.local[task].choose(B)
        out = np.empty(B.shape[0], dtype=np.int64)
        for j in np.unique(pick):
            rows = np.flatnonzero(pick == j)
            child = self.hp.local[task].children[int(j)]
            out[rows] = (self._descend(child, B[rows]) if child in self.hp.local
                         else self.hp.actions.index(child))
        return out

    def act(self, B: np.ndarray) -> np.ndarray:
        B = np.asarray(B, dtype=float)
        a = self._descend(self.hp.root, np.atleast_2d(B))
        return a if B.ndim == 2 else a[0]


def sequences(ro: simulate.Rollout, actions: tuple[str, ...], ends: list[int], top: int) -> list[tuple[int, str]]:
    """The ``top`` most frequent action sequences of the runs' first episodes (up to the step
    that enters a state of ``ends``, or the whole run)."""
    count: collections.Counter[str] = collections.Counter()
    for s, a in zip(ro.states[:, 1:], ro.actions):
        hit = np.flatnonzero(np.isin(s, ends))
        last = int(hit[0]) if hit.size else len(a) - 1
        count[" ".join(actions[k] for k in a[:last + 1])] += 1
    return [(n, seq) for seq, n in count.most_common(top)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--domain", default="taxi", choices=list(ex.DOMAINS))
    parser.add_argument("--runs", type=int, default=5000)
    parser.add_argument("--solver", default="perseus")
    parser.add_argument("--precision", type=float, default=0.1)
    parser.add_argument("--time-limit", type=float, default=None, help="limit of each solve (the flat dialogue needs one)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top", type=int, default=3, help="action sequences shown per form")
    args = parser.parse_args()

    d = ex.DOMAINS[args.domain]
    m, hs = ex._load(Path(shipped()) / "models", d)
    if d.goal is None:
        raise SystemExit(f"--domain {args.domain}: no goal state, nothing to trace episodes by")
    solved = ex.solve_all(m, hs[:1], solver=args.solver, precision=args.precision, time_limit_s=args.time_limit,
                          seed=args.seed)
    flat, t_flat, _ = solved["POMDP"]
    hp, t_h, _ = solved["H-POMDP 1"]
    if not isinstance(hp, HierarchicalPolicy):
        raise TypeError(f"solve_all gave a {type(hp).__name__} for the H-POMDP, expected a HierarchicalPolicy")
    below = [t for t in hp.local if t != hp.root]
    forms: list[tuple[str, Policy]] = [("H-POMDP", hp)]
    forms += [(f"H-POMDP, flat under {t}", Transplant(hp, flat, frozenset([t]))) for t in below]
    forms += [("flat POMDP", flat)]
    ends = [m.index("state", d.goal)] + ([] if d.failure is None else [m.index("state", d.failure)])
    print(f"{args.domain}: {args.solver} at precision {args.precision}, solve CPU flat {t_flat:.1f} s, "
          f"H-POMDP {t_h:.1f} s; {args.runs} runs of {d.horizon} steps, seed {args.seed}")
    print(f"{'form':<34} {'reward/action':>13} {'of flat':>8} {'goal %':>7} {'steps/episode':>14}")
    flat_rpa = None
    scored = []
    for name, policy in forms:
        ro = simulate.rollout(m, ex.Blocked(policy), runs=args.runs, horizon=d.horizon,
                              rng=np.random.default_rng(args.seed))
        rpa, rate, steps = ex.score_rollout(ro, ends[0], ends[1] if len(ends) > 1 else None)
        scored.append((name, rpa, rate, steps, ro))
        if name == "flat POMDP":
            flat_rpa = rpa
    for name, rpa, rate, steps, ro in scored:
        share = f"{100 * rpa / flat_rpa:.1f}%" if flat_rpa else "-"
        print(f"{name:<34} {rpa:>13.4f} {share:>8} {100 * (rate or 0):>7.1f} {steps / args.runs:>14.2f}")
        for n, seq in sequences(ro, m.actions, ends, args.top):
            print(f"{'':<4}{n:>6}  {seq}")


if __name__ == "__main__":
    main()
