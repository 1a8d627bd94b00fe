"""Cassandra .POMDP reader and writer: grammar features, hand-computed models, round trips,
every error message, and every shared benchmark file."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from layers.pomdp import cassandra
from layers.pomdp.cassandra import CassandraError, dumps, parse, read, write
from layers.pomdp.model import Pomdp, dense_stack

REPO = Path(__file__).resolve().parents[2]
KB = REPO / "kb" / "models"
BENCHMARKS = REPO.parent / "shared" / "pomdp-benchmarks"

HEAD = """discount: 0.9
values: reward
states: a b c
actions: x y
observations: u v
"""


def same(m1: Pomdp, m2: Pomdp) -> bool:
    """Identical names, discount and arrays (dense or sparse), the initial belief included."""
    return (
        m1.states == m2.states and m1.actions == m2.actions and m1.observations == m2.observations
        and m1.discount == m2.discount and np.array_equal(m1.initial, m2.initial)
        and np.array_equal(m1.R, m2.R)
        and np.array_equal(dense_stack(m1, "T"), dense_stack(m2, "T"))
        and np.array_equal(dense_stack(m1, "O"), dense_stack(m2, "O"))
    )


def model(body: str, head: str = HEAD, **kw: object) -> Pomdp:
    return parse(head + body, name="test.POMDP", **kw)  # type: ignore[arg-type]


BASE = """T: * identity
O: * uniform
"""


# ---------------------------------------------------------------------------------------
# shipped models, hand-computed


def test_kb_tiger_is_the_tiger_problem() -> None:
    m = read(KB / "tiger.pomdp")
    assert m.discount == 0.95
    assert m.states == ("tiger-left", "tiger-right")
    np.testing.assert_array_equal(m.T[0], np.eye(2))
    np.testing.assert_array_equal(m.T[1], np.full((2, 2), 0.5))
    np.testing.assert_array_equal(m.Z[0], [[0.85, 0.15], [0.15, 0.85]])
    np.testing.assert_array_equal(m.R, [[-1, -1], [-100, 10], [10, -100]])
    np.testing.assert_array_equal(m.initial, [0.5, 0.5])


def test_kb_tiger_matches_benchmark_file() -> None:
    if not BENCHMARKS.is_dir():
        pytest.skip(f"shared benchmarks not found at {BENCHMARKS}")
    assert same(read(KB / "tiger.pomdp"), read(BENCHMARKS / "tiger.95.POMDP"))


def test_kb_docking_hand_computed() -> None:
    m = read(KB / "docking.pomdp")
    assert m.discount == 0.9
    np.testing.assert_array_equal(m.initial, [0, 0.5, 0.5, 0])  # start include: hall room
    np.testing.assert_array_equal(m.T[0], np.eye(4))  # identity
    np.testing.assert_array_equal(m.T[1], [[0, 1, 0, 0], [0, 0.2, 0.8, 0], [0.25] * 4, [0.25] * 4])
    np.testing.assert_array_equal(m.T[2][3], [0, 0.5, 0.5, 0])  # reset = start belief
    np.testing.assert_array_equal(m.Z[0], [[1, 0], [0.5, 0.5], [0.5, 0.5], [0.5, 0.5]])
    np.testing.assert_array_equal(m.Z[1], [[0.5, 0.5], [0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])
    # values: cost -> R = -cost; hand computation in the file's header
    np.testing.assert_allclose(m.R, -np.array([[0.5] * 4, [1, 1.64, 3.95, 1], [0, 0.3, 1, 5]]), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# grammar features


@pytest.mark.parametrize(
    "lines, cells",
    [
        ("T: x : a : * 0\nT: x : a : b 1", {(0, 0)}),
        ("T: * : a : * 0\nT: * : a : b 1", {(0, 0), (1, 0)}),
        ("T: x : * : * 0\nT: x : * : b 1", {(0, 0), (0, 1), (0, 2)}),
    ],
)
def test_transition_wildcards_in_action_and_start_state(lines: str, cells: set[tuple[int, int]]) -> None:
    m = model(BASE + lines)
    for a in range(2):
        for s in range(3):
            expect = np.zeros(3)
            expect[1 if (a, s) in cells else s] = 1  # named rows go to b, the others stay identity
            np.testing.assert_array_equal(m.T[a][s], expect)


def test_transition_wildcard_end_state_and_row_forms() -> None:
    m = model(BASE + "T: y : c : * 0\nT: y : c : a 0.5\nT: y : c : 2 0.5\nT: x : b\n0.25 0.25 0.5\nT: y : a uniform\n")
    np.testing.assert_array_equal(m.T[1][2], [0.5, 0, 0.5])
    np.testing.assert_array_equal(m.T[0][1], [0.25, 0.25, 0.5])
    np.testing.assert_array_equal(m.T[1][0], [1 / 3] * 3)
    np.testing.assert_array_equal(m.T[0][0], [1, 0, 0])


def test_observation_wildcards_rows_and_matrix() -> None:
    m = model("T: * identity\nO: * : * : u 0.25\nO: * : * : v 0.75\nO: y : b : * 0.5\n"
              "O: x : c\n1 0\nO: y\n0.1 0.9\n0.2 0.8\n0.3 0.7\n")
    np.testing.assert_array_equal(m.Z[0], [[0.25, 0.75], [0.25, 0.75], [1, 0]])
    np.testing.assert_array_equal(m.Z[1], [[0.1, 0.9], [0.2, 0.8], [0.3, 0.7]])


def test_matrix_over_all_actions_and_later_entries_override() -> None:
    m = model("T: *\n0 1 0\n0 0 1\n1 0 0\nT: y : a : a 1\nT: y : a : b 0\n" "O: * uniform\n")
    np.testing.assert_array_equal(m.T[0], [[0, 1, 0], [0, 0, 1], [1, 0, 0]])
    np.testing.assert_array_equal(m.T[1][0], [1, 0, 0])


def test_identity_uniform_reset_and_start_vector() -> None:
    m = model("start: 0.2 0.3 0.5\nT: x identity\nT: y uniform\nT: y : b reset\nO: * uniform\n")
    np.testing.assert_array_equal(m.T[0], np.eye(3))
    np.testing.assert_array_equal(m.T[1][0], [1 / 3] * 3)
    np.testing.assert_array_equal(m.T[1][1], [0.2, 0.3, 0.5])
    np.testing.assert_array_equal(m.initial, [0.2, 0.3, 0.5])


@pytest.mark.parametrize(
    "start, expect",
    [
        ("", [1 / 3] * 3),
        ("start: uniform", [1 / 3] * 3),
        ("start: b", [0, 1, 0]),
        ("start: 2", [0, 0, 1]),
        ("start include: a c", [0.5, 0, 0.5]),
        ("start include: 1", [0, 1, 0]),
        ("start exclude: a", [0, 0.5, 0.5]),
        ("start:\n0 1. 0", [0, 1, 0]),
    ],
)
def test_start_variants(start: str, expect: list[float]) -> None:
    np.testing.assert_allclose(model(start + "\n" + BASE).initial, expect, rtol=0, atol=1e-15)


def test_counts_give_numeric_names_and_names_or_numbers_index() -> None:
    head = "discount: 1\nvalues: reward\nstates: 2\nactions: go stay\nobservations: 1\n"
    m = parse(head + "T: go : 0 : 1 1.0\nT: go : 1 : 0 1\nT: stay identity\nO: * uniform\nR: 1 : * : * : * 3",
              name="n.POMDP")
    assert m.states == ("0", "1") and m.observations == ("0",)
    np.testing.assert_array_equal(m.T[0], [[0, 1], [1, 0]])
    np.testing.assert_array_equal(m.R, [[0, 0], [3, 3]])


def test_numbers_comments_and_colons_without_spaces() -> None:
    m = model("T:*:*:* 0 # clear\nT:*:*:a 1.\nO:x:*\n.5 5e-1\nO:y:*:u 1e-0\n# comment line\n"
              "R:x:a:*:* -2.5\nR:x:b:*:* - 1E1\nR:y:c:*:* +4\n")
    np.testing.assert_array_equal(m.T[0][:, 0], 1)
    np.testing.assert_array_equal(m.Z[0], 0.5)
    np.testing.assert_array_equal(m.Z[1][:, 0], 1)
    np.testing.assert_array_equal(m.R, [[-2.5, -10, 0], [0, 0, 4]])


def test_statement_may_start_in_the_middle_of_a_line() -> None:
    m = model("T: * identity O: x uniform O: y\n1 0 1 0 1 0\n")
    np.testing.assert_array_equal(m.Z[1][:, 0], 1)
    np.testing.assert_array_equal(m.Z[0], 0.5)


def test_reward_depending_on_end_state_and_observation_is_an_expectation() -> None:
    # action x from a: T = (0.5 a, 0.5 b); O[x, a] = (1, 0), O[x, b] = (0.25, 0.75)
    body = ("T: * identity\nT: x : a\n0.5 0.5 0\nO: * uniform\nO: x : a\n1 0\nO: x : b\n0.25 0.75\n"
            "R: x : a : * : * 1\nR: x : a : b : v 9\nR: x : a : a\n4 100\nR: y : * : * : u -2\n"
            "R: y : c\n0 0\n0 0\n6 8\n")
    m = model(body)
    # R[x, a] = 0.5 * (1 * 4 + 0 * 100) + 0.5 * (0.25 * 1 + 0.75 * 9) = 2 + 3.5 = 5.5
    assert m.R[0, 0] == pytest.approx(5.5, abs=1e-12)
    assert m.R[0, 1] == 0 and m.R[0, 2] == 0
    # y keeps the state; O uniform: R[y, a] = 0.5 * -2 + 0.5 * 0 = -1; R[y, c] = 0.5 * 6 + 0.5 * 8 = 7
    np.testing.assert_allclose(m.R[1], [-1, -1, 7], rtol=0, atol=1e-12)


def test_values_cost_negates() -> None:
    m = model(BASE + "R: x : * : * : * 3\n", head=HEAD.replace("reward", "cost"))
    np.testing.assert_array_equal(m.R, [[-3, -3, -3], [0, 0, 0]])
    assert not np.signbit(m.R[1]).any()


def test_sparse_storage_is_chosen_for_large_models_and_can_be_forced() -> None:
    assert not model(BASE).sparse
    assert model(BASE, sparse=True).sparse
    big = "discount: 0.5\nvalues: reward\nstates: 600\nactions: 1\nobservations: 1\nT: 0 identity\nO: 0 uniform\n"
    m = parse(big)
    assert m.sparse and m.nnz()["T"] == 600


def test_rows_within_pomdp_solve_epsilon_are_renormalised_with_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    body = "T: * identity\nT: x : a\n0.333334 0.333334 0.333334\nO: * uniform\n"
    with caplog.at_level(logging.WARNING, logger="layers.pomdp.cassandra"):
        m = model(body)
    assert "renormalised 1 rows" in caplog.text
    assert abs(m.T[0][0].sum() - 1) < 1e-15
    # within 5e-7 rows are kept exactly as written
    m = model("T: * identity\nT: x : a\n0.3333333 0.3333333 0.3333334\nO: * uniform\n")
    np.testing.assert_array_equal(m.T[0][0], [0.3333333, 0.3333333, 0.3333334])


# ---------------------------------------------------------------------------------------
# round trips


def random_model(rng: np.random.Generator, S: int, A: int, O: int, zeros: bool) -> Pomdp:
    def stoch(shape: tuple[int, ...]) -> np.ndarray:
        x = rng.random(shape)
        if zeros:
            x[rng.random(shape) < 0.5] = 0
            x[..., 0] += 1e-3
        return x / x.sum(axis=-1, keepdims=True)

    def names(prefix: str, n: int) -> tuple[str, ...]:
        return tuple(f"{prefix}{i}" for i in range(n)) if rng.random() < 0.5 else tuple(str(i) for i in range(n))

    return Pomdp(states=names("s", S), actions=names("a", A), observations=names("o", O), T=stoch((A, S, S)),
                 Z=stoch((A, S, O)), R=rng.normal(size=(A, S)) * 10.0 ** rng.integers(-3, 4),
                 discount=float(rng.random()), initial=stoch((S,)))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(1, 4), st.integers(1, 4), st.booleans(), st.booleans())
def test_random_models_round_trip_exactly(seed: int, S: int, A: int, O: int, zeros: bool, sparse: bool) -> None:
    m = random_model(np.random.default_rng(seed), S, A, O, zeros)
    if sparse:
        m = m.to_sparse()
    back = parse(dumps(m), sparse=sparse)
    assert back.sparse == sparse
    assert same(m, back)


def test_write_and_read_file(tmp_path: Path) -> None:
    m = read(KB / "docking.pomdp")
    write(m, tmp_path / "d.pomdp")
    assert same(m, read(tmp_path / "d.pomdp"))
    write(m.to_sparse(), tmp_path / "s.pomdp")
    back = read(tmp_path / "s.pomdp", sparse=True)
    assert back.sparse and same(m, back)


def test_writer_refuses_names_the_format_cannot_hold() -> None:
    m = read(KB / "tiger.pomdp")
    with pytest.raises(CassandraError, match="state name 'left door' cannot be written"):
        dumps(m.replace(states=("left door", "right")))


# ---------------------------------------------------------------------------------------
# errors: file:line: what was wrong and what was expected


@pytest.mark.parametrize(
    "text, message",
    [
        (HEAD + "T: * identity\nT: x : a\n0.5 0.4 0\nO: * uniform\n",
         r"test.POMDP:7: T: row for action 'x', state 'a' sums to 0.9, expected 1$"),
        (HEAD + "T: * identity\nT: x : a : b 0.2\nT: x : c : c 0.5\nO: * uniform\n",
         r"test.POMDP:7: T: row for action 'x', state 'a' sums to 1.2, expected 1 \(2 rows are wrong\)"),
        (HEAD + "T: * identity\nO: * uniform\nO: y : c : u 0.7\n",
         r"test.POMDP:8: O: row for action 'y', end state 'c' sums to 1.2, expected 1"),
        (HEAD + "T: x identity\nO: * uniform\n",
         r"test.POMDP:7: T: row for action 'y', state 'a' sums to 0, expected 1 \(no entry sets this row\) \(3 rows"),
        (HEAD + "T: x : d : a 1\n", r"test.POMDP:6: unknown state 'd'$"),
        (HEAD + "T: x : aa : a 1\n", r"test.POMDP:6: unknown state 'aa'; did you mean 'a'\?"),
        (HEAD + "T: * identity\nT: y : c\n0.3333 0.3333 0.3333\nO: * uniform\n",
         r"test.POMDP:7: T: row for action 'y', state 'c' sums to 0.9999, expected 1"),
        (HEAD + "R: x : a : * : * 1e999\n", r"test.POMDP:6: R: 1e999 is not a finite number"),
        (HEAD + "T: xx : a : a 1\n", r"test.POMDP:6: unknown action 'xx'; did you mean 'x'\?"),
        (HEAD + "O: x : a : uu 1\n", r"test.POMDP:6: unknown observation 'uu'; did you mean 'u'\?"),
        (HEAD + "T: x : 3 : a 1\n", r"test.POMDP:6: state number 3 out of range, expected 0..2"),
        (HEAD + "T: x : a\n0.5 0.5\n", r"test.POMDP:6: T: row: 2 entries, expected 3 \(states\)"),
        (HEAD + "T: x\n1 0 0\n0 1 0\n", r"test.POMDP:6: T: matrix: 6 entries, expected 3 x 3 = 9"),
        (HEAD + "O: x\n1 0 0\n", r"test.POMDP:6: O: matrix: 3 entries, expected 3 x 2 = 6"),
        (HEAD + "R: x : a : b\n1 2 3\n", r"test.POMDP:6: R: row: 3 entries, expected 2 \(observations\)"),
        (HEAD + "R: x : a\n1 2\n", r"test.POMDP:6: R: matrix: 2 entries, expected 3 x 2 = 6"),
        (HEAD + "R: x : a : b : u 1 2\n", r"test.POMDP:6: R: 2 values, expected one"),
        (HEAD + "R: x 1 2 3\n", r"test.POMDP:6: R: 'R: a values' is MDP-only syntax"),
        (HEAD + "T: x : a : b 1.5\n", r"test.POMDP:6: T: probability 1.5 out of range, expected a number in \[0, 1\]"),
        (HEAD + "T: x : a\n0.5 -0.5 1\n", r"test.POMDP:6: T: row: probability -0.5 out of range"),
        (HEAD + "T: x : a : b one\n", r"test.POMDP:6: T: 'one' is not a number"),
        (HEAD + "R: x : a : * : * 1e\n", r"test.POMDP:6: R: '1e' is not a number"),
        (HEAD + "T: x : a : b : 1.0\n", r"test.POMDP:6: T: too many ':' fields, expected 'T: a : s : s' p'"),
        (HEAD + "Q: x : a : b 1\n", r"test.POMDP:6: unknown keyword 'Q', expected one of discount"),
        (HEAD + "T: x identity\nOO: x : a : u 1\n", r"test.POMDP:7: unknown keyword 'OO'.*did you mean 'O'\?"),
        ("bogus\n" + HEAD, r"test.POMDP:1: unknown keyword 'bogus'"),
        (HEAD + "O: x : a identity\n", r"test.POMDP:6: O: row: 'identity' is only valid for a whole T: matrix"),
        (HEAD + "T: x reset\n", r"test.POMDP:6: T: matrix: 'reset' is only valid for a T: row"),
        (HEAD + "start: 0.5 0.5\n", r"test.POMDP:6: start: 2 entries, expected 3 \(one per state\)$"),
        (HEAD + "start: a b\n", r"test.POMDP:6: start: 2 entries.*use 'start include:'"),
        (HEAD + "start: 0.5 0.4 0\n", r"test.POMDP:6: start: sums to 0.9, expected 1"),
        (HEAD + "start exclude: a b c\n", r"test.POMDP:6: start exclude: excludes every state"),
        (HEAD + "T: * identity\nstart: uniform\n", r"test.POMDP:7: start: must come before the T:, O: and R:"),
        (HEAD + "T: * identity\nstates: 4\n", r"test.POMDP:7: states: must come before the T:, O: and R:"),
        (HEAD + "discount: 0.5\n", r"test.POMDP:6: discount: given twice \(first at line 1\), expected once"),
        (HEAD.replace("0.9", "1.5"), r"test.POMDP:1: discount: 1.5 out of range, expected a number in \[0, 1\]"),
        (HEAD.replace("reward", "rewards"),
         r"test.POMDP:2: values: 'rewards', expected 'reward' or 'cost'; did you mean 'reward'\?"),
        (HEAD.replace("states: a b c", "states: a b a"), r"test.POMDP:3: states: name 'a' appears twice"),
        (HEAD.replace("states: a b c", "states: a 2b c"), r"test.POMDP:3: states: '2b' is not a valid state name"),
        (HEAD.replace("states: a b c", "states: a uniform"), r"test.POMDP:3: states: 'uniform' is not a valid state"),
        (HEAD.replace("states: a b c", "states: 0"), r"test.POMDP:3: states: 0, expected at least 1"),
        (HEAD.replace("discount: 0.9\n", ""), r"test.POMDP: 'discount:' missing, expected e.g. 'discount: 0.95'"),
        (HEAD.replace("values: reward\n", ""), r"test.POMDP: 'values:' missing"),
        (HEAD.replace("observations: u v\n", ""), r"test.POMDP: 'observations:' missing.*an MDP file is not a POMDP"),
        ("discount: 0.9\nvalues: reward\nT: x identity\n", r"test.POMDP:3: 'states:' must be declared before"),
        (HEAD + "T x identity\n", r"test.POMDP:6: T: expected ':' after 'T'"),
        (HEAD + "T: x : : a 1\n", r"test.POMDP:6: T: expected a state name, number or '\*' after ':'"),
    ],
)
def test_error_messages(text: str, message: str) -> None:
    with pytest.raises(CassandraError, match=message):
        parse(text, name="test.POMDP")


def test_error_carries_file_and_line(tmp_path: Path) -> None:
    (tmp_path / "bad.POMDP").write_text(HEAD + "T: x : a : q 1\n")
    with pytest.raises(CassandraError) as info:
        read(tmp_path / "bad.POMDP")
    assert info.value.line == 6 and info.value.file.endswith("bad.POMDP")
    assert isinstance(info.value, ValueError)


# ---------------------------------------------------------------------------------------
# every shared benchmark file loads, or is refused with file, line and the exact problem

REFUSED = {
    "ejs4.POMDP": ":3: values: 'rewards', expected 'reward' or 'cost'",
    "ejs5.POMDP": ":3: values: 'rewards', expected 'reward' or 'cost'",
    "ejs6.POMDP": ":3: values: 'rewards', expected 'reward' or 'cost'",
    "ejs7.POMDP": ":3: values: 'rewards', expected 'reward' or 'cost'",
    "variants/POMDPFiles.jl/tiger.symbolic.pomdp": ":10: T: too many ':' fields",
    "variants/gym-pomdps/floatreset.v0.pomdp": ":41: unknown keyword 'OO'",
    "variants/mhahsler-pomdp/light_maze.POMDP": ":10: start: 2 entries, expected 9",
}


def benchmark_files() -> list[str]:
    if not BENCHMARKS.is_dir():
        return []
    return sorted(str(p.relative_to(BENCHMARKS)) for p in BENCHMARKS.rglob("*")
                  if p.is_file() and p.suffix.lower() == ".pomdp")


@pytest.mark.parametrize("rel", benchmark_files() or ["<absent>"])
def test_benchmark_file_loads_or_is_refused(rel: str) -> None:
    if rel == "<absent>":
        pytest.skip(f"shared benchmarks not found at {BENCHMARKS}")
    path = BENCHMARKS / rel
    if rel in REFUSED:
        with pytest.raises(CassandraError) as info:
            read(path)
        assert str(info.value).startswith(str(path) + REFUSED[rel])
        return
    m = read(path)
    assert m.n_states >= 1 and np.all(np.isfinite(m.R))
    if rel == "RockSample_7_8.pomdp":  # the largest: must come out sparse
        assert m.sparse and (m.n_states, m.n_actions, m.n_observations) == (12545, 13, 2)
        assert m.nnz()["T"] == 163085
        assert m.R.min() == -100 and m.R.max() == 10


@pytest.mark.parametrize("rel", ["tiger.95.POMDP", "bridge-repair.POMDP", "parr95.95.POMDP", "4x3.95.POMDP",
                                 "variants/gym-pomdps/4x4.pomdp", "RockSample_4_4.pomdp", "TagAvoid.pomdp",
                                 "learning.c2.pomdp"])
def test_benchmark_round_trip(rel: str) -> None:
    if not BENCHMARKS.is_dir():
        pytest.skip(f"shared benchmarks not found at {BENCHMARKS}")
    m = read(BENCHMARKS / rel)
    assert same(m, parse(dumps(m), sparse=m.sparse))
    assert same(m, parse(dumps(m.to_sparse()), sparse=True))


def test_known_benchmark_values() -> None:
    if not BENCHMARKS.is_dir():
        pytest.skip(f"shared benchmarks not found at {BENCHMARKS}")
    bridge = read(BENCHMARKS / "bridge-repair.POMDP")  # values: cost
    assert bridge.discount == 1.0 and bridge.R.max() <= 0
    parr = read(BENCHMARKS / "parr95.95.POMDP")  # start include: I
    assert parr.initial[parr.index("state", "I")] == 1.0
    assert cassandra.EPSILON == 1e-5
