"""`layers experiment hierarchy` on a short run, and its scoring by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from layers.cli import main
from layers.experiment.hierarchy import DOMAINS, METHODS, score_rollout
from layers.pomdp.simulate import Rollout


def test_scoring_by_hand():
    # state 3 is the goal, 4 the failure. Run 0 reaches the goal at step 1 (2 actions, rewards
    # -1 and 10); run 1 fails at step 0 (1 action, -5); run 2 never ends (3 actions, -1 each).
    ro = Rollout(states=np.array([[0, 1, 3, 0], [0, 4, 0, 1], [0, 1, 2, 1]]),
                 actions=np.zeros((3, 3), dtype=int),
                 rewards=np.array([[-1.0, 10.0, 99.0], [-5.0, 99.0, 99.0], [-1.0, -1.0, -1.0]]))
    rpa, rate, steps = score_rollout(ro, 3, 4)
    assert steps == 6 and rate == pytest.approx(1 / 3) and rpa == pytest.approx((9 - 5 - 3) / 6)
    # a goal without a failure state: run 1 no longer ends at state 4 (3 actions, -5 + 99 + 99)
    rpa, rate, steps = score_rollout(ro, 3, None)
    assert steps == 8 and rate == pytest.approx(1 / 3) and rpa == pytest.approx((9 + 193 - 3) / 8)
    rpa, rate, steps = score_rollout(ro, None, None)
    assert rate is None and steps == 9 and rpa == pytest.approx(ro.rewards.mean())


def test_the_command_on_a_short_run(capsys, tmp_path):
    png = tmp_path / "figure3.png"
    assert main(["experiment", "hierarchy", "--runs", "20", "--solver", "qmdp", "--precision", "1e-3",
                 "--plot", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["domains"]) == set(DOMAINS)
    for name, r in out["domains"].items():
        for method in METHODS:
            s = r[method]
            assert {"cpu_s", "reward_per_action", "goal_rate"} <= set(s) and s["runs"] == 20
            assert np.isfinite(s["reward_per_action"]) and s["cpu_s"] >= 0
            if DOMAINS[name].goal is None:
                assert s["goal_rate"] is None
            else:
                assert 0.0 <= s["goal_rate"] <= 1.0
        assert all(sub["reduced_states"] <= sub["states"] for sub in r["H-POMDP"]["subtasks"])
    assert len(out["domains"]["manufacturing"]["decompositions"]) == 7
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["experiment", "hierarchy", "--domain", "taxi", "--runs", "5", "--solver", "qmdp", "--no-plot"]) == 0
    text = capsys.readouterr().out
    assert "taxi" in text and "H-POMDP" in text and "states 11 -> 7" in text


def test_a_bad_solver_is_named(capsys):
    assert main(["experiment", "hierarchy", "--solver", "sarsp", "--runs", "2"]) == 2
    assert "unknown solver 'sarsp'; did you mean 'sarsop'?" in capsys.readouterr().err
