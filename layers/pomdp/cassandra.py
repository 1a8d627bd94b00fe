"""Tony Cassandra's ``.POMDP`` file format: read and write.

The grammar is that of pomdp-solve's parser (``src/mdp/parser.y``, ``scanner.l``)::

    discount: 0.95                      values: reward | cost
    states: 3 | name name ...           actions: ...      observations: ...
    start: p0 p1 ... | uniform | name-or-number
    start include: s ...                start exclude: s ...
    T: a : s : s' p    T: a : s  (S probs | uniform | reset)    T: a  (S*S probs | uniform | identity)
    O: a : s' : o p    O: a : s' (O probs | uniform)            O: a  (S*O probs | uniform)
    R: a : s : s' : o v    R: a : s : s'  (O values)    R: a : s  (S*O values)

Any index may be a name, a number or the wildcard ``*``; ``#`` starts a comment; ``:`` need
not be surrounded by spaces. Entries are applied in file order, so later entries override
earlier ones. The result is a :class:`~layers.pomdp.model.Pomdp` with

- ``T[a, s, s'] = P(s' | s, a)``, ``Z[a, s', o] = P(o | s', a)``,
- ``R[a, s] = Σ_s' T[a, s, s'] Σ_o Z[a, s', o] r(a, s, s', o)``, the expected immediate reward,
  where ``r`` is given by the last ``R:`` entry matching ``(a, s, s', o)`` (0 if none). It is
  computed after all of T and O are known, over the non-zero support of ``T ⊗ Z`` only (never
  an ``(A, S, S, O)`` array); where ``r`` is the same on the whole support of ``(a, s)`` the
  value is copied exactly, so write → read round trips are exact.
- ``values: cost`` negates the values: ``R = -cost`` (Cassandra's grammar; SARSOP ignores it).

Decisions, following what pomdp-solve does where it decides:

- ``discount:`` and ``values:`` are required: pomdp-solve refuses files without them
  (``MISSING_DISCOUNT``, ``MISSING_VALUES``), and so do we (``file: 'discount:' missing ...``;
  no line, as the problem is the whole file). ``values: rewards`` (ejs4..ejs7) is a syntax
  error there and here (``ejs4.POMDP:3: values: 'rewards', expected 'reward' or 'cost'``).
- Row sums: pomdp-solve accepts rows of T and O (and the start vector) that sum to 1 within
  its ``EPSILON = 1e-5``. Rows within 5e-7 (half of ``model.TOLERANCE``, which Pomdp checks
  again) are kept exactly as written; rows off by more than that but at most 1e-5 (e.g.
  ``0.066667 × 15``, ``0.333334 × 3``) are divided by their sum, with a logged warning; rows off
  by more than 1e-5 are refused, naming the line of the statement that last touched the row.
- ``start:``, ``states:``, ``actions:`` and ``observations:`` must come before the first T/O/R
  entry (as in pomdp-solve, where ``reset`` rows copy the start belief at that point).
- ``identity`` only for a whole T matrix, ``reset`` only for a T row (as in pomdp-solve).
- Extensions beyond pomdp-solve: ``start: k`` with a single state number (pomdp-solve takes
  only a name there), numbers written ``.5``.
- Only POMDPs are read: a file without ``observations:`` (an MDP) is refused.
- States given by count are named ``"0"``, ``"1"``, ...; :func:`dumps` writes such names back
  as a count.

Writing uses ``repr`` of each float, so reading back gives identical T, O, R and discount:
dense models with up to 64 states as matrices, others as one ``T: a : s : s' p`` line per
non-zero entry, R as ``R: a : s : * : * v``. (The initial belief can differ by an ulp, as
``Pomdp`` divides it by its sum on construction.)

``read(path, sparse=None)`` stores T and O sparse when ``S >= 500`` or dense T would exceed
200 MB. Errors are :class:`CassandraError` with ``file:line: what was wrong, what was expected``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Iterator

import numpy as np
import scipy.sparse as sp

from layers.errors import PartsError
from layers.pomdp.model import TOLERANCE, ModelError, Pomdp, Stack
from layers.suggest import suggest

log = logging.getLogger(__name__)

EPSILON = 1e-5  # pomdp-solve's tolerance for a sum of probabilities to be 1
SPARSE_STATES = 500
SPARSE_BYTES = 200e6

_STATEMENTS = ("discount", "values", "states", "actions", "observations", "start", "T", "O", "R")
_KEYWORDS = frozenset(_STATEMENTS)
_RESERVED = _KEYWORDS | {"uniform", "identity", "reward", "cost", "include", "exclude", "reset"}
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*\Z")
_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?\Z")
_KIND = {"T": ("action", "state", "state"), "O": ("action", "state", "observation"),
         "R": ("action", "state", "state", "observation")}


class CassandraError(PartsError):
    """A ``.POMDP`` file is malformed: ``file:line: what was wrong and what was expected``."""

    _parts = ("file", "line", "message")

    def __init__(self, file: str, line: int | None, message: str) -> None:
        super().__init__(f"{file}:{line}: {message}" if line is not None else f"{file}: {message}")
        self.file, self.line, self.message = file, line, message


# ----------------------------------------------------------------------------------------
# tokens and statements


def _statements(text: str, name: str) -> Iterator[tuple[str, list[str], int]]:
    """Yield (keyword, tokens after the keyword, line) for each statement, in order."""
    kind: str | None = None
    toks: list[str] = []
    start = 0
    for lineno, line in enumerate(text.splitlines(), 1):
        if "#" in line:
            line = line[: line.index("#")]
        words = line.replace(":", " : ").split()
        if not words:
            continue
        if words[0] in _KEYWORDS and _KEYWORDS.isdisjoint(words[1:]):
            if kind is not None:
                yield kind, toks, start
            kind, toks, start = words[0], words[1:], lineno
            continue
        cut = [k for k, w in enumerate(words) if w in _KEYWORDS] if not _KEYWORDS.isdisjoint(words) else []
        pieces = [words[b:e] for b, e in zip([0, *cut], [*cut, len(words)]) if e > b]
        for piece in pieces:
            if piece[0] in _KEYWORDS:
                if kind is not None:
                    yield kind, toks, start
                kind, toks, start = piece[0], piece[1:], lineno
            elif kind is None or ":" in piece:
                bad = piece[0]
                raise CassandraError(
                    name, lineno, f"unknown keyword '{bad}', expected one of {', '.join(_STATEMENTS)}"
                    + suggest(bad, _STATEMENTS))
            else:
                toks.extend(piece)
    if kind is not None:
        yield kind, toks, start


def _numbers(toks: list[str], name: str, line: int, what: str) -> np.ndarray:
    """Tokens as floats; a lone sign is joined to the number after it."""
    if "-" in toks or "+" in toks:
        joined: list[str] = []
        sign = ""
        for t in toks:
            if t in ("-", "+"):
                sign = t
                continue
            joined.append(sign + t)
            sign = ""
        toks = joined
    try:
        vals = np.array(toks, dtype=float)
    except ValueError:
        vals = None
    if vals is None or not np.all(np.isfinite(vals)):
        bad = next((t for t in toks if not _NUMBER.match(t)), None)
        if bad is None:  # a number too large for a float, such as 1e999
            bad = next(t for t in toks if not np.isfinite(float(t)))
            raise CassandraError(name, line, f"{what}: {bad} is not a finite number")
        raise CassandraError(name, line, f"{what}: '{bad}' is not a number")
    return vals


def _probs(toks: list[str], name: str, line: int, what: str) -> np.ndarray:
    vals = _numbers(toks, name, line, what)
    out = (vals < 0) | (vals > 1)
    if out.any():
        raise CassandraError(
            name, line, f"{what}: probability {toks[int(np.argmax(out))]} out of range, expected a number in [0, 1]")
    return vals


# ----------------------------------------------------------------------------------------
# the parser


class _Entries:
    """Entries of T or O as flat keys in file order; later entries win (see :meth:`final`)."""

    def __init__(self) -> None:
        self.keys: list[int] = []
        self.vals: list[float] = []
        self.lines: list[int] = []
        self.chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def flush(self) -> None:
        if self.keys:
            self.chunks.append((np.array(self.keys, dtype=np.int64), np.array(self.vals),
                                np.array(self.lines, dtype=np.int32)))
            self.keys, self.vals, self.lines = [], [], []

    def add(self, keys: np.ndarray, vals: np.ndarray | float, line: int) -> None:
        self.flush()
        vals = np.broadcast_to(vals, keys.shape).ravel().astype(float)
        keys = keys.ravel()
        self.chunks.append((keys, vals,
                            np.full(keys.shape, line, dtype=np.int32)))

    def all(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.flush()
        if not self.chunks:
            return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int32)
        keys, vals, lines = zip(*self.chunks)
        return np.concatenate(keys), np.concatenate(vals), np.concatenate(lines)


class _Parser:
    def __init__(self, name: str) -> None:
        self.name = name
        self.discount: float | None = None
        self.values: str | None = None
        self.names: dict[str, tuple[str, ...]] = {}
        self.lookup: dict[str, dict[str, int]] = {}
        self.lines: dict[str, int] = {}
        self.start: np.ndarray | None = None
        self.start_line = 0
        self.entries_seen = 0
        self.T = _Entries()
        self.O = _Entries()
        # (a, s, s', o, reward: one number, one per observation or an (S', O) matrix, line)
        self.R: list[tuple[int | None, int | None, int | None, int | None, float | np.ndarray, int]] = []
        self.last_line = 0

    def err(self, line: int | None, msg: str) -> CassandraError:
        return CassandraError(self.name, line, msg)

    # preamble --------------------------------------------------------------------------
    def once(self, key: str, line: int) -> None:
        if key in self.lines:
            raise self.err(line, f"{key}: given twice (first at line {self.lines[key]}), expected once")
        self.lines[key] = line

    def preamble(self, kind: str, toks: list[str], line: int) -> None:
        if not toks or toks[0] != ":":
            raise self.err(line, f"{kind}: expected ':' after '{kind}'")
        toks = toks[1:]
        if self.entries_seen and kind in ("states", "actions", "observations"):
            raise self.err(line, f"{kind}: must come before the T:, O: and R: entries")
        self.once(kind, line)
        if kind == "discount":
            if len(toks) != 1:
                raise self.err(line, f"discount: expected one number, got {len(toks)} tokens")
            d = float(_numbers(toks, self.name, line, "discount")[0])
            if not 0.0 <= d <= 1.0:
                raise self.err(line, f"discount: {toks[0]} out of range, expected a number in [0, 1]")
            self.discount = d
        elif kind == "values":
            if len(toks) != 1 or toks[0] not in ("reward", "cost"):
                got = " ".join(toks) or "nothing"
                raise self.err(line, f"values: '{got}', expected 'reward' or 'cost'" + suggest(got, ("reward", "cost")))
            self.values = toks[0]
        else:
            single = kind[:-1] if kind != "observations" else "observation"
            if len(toks) == 1 and toks[0].isdigit():
                n = int(toks[0])
                if n < 1:
                    raise self.err(line, f"{kind}: {n}, expected at least 1")
                names = tuple(str(i) for i in range(n))
            else:
                if not toks:
                    raise self.err(line, f"{kind}: expected a count or a list of names")
                seen: dict[str, int] = {}
                for t in toks:
                    if not _NAME.match(t) or t in _RESERVED:
                        raise self.err(line, f"{kind}: '{t}' is not a valid {single} name, expected a letter "
                                       "followed by letters, digits, '_' or '-' (not a keyword)")
                    if t in seen:
                        raise self.err(line, f"{kind}: name '{t}' appears twice")
                    seen[t] = len(seen)
                names = tuple(toks)
            lookup = {str(i): i for i in range(len(names))}
            lookup.update({n: i for i, n in enumerate(names)})
            self.names[single] = names
            self.lookup[single] = lookup

    def size(self, kind: str, line: int) -> int:
        if kind not in self.names:
            plural = "observations" if kind == "observation" else kind + "s"
            raise self.err(line, f"'{plural}:' must be declared before this entry")
        return len(self.names[kind])

    def index(self, tok: str, kind: str, line: int) -> int | None:
        if tok == "*":
            return None
        i = self.lookup[kind].get(tok)
        if i is not None:
            return i
        names = self.names[kind]
        if tok.isdigit():
            raise self.err(line, f"{kind} number {tok} out of range, expected 0..{len(names) - 1}")
        raise self.err(line, f"unknown {kind} '{tok}'" + suggest(tok, names))

    # start -----------------------------------------------------------------------------
    def start_stmt(self, toks: list[str], line: int) -> None:
        S = self.size("state", line)
        if self.entries_seen:
            raise self.err(line, "start: must come before the T:, O: and R: entries")
        self.once("start", line)
        mode = None
        if toks and toks[0] in ("include", "exclude"):
            mode, toks = toks[0], toks[1:]
        if not toks or toks[0] != ":":
            raise self.err(line, "start: expected ':' after 'start'" + (f" {mode}" if mode else ""))
        toks = toks[1:]
        if mode is not None:
            if not toks:
                raise self.err(line, f"start {mode}: expected a list of states")
            chosen = np.zeros(S, dtype=bool)
            for t in toks:
                i = self.index(t, "state", line)
                if i is None:
                    raise self.err(line, f"start {mode}: '*' not allowed, expected state names or numbers")
                chosen[i] = True
            keep = chosen if mode == "include" else ~chosen
            if not keep.any():
                raise self.err(line, "start exclude: excludes every state, expected at least one left")
            b = keep / keep.sum()
        elif toks == ["uniform"]:
            b = np.full(S, 1.0 / S)
        elif len(toks) == 1 and (S > 1 or not _NUMBER.match(toks[0])):
            i = self.index(toks[0], "state", line)
            if i is None:
                raise self.err(line, "start: '*' is not a start state, expected a state, 'uniform' or a vector")
            b = np.zeros(S)
            b[i] = 1.0
        else:
            if len(toks) != S:
                hint = "" if all(_NUMBER.match(t) for t in toks) else "; for a list of states use 'start include:'"
                raise self.err(line, f"start: {len(toks)} entries, expected {S} (one per state){hint}")
            b = _probs(toks, self.name, line, "start")
            total = b.sum()
            if abs(total - 1.0) > EPSILON:
                raise self.err(line, f"start: sums to {total:.9g}, expected 1")
            if abs(total - 1.0) > TOLERANCE / 2:
                log.warning("%s:%d: start sums to %.9g; renormalised", self.name, line, total)
                b = b / total
        self.start, self.start_line = b, line

    # T and O ---------------------------------------------------------------------------
    def specs(self, kind: str, toks: list[str], line: int) -> tuple[list[int | None], list[str]]:
        """Split ``: x : y : z rest`` into resolved indices and the remaining value tokens."""
        if not toks or toks[0] != ":":
            raise self.err(line, f"{kind}: expected ':' after '{kind}'")
        kinds = _KIND[kind]
        idx: list[int | None] = []
        k = 1
        while True:
            if k >= len(toks) or toks[k] == ":":
                raise self.err(line, f"{kind}: expected {'an' if len(idx) == 0 else 'a'} {kinds[len(idx)]} "
                               f"name, number or '*' after ':'")
            idx.append(self.index(toks[k], kinds[len(idx)], line))
            k += 1
            if k < len(toks) and toks[k] == ":":
                if len(idx) == len(kinds):
                    form = {"T": "T: a : s : s' p", "O": "O: a : s' : o p", "R": "R: a : s : s' : o v"}[kind]
                    raise self.err(line, f"{kind}: too many ':' fields, expected '{form}' (no ':' before the value)")
                k += 1
                continue
            return idx, toks[k:]

    def trans_obs(self, kind: str, toks: list[str], line: int) -> None:
        S = self.size("state", line)
        A = self.size("action", line)
        n_col = S if kind == "T" else self.size("observation", line)
        self.entries_seen += 1
        idx, rest = self.specs(kind, toks, line)
        store = self.T if kind == "T" else self.O
        col_kind = "state" if kind == "T" else "observation"
        if len(idx) == 3:  # single entry
            a, i, j = idx
            if len(rest) != 1:
                raise self.err(line, f"{kind}: expected one probability after the indices, got {len(rest)} values")
            t = rest[0]
            try:
                p = float(t)
            except ValueError:
                p = float("nan")
            if not 0.0 <= p <= 1.0 or not _NUMBER.match(t):
                if _NUMBER.match(t):
                    raise self.err(line, f"{kind}: probability {t} out of range, expected a number in [0, 1]")
                raise self.err(line, f"{kind}: '{t}' is not a number")
            if a is not None and i is not None and j is not None:
                store.keys.append((a * S + i) * n_col + j)
                store.vals.append(p)
                store.lines.append(line)
                return
            store.add(self._keys(a, i, j, A, S, n_col), np.float64(p), line)
            return
        a = idx[0]
        i = idx[1] if len(idx) == 2 else None
        what = f"{kind}: row" if len(idx) == 2 else f"{kind}: matrix"
        if rest == ["uniform"]:
            store.add(self._keys(a, i, None, A, S, n_col), np.float64(1.0 / n_col), line)
        elif rest == ["identity"]:
            if kind != "T" or len(idx) != 1:
                raise self.err(line, f"{what}: 'identity' is only valid for a whole T: matrix ('T: a identity')")
            ii = np.arange(S)
            acts = np.arange(A) if a is None else np.array([a])
            keys = (acts[:, None] * S + ii[None, :]) * S + ii[None, :]
            store.add(keys, np.float64(1.0), line)
        elif rest == ["reset"]:
            if kind != "T" or len(idx) != 2:
                raise self.err(line, f"{what}: 'reset' is only valid for a T: row ('T: a : s reset')")
            b = self.start if self.start is not None else np.full(S, 1.0 / S)
            store.add(self._keys(a, i, None, A, S, n_col), b[None, None, :], line)
        else:
            shape = (n_col,) if len(idx) == 2 else (S, n_col)
            need = int(np.prod(shape))
            if len(rest) != need:
                form = f"{n_col} ({col_kind}s)" if len(idx) == 2 else f"{S} x {n_col} = {need}"
                raise self.err(line, f"{what}: {len(rest)} entries, expected {form}")
            vals = _probs(rest, self.name, line, what).reshape(shape)
            if len(idx) == 2:
                store.add(self._keys(a, i, None, A, S, n_col), vals[None, None, :], line)
            else:
                store.add(self._keys(a, None, None, A, S, n_col), vals[None, :, :], line)

    @staticmethod
    def _keys(a: int | None, i: int | None, j: int | None, A: int, S: int, n_col: int) -> np.ndarray:
        acts = np.arange(A, dtype=np.int64) if a is None else np.array([a], dtype=np.int64)
        rows = np.arange(S, dtype=np.int64) if i is None else np.array([i], dtype=np.int64)
        cols = np.arange(n_col, dtype=np.int64) if j is None else np.array([j], dtype=np.int64)
        return (acts[:, None, None] * S + rows[None, :, None]) * n_col + cols[None, None, :]

    # R ---------------------------------------------------------------------------------
    def reward(self, toks: list[str], line: int) -> None:
        S = self.size("state", line)
        self.size("action", line)
        O = self.size("observation", line)
        self.entries_seen += 1
        idx, rest = self.specs("R", toks, line)
        if len(idx) == 1:
            raise self.err(line, "R: 'R: a values' is MDP-only syntax, expected 'R: a : s ...' in a POMDP")
        if not rest:
            raise self.err(line, "R: expected values after the indices")
        vals = _numbers(rest, self.name, line, "R")
        if len(idx) == 4:
            if len(vals) != 1:
                raise self.err(line, f"R: {len(vals)} values, expected one after 'R: a : s : s' : o'")
            payload: float | np.ndarray = float(vals[0])
        elif len(idx) == 3:
            if len(vals) != O:
                raise self.err(line, f"R: row: {len(vals)} entries, expected {O} (observations)")
            payload = vals
        else:
            if len(vals) != S * O:
                raise self.err(line, f"R: matrix: {len(vals)} entries, expected {S} x {O} = {S * O}")
            payload = vals.reshape(S, O)
        idx = idx + [None] * (4 - len(idx))
        self.R.append((idx[0], idx[1], idx[2], idx[3], payload, line))

    # whole file ------------------------------------------------------------------------
    def feed(self, text: str) -> None:
        for kind, toks, line in _statements(text, self.name):
            self.last_line = line
            if kind in ("T", "O"):
                self.trans_obs(kind, toks, line)
            elif kind == "R":
                self.reward(toks, line)
            elif kind == "start":
                self.start_stmt(toks, line)
            else:
                self.preamble(kind, toks, line)

    def stack(self, kind: str, sparse: bool) -> tuple[Stack, np.ndarray, np.ndarray]:
        """Final T or O (dense or per-action CSR), plus its sorted keys and values."""
        A, S = len(self.names["action"]), len(self.names["state"])
        n_col = S if kind == "T" else len(self.names["observation"])
        keys, vals, lines = (self.T if kind == "T" else self.O).all()
        order = np.argsort(keys, kind="stable")
        sk = keys[order]
        last = np.ones(len(sk), dtype=bool)
        last[:-1] = sk[1:] != sk[:-1]
        k, v = sk[last], vals[order][last]
        rows = k // n_col
        sums = np.bincount(rows, weights=v, minlength=A * S)
        off = np.abs(sums - 1.0)
        bad = np.flatnonzero(off > EPSILON)
        if bad.size:
            r = int(bad[0])
            touched = lines[keys // n_col == r]
            line = int(touched.max()) if touched.size else self.last_line
            a, s = divmod(r, S)
            row_of = "state" if kind == "T" else "end state"
            extra = "" if touched.size else " (no entry sets this row)"
            more = f" ({bad.size} rows are wrong)" if bad.size > 1 else ""
            raise self.err(line, f"{kind}: row for action '{self.names['action'][a]}', {row_of} "
                           f"'{self.names['state'][s]}' sums to {sums[r]:.9g}, expected 1{extra}{more}")
        fix = off > TOLERANCE / 2  # margin: Pomdp re-sums in another order
        if fix.any():
            log.warning("%s: %s: renormalised %d rows whose sums were off 1 by more than %g, at most %g (worst %.3g)",
                        self.name, kind, int(fix.sum()), TOLERANCE / 2, EPSILON, float(off.max()))
            scale = np.where(fix, sums, 1.0)
            v = v / scale[rows]
        nz = v != 0
        k, v = k[nz], v[nz]
        if not sparse:
            dense = np.zeros(A * S * n_col)
            dense[k] = v
            return dense.reshape(A, S, n_col), k, v
        mats = []
        bounds = np.searchsorted(k, np.arange(A + 1, dtype=np.int64) * S * n_col)
        for a in range(A):
            ka, va = k[bounds[a]:bounds[a + 1]], v[bounds[a]:bounds[a + 1]]
            r_ = (ka // n_col) % S
            indptr = np.zeros(S + 1, dtype=np.int64)
            np.cumsum(np.bincount(r_, minlength=S), out=indptr[1:])
            mats.append(sp.csr_array((va, (ka % n_col).astype(np.int32), indptr), shape=(S, n_col)))
        return tuple(mats), k, v

    def expected_reward(self, tk: np.ndarray, tv: np.ndarray, ok: np.ndarray, ov: np.ndarray) -> np.ndarray:
        """R[a, s] = Σ_s' T Σ_o Z r(a, s, s', o), over the support of T (and Z) only."""
        A, S, O = len(self.names["action"]), len(self.names["state"]), len(self.names["observation"])
        row = tk // S  # a*S + s, sorted
        j = tk % S
        w = tv
        need_o = any(r[3] is not None or not isinstance(r[4], float) for r in self.R)
        o: np.ndarray | None = None  # the observation of each (a, s, s') entry, when an R entry needs it
        if need_o:
            zd = np.zeros(A * S * O)
            zd[ok] = ov
            a_of = row // S
            row, j = np.repeat(row, O), np.repeat(j, O)
            o = np.tile(np.arange(O), len(tk))
            w = np.repeat(w, O) * zd[(np.repeat(a_of, O) * S + j) * O + o]
            keep = w > 0
            row, j, o, w = row[keep], j[keep], o[keep], w[keep]
        ptr = np.zeros(A * S + 1, dtype=np.int64)
        np.cumsum(np.bincount(row, minlength=A * S), out=ptr[1:])
        r = np.zeros(len(w))
        for a, s, sj, so, payload, _line in self.R:
            acts = range(A) if a is None else (a,)
            for act in acts:
                lo, hi = (ptr[act * S], ptr[(act + 1) * S]) if s is None else (ptr[act * S + s], ptr[act * S + s + 1])
                if hi <= lo:
                    continue
                sel = np.arange(lo, hi)
                if sj is not None:
                    sel = sel[j[sel] == sj]
                if so is None and isinstance(payload, float):
                    r[sel] = payload
                    continue
                assert o is not None, "no observation axis"  # invariant: need_o holds for this entry
                if so is not None:
                    sel = sel[o[sel] == so]
                if isinstance(payload, float):
                    r[sel] = payload
                elif payload.ndim == 1:
                    r[sel] = payload[o[sel]]
                else:
                    r[sel] = payload[j[sel], o[sel]]
        total = np.bincount(row, weights=w * r, minlength=A * S)
        starts = ptr[:-1]
        present = ptr[1:] > starts
        R = total.copy()
        if len(r):
            lo_ = np.minimum.reduceat(r, starts[present])
            hi_ = np.maximum.reduceat(r, starts[present])
            same = lo_ == hi_
            idx = np.flatnonzero(present)[same]
            R[idx] = lo_[same]
        return R.reshape(A, S)

    def model(self, sparse: bool | None) -> Pomdp:
        for key, what in (("states", "states: N or a list of names"), ("actions", "actions: N or a list of names"),
                          ("observations", "observations: N or a list of names (an MDP file is not a POMDP)")):
            if key not in self.lines:
                raise self.err(None, f"'{key}:' missing, expected {what}")
        if self.discount is None:
            raise self.err(None, "'discount:' missing, expected e.g. 'discount: 0.95' (pomdp-solve refuses "
                           "files without it)")
        if self.values is None:
            raise self.err(None, "'values:' missing, expected 'values: reward' or 'values: cost'")
        A, S = len(self.names["action"]), len(self.names["state"])
        if sparse is None:
            sparse = S >= SPARSE_STATES or A * S * S * 8 > SPARSE_BYTES
        T, tk, tv = self.stack("T", sparse)
        Z, ok, ov = self.stack("O", sparse)
        R = self.expected_reward(tk, tv, ok, ov)
        if self.values == "cost":
            R = -R
            R[R == 0] = 0.0
        b0 = self.start if self.start is not None else np.full(S, 1.0 / S)
        try:
            return Pomdp(states=self.names["state"], actions=self.names["action"],
                         observations=self.names["observation"], T=T, Z=Z, R=R, discount=self.discount,
                         initial=b0, name=Path(self.name).stem if self.name != "<string>" else "model")
        except ModelError as e:
            raise self.err(None, str(e)) from None


def parse(text: str, name: str = "<string>", sparse: bool | None = None) -> Pomdp:
    """A model from the text of a ``.POMDP`` file; ``name`` is used in error messages."""
    p = _Parser(name)
    p.feed(text)
    return p.model(sparse)


def read(path: str | Path, *, sparse: bool | None = None) -> Pomdp:
    """Read a ``.POMDP`` file. ``sparse=None`` picks sparse storage for large models."""
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    return parse(text, name=str(path), sparse=sparse)


# ----------------------------------------------------------------------------------------
# writing


def _num(x: float) -> str:
    if x == 0.0:
        return "0"
    if x == 1.0:
        return "1"
    return repr(float(x))


def _names_line(kind: str, names: tuple[str, ...]) -> str:
    if names == tuple(str(i) for i in range(len(names))):
        return f"{kind}: {len(names)}"
    for n in names:
        if not _NAME.match(n) or n in _RESERVED:
            single = "observation" if kind == "observations" else kind[:-1]
            raise CassandraError("<write>", None, f"{kind}: {single} name '{n}' cannot be written in .POMDP "
                                 "format, expected a letter followed by letters, digits, '_' or '-' (not a keyword)")
    return f"{kind}: " + " ".join(names)


def dumps(m: Pomdp) -> str:
    """The model as ``.POMDP`` text; reading it back gives identical arrays."""
    out = [f"# {m.name}: written by layers.pomdp.cassandra", f"discount: {repr(float(m.discount))}",
           "values: reward", _names_line("states", m.states), _names_line("actions", m.actions),
           _names_line("observations", m.observations), "start: " + " ".join(_num(x) for x in m.initial), ""]
    S = m.n_states
    small = S <= 64
    act = m.actions
    st = m.states if small else tuple(str(i) for i in range(S))
    for label, get in (("T", m.trans), ("O", m.obs)):
        for a in range(m.n_actions):
            mat = get(a)
            if isinstance(mat, np.ndarray) and small:
                out.append(f"{label}: {act[a]}")
                out.extend(" ".join(_num(x) for x in row) for row in mat)
            else:  # one line per non-zero entry, states and observations by number
                coo = sp.coo_array(mat)
                coo.sum_duplicates()
                order = np.lexsort((coo.col, coo.row))
                rows, cols, vals = coo.row[order].tolist(), coo.col[order].tolist(), coo.data[order].tolist()
                out.extend(f"{label}: {act[a]} : {i} : {j} {_num(x)}" for i, j, x in zip(rows, cols, vals) if x != 0.0)
            out.append("")
    for a, s in zip(*np.nonzero(m.R)):
        out.append(f"R: {act[a]} : {st[s]} : * : * {_num(m.R[a, s])}")
    out.append("")
    return "\n".join(out)


def write(m: Pomdp, path: str | Path) -> None:
    """Write the model as a ``.POMDP`` file."""
    Path(path).write_text(dumps(m), encoding="utf-8")
