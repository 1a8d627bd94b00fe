"""Scenarios and models by path, by name on $LAYERS_KB, or shipped inside the package."""

import json
import shutil

import pytest

from layers.cli import main
from layers.kb import KbError, find, find_model, scenarios
from layers.kb.library import search_path, shipped


def test_the_shipped_scenarios_are_found_by_name_from_anywhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("LAYERS_KB", raising=False)
    assert find("waiter") == shipped() / "waiter"
    assert find_model("tiger") == shipped() / "models" / "tiger.pomdp"
    assert [s.name for s in scenarios()] == ["waiter"]


def test_layers_kb_puts_the_user_s_folders_first(tmp_path, monkeypatch):
    mine = tmp_path / "mykb"
    shutil.copytree(shipped() / "waiter", mine / "waiter")
    shutil.copytree(shipped() / "waiter", mine / "cafe")
    (mine / "cafe" / "scenario.toml").write_text((mine / "cafe" / "scenario.toml").read_text()
                                                 .replace('description = "', 'description = "my own: '))
    monkeypatch.setenv("LAYERS_KB", str(mine))
    assert search_path()[0] == mine
    assert find("waiter") == mine / "waiter"            # the user's copy wins
    found = {s.name: s for s in scenarios()}
    assert set(found) == {"waiter", "cafe"} and found["cafe"].description.startswith("my own")


def test_unknown_names_say_what_there_is(monkeypatch):
    monkeypatch.delenv("LAYERS_KB", raising=False)
    with pytest.raises(KbError, match="no such scenario directory; did you mean 'waiter'.*scenarios found: waiter"):
        find("waitr")
    with pytest.raises(KbError, match="no such file or scenario directory; did you mean 'tiger'"):
        find_model("tigr")


def test_kb_list(capsys, monkeypatch):
    monkeypatch.delenv("LAYERS_KB", raising=False)
    assert main(["kb", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in out["scenarios"]] == ["waiter"]
    assert {"tiger", "docking"} <= {m["name"] for m in out["models"]}
    assert main(["kb", "list"]) == 0
    assert "waiter  fetch a cup" in capsys.readouterr().out
