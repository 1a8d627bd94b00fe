"""Knowledge-base errors that name the file, the line, the key and what was expected.

``tomllib`` gives a line and column only for syntax errors. For semantic errors (an unknown
category, a probability out of range, ...) the line is found by :func:`locate`, a small scan
of the file text that follows table headers (``[a.b]``, ``[[rules]]``) and ``key =`` lines
and returns the line of the deepest part of the key path it can see. Keys inside inline
tables or multi-line arrays resolve to the line of the enclosing key, which is where a person
would look. The scan is best effort: if nothing matches, the message has no line number.

Messages look like::

    kb/waiter/model.toml:42: [rules.3.op] unknown operation 'scal'; did you mean 'scale'?
"""

from __future__ import annotations

import os
import re
from functools import lru_cache
from pathlib import Path
from typing import Sequence

from layers.errors import PartsError

Key = tuple[str | int, ...]

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)\s*=")


def key_text(key: Key) -> str:
    """``("rules", 3, "op")`` -> ``rules.3.op``."""
    return ".".join(str(k) for k in key)


def _display(path: Path) -> str:
    """The path relative to the working directory when it lies inside it, else as given."""
    try:
        rel = os.path.relpath(path)
    except ValueError:  # another drive (Windows)
        return str(path)
    return str(path) if rel.startswith("..") else rel


class KbError(PartsError):
    """A knowledge-base file is malformed; the message names the file, line and key."""

    _parts = ("path", "key", "problem", "line")

    def __init__(self, path: Path | str | None, key: Key | str | None, problem: str, line: int | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.key = key_text(key) if isinstance(key, tuple) else key
        self.problem = problem
        if line is None and self.path is not None and isinstance(key, tuple) and key:
            line = locate(self.path, key)
        self.line = line
        where = _display(self.path) if self.path is not None else "<kb>"
        if line is not None:
            where += f":{line}"
        text = f"{where}: [{self.key}] {problem}" if self.key else f"{where}: {problem}"
        super().__init__(text)


def _split_dotted(text: str) -> list[str]:
    parts = re.findall(r"\"[^\"]*\"|'[^']*'|[^.\s]+", text)
    return [p[1:-1] if p[:1] in "\"'" else p for p in parts]


@lru_cache(maxsize=64)
def _index(path: str, mtime: float) -> tuple[tuple[Key, int], ...]:
    """(key path, line) for every header and key line of a TOML file."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return ()
    out: list[tuple[Key, int]] = []
    table: Key = ()
    counts: dict[Key, int] = {}
    in_multiline = False
    array: Key | None = None
    element = depth = 0
    for n, line in enumerate(lines, start=1):
        if in_multiline:
            if line.count('"""') % 2 == 1 or line.count("'''") % 2 == 1:
                in_multiline = False
            continue
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        head = _HEADER.match(line)
        if head and not _KEY.match(line):
            parts: list[str | int] = list(_split_dotted(head.group(2)))
            if head.group(1) == "[[":
                base = tuple(parts)
                index = counts.get(base, 0)
                counts[base] = index + 1
                table = (*base, index)
            else:
                # a sub-table of the latest element of an array of tables: [rules.x] after [[rules]]
                resolved: list[str | int] = []
                for p in parts:
                    resolved.append(p)
                    arr = tuple(resolved)
                    if arr in counts:
                        resolved.append(counts[arr] - 1)
                table = tuple(resolved)
            out.append((table, n))
            continue
        if array is not None:  # inside a multi-line array: one element per line that opens '{'
            if stripped.startswith("{"):
                out.append(((*array, element), n))
                element += 1
            depth += _depth(stripped)
            if depth <= 0:
                array = None
            continue
        key = _KEY.match(line)
        if key:
            at: Key = (*table, *_split_dotted(key.group(1)))
            out.append((at, n))
            rest = line[key.end():]
            if rest.count('"""') % 2 == 1 or rest.count("'''") % 2 == 1:
                in_multiline = True
            elif rest.strip().startswith("[") and _depth(rest) > 0:
                array, element, depth = at, 0, _depth(rest)
    return tuple(out)


def _depth(text: str) -> int:
    """Net count of opened brackets and braces in a line (strings and comments ignored)."""
    text = re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', "", text).split("#", 1)[0]
    return text.count("[") + text.count("{") - text.count("]") - text.count("}")


def locate(path: Path, key: Sequence[str | int]) -> int | None:
    """Line of the longest prefix of ``key`` that appears in the file (first such line)."""
    try:
        mtime = path.stat().st_mtime
    except OSError:
        return None
    key = tuple(key)
    best, best_len = None, 0
    for k, n in _index(str(path), mtime):
        m = 0
        while m < min(len(k), len(key)) and str(k[m]) == str(key[m]):
            m += 1
        if m == len(k) and m > best_len:  # the whole of this entry is a prefix of the key
            best, best_len = n, m
    return best
