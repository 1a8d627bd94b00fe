"""Flexible Programs from kb files (``kb/{scenario}/programs.toml``), checked when they are loaded.

The file holds one table per program; nodes are named, and composites refer to their children
by name, so that every node has a path and a place in the file::

    [programs.fetch_cup]
    description = "drive to the counter, grasp the cup, bring it to the person"
    root = "steps"
    [programs.fetch_cup.nodes]
    steps = {sequence = ["to_counter", "grasp", "back"]}
    to_counter = {expand = "drive", target = "counter"}
    grasp = {retry = 3, child = "grasp_once"}
    grasp_once = {skill = "GraspObject", object = "cup"}
    back = {expand = "drive", target = "wait"}

A node is a table with exactly one kind key:

=====================  =================================================================
``skill = "Name"``     a skill; every other key is a parameter (``"$p"``: program argument p)
``sequence = [..]``    children in order
``select = [..]``      branches ``{when = "condition", then = "node"}``, last maybe ``{else = "node"}``
``parallel = [..]``    children at once; ``policy = "all"`` (default) or ``"any"``
``retry = n``          ``child = "node"`` tried up to n times in all
``timeout_s = t``      ``child = "node"`` halted and failed after t seconds (or ``timeout_ns``)
``expand = "prog"``    program ``prog`` (other keys are its arguments; ``tail = true`` replaces
                       the current program instead of nesting: the step of a state machine)
``wait_s = t``         succeed after t seconds (or ``wait_ns``)
``check = "cond"``     succeed if the condition holds, fail if not
=====================  =================================================================

A program may take arguments: ``params = ["target"]``. Conditions (:mod:`layers.sequencer.condition`)
are parsed into a small syntax tree (``or``, ``and``, ``not``, comparisons, ``+``/``-``,
parentheses, numbers, quoted strings, ``true``/``false``, dotted names), never evaluated by Python.

Every error is a :class:`ProgramError` naming the file (and line when it can be found), the key,
the node path and what was expected, with the closest valid name::

    kb/waiter/programs.toml:46: [programs.pick.nodes.grasp] node pick/bounded/grasp: unknown skill
    'GraspObjet'; did you mean 'GraspObject'?
"""

from __future__ import annotations

import logging
import re
import tomllib
from pathlib import Path
from types import MappingProxyType
from typing import Any, Collection, Mapping

from layers.control.skills import SKILLS, SkillSpec
from layers.kb.errors import KbError
from layers.suggest import suggest
from layers.sequencer.condition import Condition, ConditionError, Const, Names, check_condition
from layers.sequencer.program import (
    Branch, Check, Expand, Node, Parallel, Program, Retry, Select, Sequence, Skill, Timeout, Wait,
)

log = logging.getLogger(__name__)


KINDS = ("skill", "sequence", "select", "parallel", "retry", "timeout_s", "timeout_ns",
         "expand", "wait_s", "wait_ns", "check")
_EXTRA = {"sequence": (), "select": (), "parallel": ("policy",), "retry": ("child",),
          "timeout_s": ("child",), "timeout_ns": ("child",), "wait_s": (), "wait_ns": (), "check": ()}
_PROGRAM_KEYS = ("description", "params", "root", "nodes")


class ProgramError(KbError):
    """A Flexible Program is malformed; the message names file, line, key and node path."""


def _is_scalar(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool))


