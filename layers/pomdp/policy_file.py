"""Alpha-vector policies on disk: our own ``.policy.npz`` format (flat or hierarchical) and SARSOP's ``.policy`` XML.

Our format (``save`` / ``load``)
--------------------------------
An uncompressed NumPy ``.npz`` archive (a zip of ``.npy`` arrays, read with
``allow_pickle=False``) holding exactly three arrays:

- ``vectors``: float64, shape (K, S); row k is alpha_k, so V(b) = max_k alpha_k · b;
- ``actions``: int64, shape (K,); ``actions[k]`` is the index of the action of alpha_k;
- ``meta``: a 0-d unicode array holding one JSON object::

      {"format": "layers-alpha-policy", "version": 1,
       "model": "Hallway2" | null,           # name of the model the policy was made for
       "states": ["s0", ...] | null,         # that model's state names, in vector order
       "actions": ["a0", ...] | null,        # its action names, indexed by ``actions``
       "meta": {...}}                        # the policy's own meta (solver, bounds, ...)

Floats are stored in binary, so a save/load round trip is exact. When ``load`` is given a
model it checks the vector length, the action indices and (when the file carries them) the
state and action names against it, and names the file and the first mismatch.
The suggested suffix is ``.policy.npz`` (``save`` writes to the exact path it is given).

Our hierarchical format (``save_hierarchical`` / ``load_hierarchical``)
---------------------------------------------------------------------
An H-POMDP policy (:class:`layers.pomdp.hpomdp.HierarchicalPolicy`, seed 000, 3.4) in the same
kind of archive: for each task i = 0 .. n-1, in bottom-up solving order, two arrays

- ``vectors_i``: float64 (K_i, S), alpha vectors of task i's local policy over the model's full
  state space (lifted from its abstract model, if it had one);
- ``actions_i``: int64 (K_i,), each an index into task i's ``children``;

and ``meta``, one JSON object::

      {"format": "layers-hierarchical-policy", "version": 1,
       "model": ..., "states": [...], "actions": [...],   # as above (primitive actions)
       "root": "serve",                                    # the task executed first
       "tasks": [{"name": "fetch", "children": ["goto_counter", "pick"], "meta": {...}}, ...],
       "meta": {...}}                                      # the policy's meta (subtask reports)

A child names a task of ``tasks`` or else a primitive action of ``actions``. ``load_any`` reads
it too (a zip archive whose ``meta.format`` says which).

SARSOP's format (``read_sarsop`` / ``write_sarsop``)
----------------------------------------------------
What ``pomdpsol`` writes (APPL/SARSOP, ``AlphaPlanePoolSet::writeToFile``)::

    <?xml version="1.0" encoding="ISO-8859-1"?>
    <Policy version="0.1" type="value" model="NAME" xmlns:xsi="..." xsi:noNamespaceSchemaLocation="policyx.xsd">
    <AlphaVector vectorLength="S" numObsValue="1" numVectors="K">
    <Vector action="a" obsValue="0">v_0 v_1 ... v_{S-1} </Vector>
    <SparseVector action="a" obsValue="0"><Entry>i v_i</Entry>...</SparseVector>
    </AlphaVector> </Policy>

``action`` is a 0-based action index; ``obsValue`` indexes the fully observed part of a
MOMDP, which is always 0 (``numObsValue="1"``) for a flat POMDP; only flat policies are
read. Entries missing from a ``<SparseVector>`` are 0. SARSOP prints six significant digits;
``write_sarsop`` prints the shortest decimal that reads back to the same float, so our own
round trip is exact. It writes dense ``<Vector>`` elements unless ``sparse=True``: SARSOP's
own reader parses ``<Entry>`` values with a single-precision format, so dense is the safe
choice for files meant for SARSOP's tools.
"""

from __future__ import annotations

import json
import logging
import xml.etree.ElementTree as ET
import struct
import tokenize
import zipfile
import zlib
from os import PathLike
from pathlib import Path
from typing import Any, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

from layers.errors import PartsError
from layers.pomdp.hpomdp import HierarchicalPolicy, LocalPolicy
from layers.pomdp.model import Pomdp
from layers.pomdp.policy import AlphaPolicy

log = logging.getLogger(__name__)

FORMAT = "layers-alpha-policy"
HIERARCHICAL_FORMAT = "layers-hierarchical-policy"
VERSION = 1
_ZIP_MAGIC = b"PK\x03\x04"


