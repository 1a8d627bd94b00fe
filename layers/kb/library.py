"""Where scenarios and models are found: a path, the user's ``LAYERS_KB`` folders, or the shipped ones.

The scenarios and models that come with layers travel inside the package (the repository's
``kb/`` folder is installed as ``layers.scenarios`` and found with :mod:`importlib.resources`),
so an installed copy finds them from any directory. A name is looked up in this order:

1. a path to a directory (a scenario) or a file (a model): used as it is;
2. each folder of ``$LAYERS_KB`` (``os.pathsep``-separated, like ``PATH``): ``FOLDER/NAME/`` for a
   scenario, ``FOLDER/NAME``, ``FOLDER/NAME.pomdp`` or ``FOLDER/models/NAME.pomdp`` for a model;
3. the shipped ones: ``waiter`` (a scenario), ``tiger`` (``models/tiger.pomdp``).

:func:`scenarios` lists every scenario found, for ``layers kb list``.
"""

from __future__ import annotations

import importlib.resources
import os
from dataclasses import dataclass
from pathlib import Path

from layers.kb.errors import KbError
from layers.suggest import suggest

ENV = "LAYERS_KB"
MODEL_SUFFIXES = (".pomdp", ".POMDP")


def shipped() -> Path:
    """The folder of the scenarios and models that come with layers."""
    root = importlib.resources.files("layers.scenarios")
    path = Path(str(root))
    if not path.is_dir():  # an installation that is not a folder (a zip): not supported
        raise KbError(path, None, "the shipped scenarios are not a folder on disk (layers is installed zipped?)")
    return path


def search_path(environ=os.environ) -> list[Path]:
    """The folders looked in, in order: ``$LAYERS_KB``'s, then the shipped one."""
    user = [Path(p).expanduser() for p in environ.get(ENV, "").split(os.pathsep) if p.strip()]
    return user + [shipped()]


def _is_scenario(path: Path) -> bool:
    # ``models/`` holds model files (and the hierarchies over them), not a scenario
    return path.is_dir() and path.name != "models" and any(path.glob("*.toml"))


def find(name: Path | str, environ=os.environ) -> Path:
    """A scenario directory by path (``kb/waiter``) or by name (``waiter``), see the module docstring."""
    p = Path(name)
    if p.is_dir():
        return p
    if p.parent == Path("."):
        for folder in search_path(environ):
            if _is_scenario(folder / p.name):
                return folder / p.name
    known = [s.name for s in scenarios(environ)]
    raise KbError(p, None, f"no such scenario directory{suggest(str(name), known)} (a directory of the scenario's "
                           f".toml files, or one of the scenarios found: {', '.join(known) or 'none'}; "
                           f"${ENV} adds folders to look in)")


def find_model(name: Path | str, environ=os.environ) -> Path:
    """A model file (Cassandra ``.POMDP``) by path or by name (``tiger``), see the module docstring."""
    p = Path(name)
    if p.exists():
        return p
    if p.parent == Path("."):
        for folder in search_path(environ):
            for candidate in (folder / p.name, *(folder / f"{p.name}{s}" for s in MODEL_SUFFIXES),
                              *(folder / "models" / f"{p.name}{s}" for s in MODEL_SUFFIXES)):
                if candidate.is_file():
                    return candidate
    known = [m.stem for m in models(environ)]
    raise KbError(p, None, f"no such file or scenario directory{suggest(p.stem, known)} (models found by name: "
                           f"{', '.join(known) or 'none'})")


@dataclass(frozen=True)
class Found:
    """A scenario found on the search path: its name, folder and the description it gives."""

    name: str
    path: Path
    description: str


def scenarios(environ=os.environ) -> list[Found]:
    """Every scenario on the search path (the first of each name wins), sorted by name."""
    import tomllib

    seen: dict[str, Found] = {}
    for folder in search_path(environ):
        if not folder.is_dir():
            continue
        for d in sorted(folder.iterdir()):
            if d.name in seen or not _is_scenario(d):
                continue
            description = ""
            head = d / "scenario.toml"
            if head.is_file():
                try:
                    table = tomllib.loads(head.read_text(encoding="utf-8")).get("scenario", {})
                    description = str(table.get("description", "")) if isinstance(table, dict) else ""
                except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
                    description = "(scenario.toml does not parse: run layers kb check)"
            seen[d.name] = Found(d.name, d, description)
    return sorted(seen.values(), key=lambda f: f.name)


def models(environ=os.environ) -> list[Path]:
    """Every model file on the search path (``NAME.pomdp`` and ``models/NAME.pomdp``)."""
    out = []
    for folder in search_path(environ):
        for sub in (folder, folder / "models"):
            if sub.is_dir():
                out += sorted(p for p in sub.iterdir() if p.suffix in MODEL_SUFFIXES)
    return out