class _Loader:
    def __init__(self, path: Path | None, raw: Mapping, skills: Mapping[str, SkillSpec | Collection[str]],
                 features: Mapping[str, Collection[str]] | None, states: Collection[str] | None) -> None:
        self.path = path
        # skill -> (the parameters a skill node must give, all it may give)
        self.skills = {k: (v.required, (*v.required, *v.optional)) if isinstance(v, SkillSpec) else (tuple(v), tuple(v))
                       for k, v in skills.items()}
        for key in raw:
            if key != "programs":
                raise self.error((key,), f"unknown top-level key '{key}'{suggest(key, ['programs'])}; "
                                 "expected [programs.NAME] tables")
        progs = raw.get("programs")
        if not isinstance(progs, Mapping) or not progs:
            raise self.error(("programs",), "expected one or more [programs.NAME] tables")
        self.raw = progs
        self.seen: dict[str, str] = {}  # node name -> path, in the program being read
        self.params: dict[str, tuple[str, ...]] = {}
        names: list[str] = []
        for p, t in progs.items():
            if not isinstance(t, Mapping):
                raise self.error(("programs", p), f"expected a table, got {type(t).__name__}")
            for k in t:
                if k not in _PROGRAM_KEYS:
                    raise self.error(("programs", p, k), f"unknown key '{k}'{suggest(k, _PROGRAM_KEYS)}; "
                                     f"a program has {', '.join(_PROGRAM_KEYS)}")
            self.params[p] = self._param_names(p, t.get("params", []))
            nodes = t.get("nodes")
            if not isinstance(nodes, Mapping) or not nodes:
                raise self.error(("programs", p, "nodes"), "expected a table [programs.NAME.nodes] of named nodes")
            names.extend(nodes)
        self.known = Names(frozenset(names), None if states is None else tuple(states),
                            None if features is None else {f: tuple(c) for f, c in features.items()})

    def error(self, key: tuple, problem: str, node_path: str | None = None) -> ProgramError:
        return ProgramError(self.path, key, f"node {node_path}: {problem}" if node_path else problem)

    def _param_names(self, p: str, params: Any) -> tuple[str, ...]:
        if not isinstance(params, list) or not all(isinstance(x, str) and x.isidentifier() for x in params):
            raise self.error(("programs", p, "params"), f"expected a list of names, got {params!r}")
        if len(set(params)) != len(params) or "tail" in params:
            raise self.error(("programs", p, "params"), "parameter names must be distinct and not 'tail'")
        return tuple(params)

    def programs(self) -> dict[str, Program]:
        return {p: self._program(p, t) for p, t in self.raw.items()}

    def _program(self, p: str, t: Mapping) -> Program:
        nodes = t["nodes"]
        root = t.get("root")
        if not isinstance(root, str):
            raise self.error(("programs", p, "root"), "expected the name of the root node, e.g. root = \"steps\"")
        if root not in nodes:
            raise self.error(("programs", p, "root"), f"no node '{root}'{suggest(root, nodes)}")
        self.seen = {}
        node = self._node(p, nodes, root, f"{p}/{root}", True)
        for n in nodes:
            if n not in self.seen:
                raise self.error(("programs", p, "nodes", n),
                                 f"node '{n}' is unreachable: no node of program '{p}' refers to it (root '{root}')")
        description = t.get("description", "")
        if not isinstance(description, str):
            raise self.error(("programs", p, "description"), "expected a string")
        return Program(p, node, self.params[p], description, str(self.path) if self.path else "")

    def _ref(self, p: str, nodes: Mapping, key: tuple, path: str, field: str, ref: Any, tail_ok: bool) -> Node:
        if not isinstance(ref, str):
            raise self.error(key, f"'{field}' must name a node, got {ref!r}", path)
        if ref not in nodes:
            raise self.error(key, f"'{field}' names node '{ref}', which is not defined{suggest(ref, nodes)}", path)
        return self._node(p, nodes, ref, f"{path}/{ref}", tail_ok)

    def _node(self, p: str, nodes: Mapping, name: str, path: str, tail_ok: bool) -> Node:
        key = ("programs", p, "nodes", name)
        if name in self.seen:
            raise self.error(key, f"node '{name}' is already in the tree at {self.seen[name]}; "
                             "a node has one parent (no shared children, no cycles)", path)
        self.seen[name] = path
        t = nodes[name]
        if not isinstance(t, Mapping):
            raise self.error(key, f"expected a table like {{skill = \"DriveToPos\", target = \"counter\"}}, got {t!r}", path)
        kinds = [k for k in t if k in KINDS]
        if not kinds:
            hint = next((suggest(k, KINDS) for k in t if suggest(k, KINDS)), "")
            raise self.error(key, f"no node kind among keys {sorted(t)}{hint}; expected one of {', '.join(KINDS)}", path)
        if len(kinds) > 1:
            raise self.error(key, f"keys '{kinds[0]}' and '{kinds[1]}' both give a kind; a node has one", path)
        kind = kinds[0]
        if kind in _EXTRA:
            allowed = (kind, *_EXTRA[kind])
            for k in t:
                if k not in allowed:
                    raise self.error(key, f"'{kind}' node takes no key '{k}'{suggest(k, allowed)}", path)
        value = t[kind]
        if kind == "skill":
            return self._skill(p, key, path, name, t)
        if kind == "expand":
            return self._expand(p, key, path, name, t, tail_ok)
        if kind in ("sequence", "parallel"):
            if not isinstance(value, list) or not value:
                raise self.error(key, f"'{kind}' must be a non-empty list of node names", path)
            last = len(value) - 1
            kids = tuple(self._ref(p, nodes, key, path, kind, r, tail_ok and kind == "sequence" and i == last)
                         for i, r in enumerate(value))
            if kind == "sequence":
                return Sequence(name, kids)
            policy = t.get("policy", "all")
            if policy not in ("all", "any"):
                raise self.error(key, f"policy '{policy}'{suggest(str(policy), ['all', 'any'])}; expected 'all' or 'any'", path)
            return Parallel(name, kids, policy)
        if kind == "select":
            return self._select(p, nodes, key, path, name, value, tail_ok)
        if kind == "retry":
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise self.error(key, f"retry = {value!r}: expected the number of attempts, an integer >= 1", path)
            return Retry(name, self._ref(p, nodes, key, path, "child", t.get("child"), False), value)
        if kind in ("timeout_s", "timeout_ns"):
            d = self._duration(key, path, kind, value, positive=True)
            return Timeout(name, self._ref(p, nodes, key, path, "child", t.get("child"), False), d)
        if kind in ("wait_s", "wait_ns"):
            return Wait(name, self._duration(key, path, kind, value, positive=False))
        return Check(name, self._condition(key, path, value))

    def _duration(self, key: tuple, path: str, kind: str, value: Any, positive: bool) -> int:
        ok = isinstance(value, int if kind.endswith("_ns") else (int, float)) and not isinstance(value, bool)
        if ok:
            ns = int(value) if kind.endswith("_ns") else round(value * 1e9)
            ok = ns > 0 if positive else ns >= 0
        if not ok:
            unit = "an integer number of nanoseconds" if kind.endswith("_ns") else "a number of seconds"
            raise self.error(key, f"{kind} = {value!r}: expected {unit}, {'> 0' if positive else '>= 0'}", path)
        return ns

    def _condition(self, key: tuple, path: str, text: Any) -> Condition:
        if not isinstance(text, str):
            raise self.error(key, f"a condition must be a string, got {text!r}", path)
        try:
            return check_condition(text, self.known)
        except ConditionError as exc:
            raise self.error(key, str(exc), path) from None

    def _values(self, p: str, key: tuple, path: str, t: Mapping, skip: tuple[str, ...]) -> dict[str, Any]:
        out = {}
        for k, v in t.items():
            if k in skip:
                continue
            if isinstance(v, list) and all(_is_scalar(x) for x in v):
                v = tuple(v)
            elif not _is_scalar(v):
                raise self.error(key, f"parameter '{k}' = {v!r}: expected a string, number, boolean or list of them", path)
            if isinstance(v, str) and v.startswith("$") and v[1:] not in self.params[p]:
                raise self.error(key, f"parameter '{k}' = '{v}': program '{p}' has no parameter '{v[1:]}'"
                                 f"{suggest(v[1:], self.params[p])} (params = {list(self.params[p])})", path)
            out[k] = v
        return out

    def _skill(self, p: str, key: tuple, path: str, name: str, t: Mapping) -> Skill:
        skill = t["skill"]
        if not isinstance(skill, str) or skill not in self.skills:
            hint = suggest(str(skill), self.skills) or f"; the skills are {', '.join(sorted(self.skills))}"
            raise self.error(key, f"unknown skill {skill!r}{hint}", path)
        required, valid = self.skills[skill]
        params = self._values(p, key, path, t, ("skill",))
        for k in params:
            if k not in valid:
                raise self.error(key, f"skill '{skill}' has no parameter '{k}'{suggest(k, valid)}", path)
        for k in required:
            if k not in params:
                raise self.error(key, f"skill '{skill}' needs parameter '{k}'", path)
        return Skill(name, skill, MappingProxyType(params))

    def _expand(self, p: str, key: tuple, path: str, name: str, t: Mapping, tail_ok: bool) -> Expand:
        target = t["expand"]
        if not isinstance(target, str) or target not in self.params:
            raise self.error(key, f"expand names unknown program {target!r}{suggest(str(target), self.params)}", path)
        tail = t.get("tail", False)
        if not isinstance(tail, bool):
            raise self.error(key, f"tail = {tail!r}: expected true or false", path)
        if tail and not tail_ok:
            raise self.error(key, "a tail expansion must be the program's last step (reached from the root only "
                             "through the last child of sequences and the branches of selections)", path)
        args = self._values(p, key, path, t, ("expand", "tail"))
        wanted = self.params[target]
        for k in args:
            if k not in wanted:
                raise self.error(key, f"program '{target}' has no parameter '{k}'{suggest(k, wanted)} "
                                 f"(params = {list(wanted)})", path)
        for k in wanted:
            if k not in args:
                raise self.error(key, f"program '{target}' needs argument '{k}'", path)
        return Expand(name, target, MappingProxyType(args), tail)

    def _select(self, p: str, nodes: Mapping, key: tuple, path: str, name: str, value: Any, tail_ok: bool) -> Select:
        if not isinstance(value, list) or not value:
            raise self.error(key, "'select' must be a non-empty list of {when = \"condition\", then = \"node\"} "
                             "and at last maybe {else = \"node\"}", path)
        branches: list[Branch] = []
        for i, b in enumerate(value):
            if branches and branches[-1].condition is None:
                raise self.error(key, f"branch {i + 1} is unreachable: it follows the 'else' branch", path)
            if isinstance(b, Mapping) and set(b) == {"else"}:
                branches.append(Branch(None, self._ref(p, nodes, key, path, "else", b["else"], tail_ok)))
                continue
            if not isinstance(b, Mapping) or set(b) != {"when", "then"}:
                got = sorted(b) if isinstance(b, Mapping) else b
                raise self.error(key, f"branch {i + 1}: expected {{when = \"condition\", then = \"node\"}} or "
                                 f"{{else = \"node\"}}, got {got!r}", path)
            cond = self._condition(key, path, b["when"])
            if isinstance(cond.expr, Const):
                raise self.error(key, f"branch {i + 1}: condition '{cond.text}' is constant; use else", path)
            branches.append(Branch(cond, self._ref(p, nodes, key, path, "then", b["then"], tail_ok)))
        return Select(name, tuple(branches))