_BROKEN = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error, NotImplementedError,
           MemoryError, struct.error, SyntaxError, tokenize.TokenError)
"""What numpy and zipfile raise on a cut or corrupted archive: a bad CRC (BadZipFile), a cut
deflate stream (zlib.error), a seek before the start (OSError), a member the directory lists but
the file lacks (KeyError), an unknown compression method (NotImplementedError), an array header
whose shape does not fit in memory (MemoryError, ValueError), an array header that is not a
Python literal (SyntaxError, or tokenize.TokenError from numpy's fallback header parser) ..."""


class PolicyFileError(PartsError):
    """A policy file is malformed or does not fit the model; names the file and the place."""

    _parts = ("path", "where", "problem")

    def __init__(self, path: str | PathLike, where: str, problem: str) -> None:
        super().__init__(f"{path}: {where}: {problem}")
        self.path = Path(path)
        self.where = where
        self.problem = problem


# ----------------------------------------------------------------------------------------
# our format
# ----------------------------------------------------------------------------------------
def _jsonable(value: Any, key: str) -> Any:
    """Meta values as JSON types (numpy scalars and arrays become numbers and lists)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v, f"{key}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), key)
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"policy meta [{key}]: {type(value).__name__} cannot be saved; use numbers, strings, lists or dicts")


def save(policy: AlphaPolicy, path: str | PathLike, *, model: Pomdp | None = None) -> None:
    """Write ``policy`` to ``path`` in our format; with ``model``, record its names and check sizes."""
    if model is not None:
        policy.check(model.n_states, model.n_actions)
    header = {
        "format": FORMAT,
        "version": VERSION,
        "model": model.name if model is not None else policy.meta.get("model"),
        "states": list(model.states) if model is not None else None,
        "actions": list(model.actions) if model is not None else None,
        "meta": _jsonable(policy.meta, "meta"),
    }
    text = json.dumps(header, allow_nan=True)
    with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to a bare path
        np.savez(f, vectors=policy.vectors, actions=policy.actions, meta=np.array(text))
    log.debug("saved %d vectors over %d states to %s", len(policy), policy.n_states, path)


def _header(path: str | PathLike, raw: np.ndarray, expected: str = FORMAT) -> dict:
    if raw.ndim != 0 or raw.dtype.kind != "U":
        raise PolicyFileError(path, "meta", f"expected a JSON string, found an array of {raw.dtype} {raw.shape}")
    try:
        header = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise PolicyFileError(path, "meta", f"not valid JSON ({exc})") from None
    if not isinstance(header, dict) or header.get("format") != expected:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise PolicyFileError(path, "meta.format", f"{found!r}, expected {expected!r}")
    if header.get("version") != VERSION:
        raise PolicyFileError(path, "meta.version", f"{header.get('version')!r}, expected {VERSION} (written by a newer layers?)")
    if not isinstance(header.get("meta", {}), dict):
        raise PolicyFileError(path, "meta.meta", "expected a JSON object")
    return header


def _arrays(path: str | PathLike) -> dict[str, np.ndarray]:
    """Every array of a ``.npz`` archive (no pickles), or :class:`PolicyFileError`."""
    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except _BROKEN as exc:
        raise PolicyFileError(path, "file", f"not a layers policy archive ({str(exc) or type(exc).__name__})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise PolicyFileError(path, "file", "a single .npy array, expected a .npz archive of vectors, actions and meta")
    with archive:
        name = None
        try:
            arrays = {}
            for name in archive.files:   # each member is read (and decompressed) here, not by np.load
                arrays[name] = archive[name]
            return arrays
        except _BROKEN as exc:
            raise PolicyFileError(path, f"arrays.{name}", f"cannot be read ({str(exc) or type(exc).__name__}): "
                                  "the archive is cut short or corrupted") from None


def _require(path: str | PathLike, arrays: dict[str, np.ndarray], names: Sequence[str]) -> None:
    missing = [k for k in names if k not in arrays]
    if missing:
        raise PolicyFileError(path, "arrays", f"missing {', '.join(missing)}; found {', '.join(sorted(arrays)) or 'none'}")


def _vectors(path: str | PathLike, vectors: np.ndarray, actions: np.ndarray, vname: str = "vectors",
             aname: str = "actions") -> None:
    """Raise unless (vectors, actions) are a (K, S) float and a (K,) integer array, all finite."""
    if vectors.ndim != 2 or vectors.dtype.kind != "f":
        raise PolicyFileError(path, vname, f"expected a (K, S) float array, found {vectors.dtype} {vectors.shape}")
    if actions.ndim != 1 or actions.dtype.kind not in "iu":
        raise PolicyFileError(path, aname, f"expected a (K,) integer array, found {actions.dtype} {actions.shape}")
    if actions.shape[0] != vectors.shape[0]:
        raise PolicyFileError(path, aname, f"{actions.shape[0]} actions for {vectors.shape[0]} vectors; expected one per vector")
    if not np.all(np.isfinite(vectors)):
        k, s = np.argwhere(~np.isfinite(vectors))[0]
        raise PolicyFileError(path, f"{vname}[{k}, {s}]", f"{vectors[k, s]} is not finite")


def load(path: str | PathLike, *, model: Pomdp | None = None) -> AlphaPolicy:
    """Read a policy written by :func:`save`; with ``model``, check that it fits it."""
    arrays = _arrays(path)
    _require(path, arrays, ("vectors", "actions", "meta"))
    vectors, actions = arrays["vectors"], arrays["actions"]
    header = _header(path, arrays["meta"])
    _vectors(path, vectors, actions)
    meta = dict(header.get("meta") or {})
    if header.get("model") is not None:
        meta.setdefault("model", header["model"])
    policy = AlphaPolicy(vectors, actions, meta)
    if model is not None:
        _check_fits(path, policy, model, header.get("model"), header.get("states"), header.get("actions"))
    return policy


def _first_difference(path: str | PathLike, kind: str, found: Sequence[str], expected: Sequence[str]) -> None:
    if list(found) == list(expected):
        return
    if len(found) != len(expected):
        raise PolicyFileError(path, kind, f"the file names {len(found)} {kind}, the model has {len(expected)}")
    i = next(i for i, (f, e) in enumerate(zip(found, expected)) if f != e)
    raise PolicyFileError(path, f"{kind}[{i}]", f"the file has '{found[i]}', the model has '{expected[i]}'")


def _check_fits(
    path: str | PathLike, policy: AlphaPolicy, model: Pomdp, name: str | None,
    states: Sequence[str] | None, actions: Sequence[str] | None,
) -> None:
    """Raise unless ``policy`` (read from ``path``) fits ``model``; names the first mismatch."""
    if policy.n_states != model.n_states:
        raise PolicyFileError(
            path, "vectors", f"vectors have {policy.n_states} entries, model '{model.name}' has {model.n_states} states"
        )
    top = int(policy.actions.max())
    if top >= model.n_actions:
        raise PolicyFileError(path, "actions", f"action index {top}, model '{model.name}' has {model.n_actions} actions")
    if states is not None:
        _first_difference(path, "states", states, model.states)
    if actions is not None:
        _first_difference(path, "actions", actions, model.actions)
    if name is not None and name != model.name:
        log.warning("%s: policy was made for model '%s', using it with model '%s'", path, name, model.name)


# ----------------------------------------------------------------------------------------
# our hierarchical format
# ----------------------------------------------------------------------------------------
def save_hierarchical(policy: HierarchicalPolicy, path: str | PathLike, *, model: Pomdp | None = None) -> None:
    """Write an H-POMDP policy to ``path`` (format in the module doc); with ``model``, record its
    names and check sizes."""
    if model is not None:
        policy.check(model.n_states, model.n_actions)
    tasks = list(policy.local.values())
    header = {
        "format": HIERARCHICAL_FORMAT, "version": VERSION,
        "model": model.name if model is not None else policy.meta.get("model"),
        "states": list(model.states) if model is not None else None,
        "actions": list(policy.actions),
        "root": policy.root,
        "tasks": [{"name": lp.task, "children": list(lp.children), "meta": _jsonable(lp.policy.meta, f"tasks.{lp.task}.meta")}
                  for lp in tasks],
        "meta": _jsonable(policy.meta, "meta"),
    }
    arrays: dict[str, np.ndarray] = {"meta": np.array(json.dumps(header, allow_nan=True))}
    for i, lp in enumerate(tasks):
        arrays[f"vectors_{i}"] = lp.policy.vectors
        arrays[f"actions_{i}"] = lp.policy.actions
    with open(path, "wb") as f:
        np.savez(f, allow_pickle=False, **arrays)  # named, so that mypy knows no key of arrays is it
    log.debug("saved a hierarchical policy of %d tasks (%d vectors) to %s", len(tasks), len(policy), path)


def load_hierarchical(path: str | PathLike, *, model: Pomdp | None = None) -> HierarchicalPolicy:
    """Read a policy written by :func:`save_hierarchical`; with ``model``, check that it fits it."""
    arrays = _arrays(path)
    _require(path, arrays, ("meta",))
    header = _header(path, arrays["meta"], HIERARCHICAL_FORMAT)
    tasks = header.get("tasks")
    if not isinstance(tasks, list) or not tasks:
        raise PolicyFileError(path, "meta.tasks", "expected a non-empty list of {name, children, meta}")
    actions = header.get("actions")
    if not isinstance(actions, list) or not all(isinstance(a, str) for a in actions):
        raise PolicyFileError(path, "meta.actions", "expected the list of the model's primitive action names")
    local: dict[str, LocalPolicy] = {}
    for i, t in enumerate(tasks):
        where = f"meta.tasks[{i}]"
        if not isinstance(t, dict) or not isinstance(t.get("name"), str) or not isinstance(t.get("children"), list) \
                or not t["children"] or not all(isinstance(c, str) for c in t["children"]):
            raise PolicyFileError(path, where, "expected {\"name\": \"...\", \"children\": [names], \"meta\": {...}}")
        _require(path, arrays, (f"vectors_{i}", f"actions_{i}"))
        vectors, acts = arrays[f"vectors_{i}"], arrays[f"actions_{i}"]
        _vectors(path, vectors, acts, f"vectors_{i}", f"actions_{i}")
        if acts.size and (int(acts.min()) < 0 or int(acts.max()) >= len(t["children"])):
            raise PolicyFileError(path, f"actions_{i}", f"index {int(acts.max())} for task '{t['name']}', "
                                                        f"which has {len(t['children'])} children")
        local[t["name"]] = LocalPolicy(t["name"], tuple(t["children"]), AlphaPolicy(vectors, acts, dict(t.get("meta") or {})))
    for i, t in enumerate(tasks):
        for j, c in enumerate(t["children"]):
            if c not in local and c not in actions:
                raise PolicyFileError(path, f"meta.tasks[{i}].children[{j}]",
                                      f"'{c}' is neither a task of the file nor one of its actions")
    root = header.get("root")
    if root not in local:
        raise PolicyFileError(path, "meta.root", f"{root!r} is not one of the file's tasks")
    sizes = {lp.policy.n_states for lp in local.values()}
    if len(sizes) != 1:
        raise PolicyFileError(path, "vectors", f"tasks have vectors of different lengths {sorted(sizes)}")
    meta = dict(header.get("meta") or {})
    if header.get("model") is not None:
        meta.setdefault("model", header["model"])
    policy = HierarchicalPolicy(root, local, tuple(actions), meta)
    if model is not None:
        if policy.n_states != model.n_states:
            raise PolicyFileError(path, "vectors", f"vectors have {policy.n_states} entries, model '{model.name}' "
                                                   f"has {model.n_states} states")
        _first_difference(path, "actions", actions, model.actions)
        if header.get("states") is not None:
            _first_difference(path, "states", header["states"], model.states)
    return policy


# ----------------------------------------------------------------------------------------
# SARSOP's format
# ----------------------------------------------------------------------------------------
def _int_attr(path: str | PathLike, elem: ET.Element, where: str, name: str, default: int | None = None) -> int:
    text = elem.get(name)
    if text is None:
        if default is not None:
            return default
        raise PolicyFileError(path, where, f"missing attribute {name}=\"...\" (an integer)")
    try:
        value = int(text.strip())
    except ValueError:
        raise PolicyFileError(path, where, f'{name}="{text}" is not an integer') from None
    if value < 0:
        raise PolicyFileError(path, where, f'{name}="{text}" is negative')
    return value


def _floats(path: str | PathLike, where: str, tokens: list[str]) -> np.ndarray:
    try:
        values = np.array(tokens, dtype=float)
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise PolicyFileError(path, where, f"'{bad}' is not a number") from None
    if not np.all(np.isfinite(values)):
        bad = tokens[int(np.flatnonzero(~np.isfinite(values))[0])]
        raise PolicyFileError(path, where, f"'{bad}' is not a finite number")
    return values


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _sparse_fast(entries: list[ET.Element], length: int) -> np.ndarray | None:
    """A <SparseVector>'s entries read all at once, or None if any is doubtful (then the
    entry-by-entry loop of :func:`_vector` finds and names the bad one)."""
    pairs = [(e.text or "").split() for e in entries]
    if any(e.tag != "Entry" for e in entries) or any(len(p) != 2 for p in pairs):
        return None
    try:
        index = np.array([p[0] for p in pairs], dtype=np.int64)
        value = np.array([p[1] for p in pairs], dtype=float)
    except (ValueError, OverflowError):
        return None
    if not (np.all((index >= 0) & (index < length)) and np.all(np.isfinite(value))):
        return None
    alpha = np.zeros(length)
    alpha[index] = value
    return alpha


def _vector(path: str | PathLike, elem: ET.Element, where: str, length: int) -> np.ndarray:
    """The alpha vector of one <Vector> or <SparseVector> element."""
    if elem.tag == "Vector":
        tokens = (elem.text or "").split()
        if len(tokens) != length:
            raise PolicyFileError(path, where, f"{len(tokens)} numbers, expected vectorLength={length}")
        return _floats(path, where, tokens)
    entries = list(elem)
    fast = _sparse_fast(entries, length)
    if fast is not None:
        return fast
    alpha = np.zeros(length)
    for j, entry in enumerate(entries):
        here = f"{where} <Entry> {j + 1}"
        if entry.tag != "Entry":
            raise PolicyFileError(path, here, f"unexpected element <{entry.tag}>, expected <Entry>index value</Entry>")
        tokens = (entry.text or "").split()
        if len(tokens) != 2:
            raise PolicyFileError(path, here, f"'{(entry.text or '').strip()}', expected 'index value'")
        try:
            i = int(tokens[0])
        except ValueError:
            raise PolicyFileError(path, here, f"index '{tokens[0]}' is not an integer") from None
        if not 0 <= i < length:
            raise PolicyFileError(path, here, f"index {i} is outside 0..{length - 1} (vectorLength={length})")
        alpha[i] = _floats(path, here, tokens[1:])[0]
    return alpha


def read_sarsop(path: str | PathLike, *, model: Pomdp | None = None) -> AlphaPolicy:
    """Read a SARSOP ``.policy`` XML file (dense and sparse vectors); with ``model``, check sizes.

    The file is parsed incrementally, so policies of large models need not fit in memory twice.
    """
    vectors: list[np.ndarray] = []
    actions: list[int] = []
    length = declared = -1
    name: str | None = None
    depth = 0
    try:
        for event, elem in ET.iterparse(path, events=("start", "end")):
            if event == "start":
                depth += 1
                if depth == 1:
                    if elem.tag != "Policy":
                        raise PolicyFileError(path, f"<{elem.tag}>", "root element must be <Policy>")
                    if elem.get("type", "value") != "value":
                        raise PolicyFileError(path, "<Policy>", f'type="{elem.get("type")}", only type="value" is supported')
                    name = elem.get("model")
                elif depth == 2 and elem.tag == "AlphaVector":
                    length = _int_attr(path, elem, "<AlphaVector>", "vectorLength")
                    if length == 0:
                        raise PolicyFileError(path, "<AlphaVector>", 'vectorLength="0", expected the number of states')
                    declared = _int_attr(path, elem, "<AlphaVector>", "numVectors", default=-1)
                    n_obs = _int_attr(path, elem, "<AlphaVector>", "numObsValue", default=1)
                    if n_obs != 1:
                        raise PolicyFileError(
                            path, "<AlphaVector>",
                            f'numObsValue="{n_obs}": a MOMDP policy with observed state variables; only flat POMDP policies (numObsValue="1") are supported',
                        )
                continue
            depth -= 1
            if depth == 2 and elem.tag in ("Vector", "SparseVector"):
                where = f"<{elem.tag}> {len(vectors) + 1}"
                if length < 0:
                    raise PolicyFileError(path, where, "found outside <AlphaVector vectorLength=...>")
                actions.append(_int_attr(path, elem, where, "action"))
                obs_value = _int_attr(path, elem, where, "obsValue", default=0)
                if obs_value != 0:
                    raise PolicyFileError(path, where, f'obsValue="{obs_value}", expected "0" (numObsValue="1")')
                vectors.append(_vector(path, elem, where, length))
                elem.clear()
            elif depth == 2 and elem.tag != "AlphaVector":
                log.debug("%s: ignoring element <%s>", path, elem.tag)
    except ET.ParseError as exc:
        raise PolicyFileError(path, f"line {exc.position[0]}", f"not well-formed XML ({exc})") from None
    if length < 0:
        raise PolicyFileError(path, "<Policy>", "no <AlphaVector vectorLength=...> element")
    if not vectors:
        raise PolicyFileError(path, "<AlphaVector>", "contains no <Vector> or <SparseVector>; expected at least one")
    if declared >= 0 and declared != len(vectors):
        raise PolicyFileError(path, "<AlphaVector>", f'numVectors="{declared}" but {len(vectors)} vectors were found')
    meta: dict[str, Any] = {"solver": "sarsop", "source": str(path)}
    if name is not None:
        meta["model"] = name
    policy = AlphaPolicy(np.stack(vectors), np.array(actions, dtype=np.int64), meta)
    if model is not None:
        _check_fits(path, policy, model, name, None, None)
    return policy


def write_sarsop(
    policy: AlphaPolicy, path: str | PathLike, *, model_name: str | None = None, sparse: bool = False
) -> None:
    """Write ``policy`` as SARSOP ``.policy`` XML (dense ``<Vector>``; ``<SparseVector>`` if ``sparse``).

    ``model_name`` fills the ``model`` attribute (default: ``policy.meta['model']``). Numbers are
    written with Python's shortest round-trip repr, so :func:`read_sarsop` gives back the same floats.
    """
    name = model_name if model_name is not None else str(policy.meta.get("model", "unknown"))
    K, S = policy.vectors.shape
    with open(path, "w", encoding="ISO-8859-1", errors="xmlcharrefreplace", newline="\n") as f:
        f.write('<?xml version="1.0" encoding="ISO-8859-1"?>\n')
        f.write(
            f'<Policy version="0.1" type="value" model={quoteattr(name)} '
            'xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="policyx.xsd">\n'
        )
        f.write(f'<AlphaVector vectorLength="{S}" numObsValue="1" numVectors="{K}">\n')
        for alpha, a in zip(policy.vectors.tolist(), policy.actions.tolist()):
            if sparse:
                entries = "".join(f"<Entry>{i} {v!r}</Entry>" for i, v in enumerate(alpha) if v != 0.0)
                f.write(f'<SparseVector action="{a}" obsValue="0">{entries}</SparseVector>\n')
            else:
                f.write(f'<Vector action="{a}" obsValue="0">{" ".join(map(repr, alpha))} </Vector>\n')
        f.write("</AlphaVector> </Policy>\n")
    log.debug("wrote %d vectors over %d states to %s", K, S, path)


# ----------------------------------------------------------------------------------------
# any
# ----------------------------------------------------------------------------------------
def is_hierarchical(path: str | PathLike) -> bool:
    """True when ``path`` is an archive whose meta says it holds a hierarchical policy."""
    try:
        with zipfile.ZipFile(path) as z, z.open("meta.npy") as f:
            raw = np.lib.format.read_array(f, allow_pickle=False)
    except _BROKEN:
        return False
    try:
        return raw.ndim == 0 and json.loads(str(raw)).get("format") == HIERARCHICAL_FORMAT
    except (json.JSONDecodeError, AttributeError):
        return False


def load_any(path: str | PathLike, *, model: Pomdp | None = None) -> AlphaPolicy | HierarchicalPolicy:
    """Read any of the three formats, decided by the file's first bytes (zip archive or XML) and,
    for an archive, by its ``meta.format``."""
    with open(path, "rb") as f:
        head = f.read(64)
    if head.startswith(_ZIP_MAGIC):
        if is_hierarchical(path):
            return load_hierarchical(path, model=model)
        return load(path, model=model)
    text = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if text.startswith(b"<"):
        return read_sarsop(path, model=model)
    raise PolicyFileError(
        path, "file",
        f"neither a layers policy archive (.policy.npz) nor SARSOP .policy XML (starts with {head[:16]!r})",
    )
