"""Rule-based model generation (seed 001, section V): rules -> T, O, R of a :class:`Pomdp`.

**Factored transitions.** For each action the features are split into *groups*: the feature
sets F of that action's T rules (F sets of one action must be equal or disjoint; features no
rule names form singleton groups). A group G has a factor ``P_G[a][s, j] = P(c'_G = j | s, a)``
over the joint categories of G (C order over G's features in scenario order). Rules write
these factors; the default of every factor row is *stay*: uniform over the origin's own
categories of G. The full transition is the product over groups, summed over the target box
(the same structure as eq. 2):

    T[a, s, s'] = Π_G Σ_{j ∈ box(s')_G} P_G[a][s, j]

so a Goto rule on ``location`` leaves the human's features as they are.

**Merged states.** A state is a box of category sets. The origin of a factor row is the state
(not a single category), so rules are written per state; *stay* and ``"="`` targets spread
the mass uniformly over the origin's categories, and ``move`` splits its mass uniformly
over the matched target entries. The split matters only where a target state separates
categories that the origin merges (e.g. "wants a cup, destination unknown" -> holding the cup
for table A or for table B: 1/2 each). Mass that lands on an excluded combination
(``[coverage] exclude``) belongs to no state: the row then sums to less than 1 and compiling
fails, naming the combination.

**Observations.** Sources are conditionally independent given s': ``Z[a, s', o] = Π_k
Z_k[a][s', o_k]`` over the joint observation ``o = (o_1, ..., o_K)`` (first source slowest);
the default of every source row is uniform (an uninformative sensor).

**Rewards.** ``R[a, s]`` starts at 0.

**Checks.** After all rules every factor row and every row of T must sum to 1 (within 1e-6);
otherwise :class:`KbError` names the matrix, action, state, the sum and the rules that touched
the row.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from layers.kb.errors import KbError, locate
from layers.kb.navigation import reach_weights
from layers.kb.pattern import KEEP
from layers.kb.scenario import Rule, Scenario
from layers.kb.space import atom_text, excluded_grid
from layers.pomdp.model import Pomdp

log = logging.getLogger(__name__)

TOLERANCE = 1e-6


@dataclass(frozen=True)
class Factor:
    """``P[s, j] = P(c'_G = j | s, a)`` for the feature group ``features`` (joint categories in C order)."""

    features: tuple[str, ...]
    shape: tuple[int, ...]
    P: np.ndarray


@dataclass(frozen=True)
class RuleEffect:
    """What one rule did: the actions it applied to and the rows and entries it wrote."""

    index: int
    name: str
    matrix: str
    op: str
    actions: int
    rows: int
    entries: int
    line: int | None


@dataclass(frozen=True)
class CompileReport:
    """Rules applied and their effect, sizes and non-zeros; the factors for the simulator."""

    rules: tuple[RuleEffect, ...]
    sizes: Mapping[str, int]
    nnz: Mapping[str, int]
    transition: Mapping[str, tuple[Factor, ...]]
    observation: Mapping[str, Mapping[str, np.ndarray]]

    def lines(self) -> list[str]:
        s = self.sizes
        out = [f"{s['states']} states, {s['actions']} actions, {s['observations']} observations; "
               f"non-zeros T {self.nnz['T']}, O {self.nnz['O']}, R {self.nnz['R']}"]
        for r in self.rules:
            out.append(f"  rules.{r.index:<3} {r.matrix} {r.op:<9} {r.actions:>2} actions {r.rows:>5} rows "
                       f"{r.entries:>6} entries  {r.name}")
        return out

    def to_dict(self) -> dict:
        return {"sizes": dict(self.sizes), "nnz": dict(self.nnz),
                "rules": [r.__dict__ for r in self.rules]}


class _Compiler:
    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.S = len(sc.states)
        self.fnames = sc.feature_names
        self.snames = sc.state_names
        # cat[f]: (S, n_f) bool, state s contains category c of feature f
        self.cat = {f.name: sc.membership(f.name).astype(bool) for f in sc.features}
        self.touched: dict[tuple, list[int]] = {}
        self.effects: list[RuleEffect] = []
        self.groups = {a: self._groups(a) for a in sc.action_names}
        self.T = {a: {g: self._stay(g, np.arange(self.S)) for g in gs} for a, gs in self.groups.items()}
        self.Z = {a: {s.name: np.full((self.S, len(s.categories)), 1.0 / len(s.categories)) for s in sc.sources}
                  for a in sc.action_names}
        self.R = np.zeros((len(sc.actions), self.S))

    # groups and defaults -------------------------------------------------------------------
    def _groups(self, action: str) -> tuple[tuple[str, ...], ...]:
        spaces: dict[tuple[str, ...], Rule] = {}
        for r in self.sc.rules:
            if r.matrix == "T" and action in r.actions:
                spaces.setdefault(r.space, r)  # the first rule that names each group
        for g, r in spaces.items():
            for h, q in spaces.items():
                if g != h and set(g) & set(h):
                    first, second = sorted((r, q), key=lambda x: x.index)
                    raise second.where.error(
                        f"features {list(second.space)} overlap {list(first.space)} of {first.label()} for action "
                        f"'{action}': rules of one action must use equal or disjoint feature groups "
                        "(use one group and '=' for the features a rule keeps)", "features")
        named = {f for g in spaces for f in g}
        return tuple(spaces) + tuple((f,) for f in self.fnames if f not in named)

    def _joint(self, masks: list[np.ndarray]) -> np.ndarray:
        """Outer product of per-feature masks (rows, n_f) -> (rows, Π n_f), C order."""
        out = masks[0].astype(float)
        for m in masks[1:]:
            out = (out[:, :, None] * m[:, None, :]).reshape(out.shape[0], -1)
        return out

    def _stay(self, group: tuple[str, ...], rows: np.ndarray) -> np.ndarray:
        box = self._joint([self.cat[f][rows] for f in group])
        return box / box.sum(axis=1, keepdims=True)

    # application --------------------------------------------------------------------------
    def apply(self, r: Rule) -> None:
        rows = np.array([self.snames.index(s) for s in r.origin])
        n_rows = n_entries = 0
        for a in r.actions:
            ai = self.sc.action_names.index(a)
            if r.matrix == "T":
                arr = self.T[a][r.space]
                mask = self._joint([self.cat[f][rows] if r.target[f] == KEEP
                                    else np.broadcast_to(np.isin(self.sc.feature(f).categories, list(r.target[f])),
                                                         (len(rows), len(self.sc.feature(f).categories)))
                                    for f in r.space]) > 0
            elif r.matrix == "O":
                src = self.sc.source(r.space[0])
                arr = self.Z[a][src.name]
                mask = np.broadcast_to(np.isin(src.categories, list(r.target[src.name])), (len(rows), len(src.categories)))
            else:
                arr = self.R[ai][:, None]
                mask = np.ones((len(rows), 1), dtype=bool)
            n_entries += self._op(r, a, arr, rows, mask)
            n_rows += len(rows)
            for s in rows:
                self.touched.setdefault((r.matrix, a, r.space, int(s)), []).append(r.index)
        self.effects.append(RuleEffect(r.index, r.name, r.matrix, r.op, len(r.actions), n_rows, n_entries,
                                       locate(r.where.path, r.where.key)))

    def _op(self, r: Rule, a: str, arr: np.ndarray, rows: np.ndarray, mask: np.ndarray) -> int:
        cur = arr[rows]
        p = r.params
        if r.op == "set" and "values" in p:
            cats = (self.sc.feature(r.space[0]).categories if r.matrix == "T" else self.sc.source(r.space[0]).categories)
            v = np.array([p["values"].get(c, np.nan) for c in cats])
            arr[rows] = np.where(np.isnan(v), cur, v)
            return int(len(rows) * len(p["values"]))
        if r.op == "set":
            arr[rows] = np.where(mask, p["value"], cur)
        elif r.op == "add":
            arr[rows] = cur + mask * p["value"]
        elif r.op == "scale":
            arr[rows] = np.where(mask, cur * p["factor"], cur)
        elif r.op == "move":
            arr[rows] = (1.0 - p["p"]) * cur + p["p"] * mask / mask.sum(axis=1, keepdims=True)
            return int(cur.size)
        elif r.op == "normalise":
            sums = cur.sum(axis=1, keepdims=True)
            zero = np.flatnonzero(sums[:, 0] <= 0)
            if zero.size:
                raise r.where.error(f"cannot normalise: {r.matrix} row for action '{a}', state "
                                    f"'{self.snames[rows[zero[0]]]}' sums to 0", "op")
            arr[rows] = cur / sums
            return int(cur.size)
        elif r.op == "copy":
            arr[rows] = self._copy_source(r, a, rows)
            return int(cur.size)
        elif r.op == "stuck":
            k = self.cat[r.space[0]][rows].sum(axis=1, keepdims=True)
            origin = self.cat[r.space[0]][rows]
            arr[rows] = np.where(origin, p["p"] / k, cur)
            return int(origin.sum())
        elif r.op == "reach":
            return self._reach(r, a, arr, rows)
        return int(mask.sum())

    def _copy_source(self, r: Rule, a: str, rows: np.ndarray) -> np.ndarray:
        a2 = r.params.get("from_action", a)
        src_rows = (np.full(len(rows), self.snames.index(r.params["from_state"]))
                    if "from_state" in r.params else rows)
        if r.matrix == "R":
            return self.R[self.sc.action_names.index(a2)][src_rows][:, None]
        if r.matrix == "O":
            return self.Z[a2][r.space[0]][src_rows].copy()
        if r.space in self.T[a2]:
            return self.T[a2][r.space][src_rows].copy()
        parts = [g for g in self.groups[a2] if set(g) & set(r.space)]
        if all(len(g) == 1 for g in parts):
            return self._joint([self.T[a2][(f,)][src_rows] for f in r.space])
        raise r.where.error(f"cannot copy features {list(r.space)} from action '{a2}', whose rules group them as "
                            f"{[list(g) for g in parts]}", "from_action")

    def _reach(self, r: Rule, a: str, arr: np.ndarray, rows: np.ndarray) -> int:
        nav = self.sc.navigation
        if nav is None:  # the loader refuses a reach rule without a graph
            raise r.where.error("operation 'reach' needs a [navigation] graph", "op")
        f = self.sc.feature(nav.feature)
        goal = r.params["goals"][a]
        entries = 0
        for s in rows:
            origins = [c for c, m in zip(f.categories, self.cat[f.name][s]) if m]
            w = np.zeros(len(f.categories))
            written = np.zeros(len(f.categories), dtype=bool)
            for c in origins:
                got = reach_weights(nav, f.categories, c, goal, r.params["p"], r.params["phi_k"], r.params["phi_power"])
                if isinstance(got, str):
                    raise r.where.error(f"action '{a}', state '{self.snames[s]}': {got}", "op")
                w += got[0] / len(origins)
                written |= got[1]
            own = self.cat[f.name][s]
            arr[s, written & ~own] = w[written & ~own]
            arr[s, written & own] += w[written & own]  # added to what stuck put there
            entries += int(written.sum())
        return entries

    # checks and assembly --------------------------------------------------------------------
    def _where(self, key: tuple) -> tuple:
        rules = self.touched.get(key, [])
        text = ", ".join(self.sc.rules[i].label() for i in rules) or "no rule"
        return rules, text

    def _fail(self, rules: list[int], problem: str) -> KbError:
        if rules:
            r = self.sc.rules[rules[-1]]
            return r.where.error(problem)
        return KbError(self.sc.files.get("rules"), ("rules",), problem)

    def check_factors(self) -> None:
        for a in self.sc.action_names:
            for label, table in (("T", self.T[a]), ("O", self.Z[a])):
                for key, arr in table.items():
                    space = key if label == "T" else (key,)
                    sums = arr.sum(axis=1)
                    bad = np.flatnonzero((np.abs(sums - 1.0) > TOLERANCE) | np.any(arr < -1e-12, axis=1))
                    if bad.size:
                        s = int(bad[0])
                        rules, text = self._where((label, a, space, s))
                        what = "features" if label == "T" else "source"
                        problem = (f"sums to {sums[s]:.9g}, expected 1" if abs(sums[s] - 1) > TOLERANCE
                                   else f"has a negative entry {arr[s].min():.9g}")
                        raise self._fail(rules, f"{label} row for action '{a}', state '{self.snames[s]}' "
                                         f"({what} {list(space)}) {problem} (touched by {text})")

    def transition(self) -> np.ndarray:
        T = np.ones((len(self.sc.actions), self.S, self.S))
        for ai, a in enumerate(self.sc.action_names):
            for g, P in self.T[a].items():
                box = self._joint([self.cat[f] for f in g])  # (S', J) targets
                T[ai] *= P @ box.T
            sums = T[ai].sum(axis=1)
            bad = np.flatnonzero(np.abs(sums - 1.0) > TOLERANCE)
            if bad.size:
                s = int(bad[0])
                rules = sorted({i for k, v in self.touched.items() if k[0] == "T" and k[1] == a and k[3] == s for i in v})
                raise self._fail(rules, self._lost(a, s, sums[s], rules))
        return T

    def _lost(self, a: str, s: int, total: float, rules: list[int]) -> str:
        """Describe mass that went to excluded combinations (atoms no state covers)."""
        shape = [len(f.categories) for f in self.sc.features]
        grid = np.ones(shape)
        for g, P in self.T[a].items():
            axes = [self.fnames.index(f) for f in g]
            part = P[s].reshape([shape[i] for i in axes])
            full = np.moveaxis(part.reshape(part.shape + (1,) * (len(shape) - len(axes))),
                               list(range(len(axes))), axes)
            grid = grid * full
        grid = grid * excluded_grid(self.sc.features, self.sc.excluded)
        atom = tuple(int(i) for i in np.unravel_index(int(np.argmax(grid)), grid.shape))
        text = ", ".join(self.sc.rules[i].label() for i in rules) or "no rule"
        return (f"T row for action '{a}', state '{self.snames[s]}' sums to {total:.9g}, expected 1: "
                f"{1 - total:.3g} goes to combinations no state covers (most: {atom_text(self.sc.features, atom)}) "
                f"(touched by {text})")

    def observation(self) -> np.ndarray:
        out = []
        for a in self.sc.action_names:
            Z = np.ones((self.S, 1))
            for src in self.sc.sources:
                Z = (Z[:, :, None] * self.Z[a][src.name][:, None, :]).reshape(self.S, -1)
            out.append(Z)
        return np.stack(out)


def compile_model(sc: Scenario) -> tuple[Pomdp, CompileReport]:
    """Apply the scenario's rules in order and build the POMDP (dense) and a report."""
    c = _Compiler(sc)
    for r in sc.rules:
        c.apply(r)
    c.check_factors()
    T = c.transition()
    Z = c.observation()
    m = Pomdp(states=sc.state_names, actions=sc.action_names, observations=sc.observation_names(),
              T=T, Z=Z, R=c.R, discount=sc.discount, initial=sc.initial_belief(), name=sc.name)
    for arrays in list(c.T.values()) + list(c.Z.values()):
        for arr in arrays.values():
            arr.setflags(write=False)
    sizes = {"states": m.n_states, "actions": m.n_actions, "observations": m.n_observations,
             "rules": len(sc.rules), "features": len(sc.features), "sources": len(sc.sources)}
    report = CompileReport(
        rules=tuple(c.effects), sizes=sizes, nnz=m.nnz(),
        transition={a: tuple(Factor(g, tuple(len(sc.feature(f).categories) for f in g), P)
                             for g, P in c.T[a].items()) for a in sc.action_names},
        observation={a: dict(z) for a, z in c.Z.items()},
    )
    log.info("compiled %s: %s", sc.name, report.lines()[0])
    return m, report