def _read(source: Path | str | Mapping) -> tuple[Path | None, Mapping]:
    if isinstance(source, Mapping):
        return None, source
    path = Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProgramError(path, None, f"cannot read: {exc.strerror}") from None
    try:
        return path, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise ProgramError(path, None, f"not valid TOML: {exc}", int(m.group(1)) if m else None) from None


def load(source: Path | str | Mapping, skills: Mapping[str, SkillSpec | Collection[str]] = SKILLS, *,
         features: Mapping[str, Collection[str]] | None = None, states: Collection[str] | None = None,
         actions: Mapping[str, str | tuple[str, Mapping[str, Any]]] | None = None) -> Mapping[str, Program]:
    """Programs by name from a TOML file (path) or its parsed dict, every one checked.

    ``skills``: skill name -> :class:`~layers.control.skills.SkillSpec` (default: the control
    layer's :data:`~layers.control.skills.SKILLS`), or the collection of its parameters, all required.
    ``features`` (feature -> categories) and ``states``, when given, check the names conditions use.
    ``actions`` (action -> program name, or (program, arguments)), when given, checks that every
    action's program exists and takes those arguments.
    """
    path, raw = _read(source)
    loader = _Loader(path, raw, skills, features, states)
    programs = loader.programs()
    for action, call in (actions or {}).items():
        prog, args = (call, {}) if isinstance(call, str) else call
        if prog not in programs:
            raise ProgramError(path, ("programs",), f"action '{action}' runs program '{prog}', which is not "
                               f"defined{suggest(prog, programs)}")
        wanted = programs[prog].params
        if set(args) != set(wanted):
            raise ProgramError(path, ("programs", prog, "params"), f"action '{action}' gives program '{prog}' "
                               f"arguments {sorted(args)}, it takes {list(wanted)}")
    log.debug("loaded %d programs from %s", len(programs), path or "a dict")
    return MappingProxyType(programs)
