"""`layers solve --solver hpomdp` and `layers evaluate` of what it writes, through real files."""

from __future__ import annotations

import json
from pathlib import Path

from layers.cli import main
from layers.pomdp import policy_file

REPO = Path(__file__).resolve().parents[1]
TAXI = str(REPO / "kb" / "models" / "taxi.pomdp")
MANUFACTURING = str(REPO / "kb" / "models" / "manufacturing.pomdp")


def test_solve_writes_a_hierarchical_policy_that_evaluate_reads(capsys, tmp_path):
    out = tmp_path / "taxi.npz"
    hier = tmp_path / "taxi.hierarchy.toml"
    hier.write_text((REPO / "kb" / "models" / "taxi.hierarchy.toml").read_text().replace(
        "[hierarchy]\n", '[hierarchy]\nsolver = "qmdp"\n', 1))
    assert main(["solve", TAXI, "--solver", "hpomdp", "--hierarchy", str(hier), "--out", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["solver"] == "hpomdp" and r["root"] == "root" and r["policy"] == str(out)
    assert [s["task"] for s in r["subtasks"]] == ["get", "put", "root"]
    assert r["subtasks"][0]["states"] == 11 and r["subtasks"][0]["reduced_states"] == 7
    p = policy_file.load_any(out)
    assert p.meta["fingerprint"] and set(p.local) == {"get", "put", "root"}
    assert main(["evaluate", TAXI, str(out), "--runs", "50", "--horizon", "30", "--json"]) == 0
    e = json.loads(capsys.readouterr().out)
    assert e["runs"] == 50 and e["mean"] == e["mean"]


def test_solve_hpomdp_errors(capsys, tmp_path):
    assert main(["solve", MANUFACTURING, "--solver", "hpomdp"]) == 2
    err = capsys.readouterr().err
    assert "needs an action hierarchy: give --hierarchy FILE or write manufacturing.hierarchy.toml" in err
    assert "manufacturing.split1.hierarchy.toml" in err
    assert main(["solve", TAXI, "--solver", "qmdp", "--hierarchy", "x.toml"]) == 2
    assert "only --solver hpomdp uses an action hierarchy" in capsys.readouterr().err
    hier = tmp_path / "h.toml"
    hier.write_text('[hierarchy]\nsolver = "qmdp"\n[hierarchy.tasks]\n'
                    'root = { children = ["west", "east", "look", "pickup", "ask", "putdown"] }\n')
    assert main(["solve", TAXI, "--solver", "hpomdp", "--hierarchy", str(hier), "--out", str(tmp_path / "x.policy")]) == 2
    assert "SARSOP's .policy format holds one set of alpha vectors, not a hierarchy" in capsys.readouterr().err
