"""The `layers` command as a user calls it: exit status, JSON keys, errors naming what was wrong."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from layers.cli import main

REPO = Path(__file__).resolve().parents[1]
TIGER = str(REPO / "kb" / "models" / "tiger.pomdp")


def run_json(capsys, *argv: str) -> dict:
    assert main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_solve_json_reports_honest_bounds_around_the_optimum(capsys, tmp_path):
    out = tmp_path / "tiger.npz"
    r = run_json(capsys, "solve", TIGER, "--solver", "fib", "--out", str(out), "--json")
    for key in ("model", "solver", "states", "actions", "observations", "lower", "upper", "time_s", "alpha_vectors", "policy"):
        assert key in r
    assert (r["states"], r["actions"], r["observations"]) == (2, 3, 2)
    # tiger.95 is worth 19.3711 at the uniform belief (SARSOP, converged); FIB is above, blind below
    assert r["lower"] <= 19.3711 <= r["upper"]
    assert r["upper"] == pytest.approx(8.5 / 0.0975, abs=1e-4)
    assert r["policy"] == str(out) and out.exists()


def test_solve_without_a_solver_runs_the_default_and_writes_a_compact_policy(capsys, tmp_path):
    from layers.pomdp import policy_file

    out = tmp_path / "tiger.npz"
    r = run_json(capsys, "solve", TIGER, "--out", str(out), "--json")
    assert r["solver"] == "hybrid"
    assert 19.3711 - 1e-3 <= r["lower"] <= 19.3711 + 1e-3 <= r["upper"] + 1e-3 and r["upper"] - r["lower"] < 1e-3
    assert r["alpha_vectors"] <= 10 < 100 < r["alpha_vectors_solved"] and r["compact_s"] > 0
    p = policy_file.load(out)
    assert len(p) == r["alpha_vectors"] and p.value([0.5, 0.5]) == r["lower"] == p.meta["lower"]


def test_evaluate_json_of_a_written_policy(capsys, tmp_path):
    out = tmp_path / "tiger.policy"
    run_json(capsys, "solve", TIGER, "--solver", "qmdp", "--out", str(out), "--json")
    r = run_json(capsys, "evaluate", TIGER, str(out), "--runs", "2000", "--horizon", "60", "--seed", "3", "--json")
    assert set(r) >= {"mean", "ci95", "runs", "horizon"}
    assert (r["runs"], r["horizon"]) == (2000, 60)
    # QMDP on tiger listens until confident: its return is positive but cannot beat the optimum
    assert 0 < r["mean"] < 19.3711 + r["ci95"]
    again = run_json(capsys, "evaluate", TIGER, str(out), "--runs", "2000", "--horizon", "60", "--seed", "3", "--json")
    assert again["mean"] == r["mean"]


def test_errors_name_what_was_wrong(capsys, tmp_path):
    assert main(["solve", TIGER, "--solver", "qmpd"]) == 2
    assert "unknown solver 'qmpd'; did you mean 'qmdp'?" in capsys.readouterr().err
    assert main(["solve", str(tmp_path / "missing.pomdp"), "--solver", "qmdp"]) == 2
    assert "missing.pomdp: no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.pomdp"
    bad.write_text("discount: 0.9\nvalues: reward\nstates: 2\nactions: 1\nobservations: 1\nT: 0\n0.5 0.5\n0.3 0.3\n")
    assert main(["solve", str(bad), "--solver", "qmdp"]) == 2
    err = capsys.readouterr().err
    assert "bad.pomdp:" in err and "sums to 0.6" in err
    assert main(["solve", TIGER, "--solver", "mdp", "--out", str(tmp_path / "m.policy")]) == 2
    assert "most likely state" in capsys.readouterr().err


def test_console_script_help_shows_an_example():
    out = subprocess.run([sys.executable, "-m", "layers.cli", "solve", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "example:" in out.stdout and "--solver" in out.stdout


WAITER = str(REPO / "kb" / "waiter")


def test_kb_check_json_and_export_read_back_equal(capsys, tmp_path):
    import numpy as np

    from layers import kb
    from layers.pomdp import cassandra

    r = run_json(capsys, "kb", "check", WAITER, "--json")
    assert (len(r["states"]), len(r["actions"]), len(r["observations"])) == (28, 12, 120)
    out = tmp_path / "waiter.pomdp"
    assert main(["kb", "export", WAITER, "--format", "pomdp", str(out)]) == 0
    capsys.readouterr()
    compiled, _ = kb.compile_model(kb.load(Path(WAITER)))
    back = cassandra.read(out)
    assert back.states == compiled.states and back.actions == compiled.actions
    for name in ("T", "Z", "R", "initial"):
        np.testing.assert_array_equal(getattr(back, name), getattr(compiled, name))
    assert main(["kb", "check", str(tmp_path / "nowhere")]) == 2
    assert "no such scenario directory" in capsys.readouterr().err


def test_horizon_is_an_h_step_problem_for_exact_and_refused_for_discounted_bounds(capsys):
    r = run_json(capsys, "solve", TIGER, "--solver", "exact", "--horizon", "1", "--json")
    assert r["lower"] == pytest.approx(-1.0) and r["alpha_vectors"] == 3  # listen, open-left, open-right
    assert main(["solve", TIGER, "--solver", "qmdp", "--horizon", "3"]) == 2
    assert "computes infinite-horizon bounds" in capsys.readouterr().err


@pytest.mark.parametrize("line, expected", [
    ("layers rep", {"replay", "report"}),
    ("layers launch waiter --controller ", {"fsm", "mdp", "pomdp", "fpomdp", "hpomdp"}),
    ("layers kb check wa", {"waiter"}),
])
def test_the_shell_completes_commands_flags_and_scenarios(tmp_path, line, expected):
    """What bash gets after ``eval "$(register-python-argcomplete layers)"`` (argcomplete's protocol)."""
    out = tmp_path / "completions"
    env = {**os.environ, "_ARGCOMPLETE": "1", "COMP_LINE": line, "COMP_POINT": str(len(line)),
           "_ARGCOMPLETE_IFS": "\n", "_ARGCOMPLETE_STDOUT_FILENAME": str(out)}
    done = subprocess.run([sys.executable, "-m", "layers.cli"], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert {w.strip() for w in out.read_text().split("\n") if w.strip()} == expected


def _commands(parser, path=("layers",)):
    """Every (sub)command parser of ``layers``, with its words."""
    import argparse

    yield path, parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from _commands(sub, path + (name,))


def test_every_help_shows_examples_and_defaults_and_names_only_files_that_ship():
    import argparse
    import re

    from layers.cli import build_parser
    from layers.kb.library import shipped
    from layers.runtime import processes

    leaves, quiet, missing = [], [], []
    runs = [(("layers", "run", name), processes.parser(name)) for name in processes.PROCESSES]
    for path, p in [*_commands(build_parser()), *runs]:
        if any(isinstance(a, argparse._SubParsersAction) for a in p._actions):
            continue
        leaves.append(path)
        if "example" not in (p.epilog or ""):
            quiet.append(" ".join(path))
        for a in p._actions:
            if not a.option_strings or not a.help or a.default in (None, False, [], (), argparse.SUPPRESS):
                continue
            if "default" not in a.help:
                quiet.append(f"{' '.join(path)} {a.option_strings[-1]} (default {a.default!r} not shown)")
        text = " ".join([p.epilog or "", p.description or ""] + [a.help or "" for a in p._actions])
        for ref in re.findall(r"(?<![\w/~-])kb/[\w/.-]*\w", text):   # the kb folder ships as layers.scenarios
            if not (shipped() / ref.removeprefix("kb/")).exists():
                missing.append(f"{' '.join(path)}: {ref}")
    assert len(leaves) > 20   # every command and every process of layers run
    assert quiet == [] and missing == []
