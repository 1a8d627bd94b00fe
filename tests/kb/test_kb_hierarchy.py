"""The [hierarchy] table: in a standalone file beside a .POMDP model and in a kb scenario;
every error names the file, the line and the key."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

import pytest

from layers.kb import KbError, load, load_hierarchy
from tests.kb.kbfixtures import WAITER, waiter_copy  # noqa: F401 (fixtures)

ACTIONS = ("listen", "open-left", "open-right")
GOOD = """
[hierarchy]
solver = "exact"

[hierarchy.tasks]
root = { children = ["listen", "open"] }
open = { children = ["open-left", "open-right"], solver = "qmdp" }
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tiger.hierarchy.toml"
    path.write_text(textwrap.dedent(text).lstrip(), encoding="utf-8")
    return path


STATES = ("tiger-left", "tiger-right")


def expect(tmp_path: Path, text: str, line_text: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(KbError) as info:
        load_hierarchy(path, ACTIONS, STATES)
    line = next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if line_text in ln)
    assert str(info.value).endswith(f"tiger.hierarchy.toml:{line}: {message}"), str(info.value)


def test_a_good_file(tmp_path):
    h = load_hierarchy(write(tmp_path, GOOD), ACTIONS)
    assert h.root == "root" and h.bottom_up() == ("open", "root")
    assert h.solver_of("open", "sarsop") == "qmdp" and h.solver_of("root", "sarsop") == "exact"


def test_errors_by_message(tmp_path):
    expect(tmp_path, GOOD.replace('"open-right"]', '"open-rigth"]'), "open-rigth",
           "[hierarchy.tasks.open.children.1] 'open-rigth' is neither a task nor an action of the model; "
           "did you mean 'open-right'?")
    cycle = GOOD.replace('["open-left", "open-right"]', '["open-left", "root"]')
    expect(tmp_path, cycle, "[hierarchy]",
           "[hierarchy.root] every task is the child of another, so the tasks form a cycle")
    expect(tmp_path, cycle.replace('solver = "exact"', 'root = "root"'), '"root"]',
           "[hierarchy.tasks.open.children.1] tasks form a cycle: root -> open -> root")
    expect(tmp_path, GOOD.replace('["open-left", "open-right"]', '["open-left"]'), "[hierarchy.tasks]",
           "[hierarchy.tasks] primitive action 'open-right' of the model under no task; every primitive action "
           "must be attached to at least one leaf (seed 000, 3.1)")
    expect(tmp_path, GOOD.replace('solver = "qmdp"', 'solver = "qmpd"'), "qmpd",
           "[hierarchy.tasks.open.solver] unknown solver 'qmpd'; did you mean 'qmdp'?; expected one of "
           "qmdp, mdp, fib, blind, pbvi, perseus, hsvi, sarsop, hybrid, exact")
    expect(tmp_path, GOOD.replace('solver = "exact"', 'solvr = "exact"'), "solvr",
           "[hierarchy.solvr] unknown key 'solvr'; did you mean 'solver'?; expected one of "
           "['root', 'solver', 'precision', 'abstraction', 'description', 'tasks']")
    expect(tmp_path, GOOD.replace('solver = "exact"', 'root = "rot"'), "rot",
           "[hierarchy.root] 'rot' is not a task; did you mean 'root'?")
    expect(tmp_path, GOOD.replace('solver = "exact"', "precision = 0"), "precision",
           "[hierarchy.precision] 0, expected a number > 0 (the solver's precision)")
    expect(tmp_path, GOOD.replace("open = {", "listen = {").replace('"listen", "open"', '"listen", "listen"'),
           "listen = {", "[hierarchy.tasks.listen] 'listen' names both a task and a primitive action of the model")
    expect(tmp_path, GOOD + "\n[other]\nx = 1\n", "[other]", "[other] unknown table 'other'; a hierarchy file holds one "
           "[hierarchy] table")
    with pytest.raises(KbError, match=r"no such hierarchy file"):
        load_hierarchy(tmp_path / "missing.toml", ACTIONS)


def test_done_states_by_name_or_pattern(tmp_path):
    done = GOOD.replace('solver = "qmdp" }', 'solver = "qmdp", done = ["tiger-*"] }')
    h = load_hierarchy(write(tmp_path, done), ACTIONS, STATES)
    assert h.tasks["open"].done == ("tiger-*",) and h.done_states("open", STATES) == (0, 1)
    expect(tmp_path, done.replace('"tiger-*"', '"tiger-lft"'), "tiger-lft",
           "[hierarchy.tasks.open.done.0] 'tiger-lft' matches no state of the model; did you mean 'tiger-left'?")
    expect(tmp_path, done.replace('["tiger-*"]', '"tiger-left"'), "done",
           "[hierarchy.tasks.open.done] 'tiger-left', expected a list of state names or patterns (* and ?) "
           "where the task's job is done")
    expect(tmp_path, done.replace('"open"] }', '"open"], done = ["tiger-left"] }'), "done = [\"tiger-left\"] }",
           "[hierarchy.tasks.root.done] the root 'root' is never done: top-down execution starts from it at every "
           "step (3.4); name the states of a task below it")


def test_the_shipped_models_end_their_subtasks_where_the_job_is_done():
    from layers.kb import find_model
    from layers.pomdp import cassandra

    models = find_model("taxi").parent
    taxi = cassandra.read(models / "taxi.pomdp")
    h = load_hierarchy(models / "taxi.hierarchy.toml", taxi.actions, taxi.states)
    assert [taxi.states[i] for i in h.done_states("put", taxi.states)] == ["delivered", "stranded"]
    assert len(h.done_states("get", taxi.states)) == 8 and h.done_states("root", taxi.states) == ()


def test_the_waiter_has_a_hierarchy_along_its_programs():
    sc = load(WAITER)
    h = sc.hierarchy
    assert h is not None and h.root == "serve"
    assert set(h.tasks["serve"].children) == {"idle", "goto_wait", "fetch", "deliver"}
    assert set(h.primitives("serve")) == set(sc.action_names)
    assert "hierarchy" not in sc.reserved


def test_a_scenario_hierarchy_error_names_its_file_and_line(waiter_copy):
    root = waiter_copy("hierarchy.toml", '"place"],', '"plce"],')
    with pytest.raises(KbError) as info:
        load(root)
    text = str(info.value)
    line = next(i for i, ln in enumerate((root / "hierarchy.toml").read_text().splitlines(), 1) if '"plce"' in ln)
    assert re.search(rf"hierarchy.toml:{line}: \[hierarchy.tasks.deliver.children.5\] 'plce' is neither a task "
                     r"nor an action of the model; did you mean 'place'\?$", text), text
