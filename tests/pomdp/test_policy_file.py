"""Policy files: our .policy.npz and SARSOP's .policy XML: round trips, a known file, every error."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from tests.conftest import tiger_model
from layers.pomdp.model import ModelError
from layers.pomdp.policy import AlphaPolicy
from layers.pomdp.policy_file import (
    PolicyFileError, load, load_any, read_sarsop, save, write_sarsop,
)

FLOATS = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=True, width=64)


@st.composite
def policies(draw) -> AlphaPolicy:
    k = draw(st.integers(1, 5))
    s = draw(st.integers(1, 6))
    vectors = draw(arrays(np.float64, (k, s), elements=FLOATS | st.just(0.0)))
    actions = draw(arrays(np.int64, (k,), elements=st.integers(0, 9)))
    meta = draw(st.dictionaries(st.sampled_from(["solver", "note", "bounds"]), st.text(max_size=5) | FLOATS, max_size=3))
    return AlphaPolicy(vectors, actions, meta)


# -- our format ---------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(policies())
def test_npz_round_trip_is_exact(p):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.policy.npz"
        save(p, path)
        q = load(path)
        assert path.is_file()  # written to the exact path, no ".npz" appended
    assert q.vectors.tobytes() == p.vectors.tobytes()  # bit for bit, -0.0 and subnormals included
    np.testing.assert_array_equal(q.actions, p.actions)
    assert q.meta == p.meta


def test_npz_records_the_model_and_checks_it_on_load(tmp_path):
    m = tiger_model()
    p = AlphaPolicy([[1.0, 2.0], [3.0, -4.0]], [0, 2], {"solver": "test", "bounds": [np.float64(-1.5), 3]})
    path = tmp_path / "tiger.policy.npz"
    save(p, path, model=m)
    q = load(path, model=m)
    assert q.meta == {"solver": "test", "bounds": [-1.5, 3], "model": "tiger"}
    with np.load(path) as z:
        header = json.loads(str(z["meta"]))
    assert header["format"] == "layers-alpha-policy" and header["version"] == 1
    assert header["states"] == ["tiger-left", "tiger-right"]
    assert header["actions"] == ["listen", "open-left", "open-right"]


def test_npz_load_names_the_mismatch(tmp_path):
    m = tiger_model()
    p = AlphaPolicy([[1.0, 2.0]], [2])
    path = tmp_path / "p.policy.npz"
    save(p, path, model=m)
    renamed = m.replace(states=("left", "tiger-right"))
    with pytest.raises(PolicyFileError, match=r"p\.policy\.npz: states\[0\]: the file has 'tiger-left', the model has 'left'"):
        load(path, model=renamed)
    acts = m.replace(actions=("listen", "open-left", "open-rite"))
    with pytest.raises(PolicyFileError, match=r"actions\[2\]: the file has 'open-right', the model has 'open-rite'"):
        load(path, model=acts)
    few = m.replace(
        actions=("listen", "open-left"), T=m.T[:2], Z=m.Z[:2], R=m.R[:2],
    )
    with pytest.raises(PolicyFileError, match=r"actions: action index 2, model 'tiger' has 2 actions"):
        load(path, model=few)
    save(AlphaPolicy([[1.0, 2.0, 3.0]], [0]), path)
    with pytest.raises(PolicyFileError, match=r"vectors: vectors have 3 entries, model 'tiger' has 2 states"):
        load(path, model=m)


def test_npz_save_refuses_a_policy_that_does_not_fit(tmp_path):
    with pytest.raises(ModelError, match="action index 5, the model has 3 actions"):
        save(AlphaPolicy([[1.0, 2.0]], [5]), tmp_path / "p.npz", model=tiger_model())
    with pytest.raises(TypeError, match=r"policy meta \[meta.when\]: object cannot be saved"):
        save(AlphaPolicy([[1.0]], [0], {"when": object()}), tmp_path / "p.npz")


def _npz(path: Path, **arrays_) -> Path:
    with open(path, "wb") as f:
        np.savez(f, **arrays_)
    return path


def _meta(**changes) -> np.ndarray:
    header = {"format": "layers-alpha-policy", "version": 1, "model": None, "states": None, "actions": None, "meta": {}}
    header.update(changes)
    return np.array(json.dumps(header))


def test_npz_errors_name_the_file_and_the_field(tmp_path):
    V, A = np.zeros((2, 3)), np.array([0, 1])
    cases = [
        (dict(vectors=V, actions=A), r"bad\.npz: arrays: missing meta; found actions, vectors"),
        (dict(vectors=V, actions=A, meta=_meta(format="other")), r"meta\.format: 'other', expected 'layers-alpha-policy'"),
        (dict(vectors=V, actions=A, meta=_meta(version=7)), r"meta\.version: 7, expected 1"),
        (dict(vectors=V, actions=A, meta=np.array("{not json")), r"meta: not valid JSON"),
        (dict(vectors=V, actions=A, meta=np.zeros(3)), r"meta: expected a JSON string"),
        (dict(vectors=V, actions=np.array([0]), meta=_meta()), r"actions: 1 actions for 2 vectors"),
        (dict(vectors=V.ravel(), actions=A, meta=_meta()), r"vectors: expected a \(K, S\) float array"),
        (dict(vectors=V, actions=A.astype(float), meta=_meta()), r"actions: expected a \(K,\) integer array"),
        (dict(vectors=np.array([[0.0, np.inf, 0.0], [0, 0, 0]]), actions=A, meta=_meta()), r"vectors\[0, 1\]: inf is not finite"),
        (dict(vectors=V, actions=A, meta=_meta(meta=[1])), r"meta\.meta: expected a JSON object"),
    ]
    for arrays_, message in cases:
        path = _npz(tmp_path / "bad.npz", **arrays_)
        with pytest.raises(PolicyFileError, match=message):
            load(path)
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(PolicyFileError, match=r"text\.npz: file: not a layers policy archive"):
        load(tmp_path / "text.npz")
    np.save(tmp_path / "one.npy", V)
    with pytest.raises(PolicyFileError, match=r"one\.npy: file: a single \.npy array"):
        load(tmp_path / "one.npy")


# -- SARSOP's format ----------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(policies(), st.booleans())
def test_sarsop_round_trip_is_exact(p, sparse):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.policy"
        write_sarsop(p, path, model_name="tiny <&> \"model\"", sparse=sparse)
        q = read_sarsop(path)
    np.testing.assert_array_equal(q.vectors, p.vectors)
    np.testing.assert_array_equal(q.actions, p.actions)
    assert q.meta["model"] == "tiny <&> \"model\"" and q.meta["solver"] == "sarsop"


TIGER_SARSOP = """<?xml version="1.0" encoding="ISO-8859-1"?>
<Policy version="0.1" type="value" model="tiger.95.POMDP" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="policyx.xsd">
<AlphaVector vectorLength="2" numObsValue="1" numVectors="4">
<Vector action="0" obsValue="0">-81.5975 28.4025 </Vector>
<Vector action="2" obsValue="0">3.01448 -96.9855 </Vector>
<SparseVector action="1" obsValue="0"><Entry>1 19.5</Entry></SparseVector>
<SparseVector action="0" obsValue="0"></SparseVector>
</AlphaVector> </Policy>
"""


def test_read_a_hand_written_sarsop_file(tmp_path):
    path = tmp_path / "tiger.policy"
    path.write_text(TIGER_SARSOP, encoding="ISO-8859-1")
    p = read_sarsop(path, model=tiger_model())
    np.testing.assert_array_equal(p.vectors, [[-81.5975, 28.4025], [3.01448, -96.9855], [0.0, 19.5], [0.0, 0.0]])
    np.testing.assert_array_equal(p.actions, [0, 2, 1, 0])
    assert p.meta["model"] == "tiger.95.POMDP"
    assert p.action(np.array([0.02, 0.98])) == 0 and p.action(np.array([0.99, 0.01])) == 2
    assert load_any(path).vectors.tobytes() == p.vectors.tobytes()


def _sarsop(tmp_path: Path, body: str, alpha: str = 'vectorLength="2" numObsValue="1" numVectors="1"',
            policy: str = 'version="0.1" type="value" model="m"') -> Path:
    path = tmp_path / "bad.policy"
    path.write_text(f'<?xml version="1.0"?>\n<Policy {policy}>\n<AlphaVector {alpha}>\n{body}\n</AlphaVector></Policy>\n')
    return path


@pytest.mark.parametrize(
    "body, alpha, message",
    [
        ('<Vector obsValue="0">1 2</Vector>', None, r'<Vector> 1: missing attribute action="\.\.\." \(an integer\)'),
        ('<Vector action="x" obsValue="0">1 2</Vector>', None, r'<Vector> 1: action="x" is not an integer'),
        ('<Vector action="-1" obsValue="0">1 2</Vector>', None, r'<Vector> 1: action="-1" is negative'),
        ('<Vector action="0" obsValue="0">1 2 3</Vector>', None, r"<Vector> 1: 3 numbers, expected vectorLength=2"),
        ('<Vector action="0" obsValue="0">1 two</Vector>', None, r"<Vector> 1: 'two' is not a number"),
        ('<Vector action="0" obsValue="0">1 nan</Vector>', None, r"<Vector> 1: 'nan' is not a finite number"),
        ('<Vector action="0" obsValue="1">1 2</Vector>', None, r'<Vector> 1: obsValue="1", expected "0"'),
        ('<SparseVector action="0" obsValue="0"><Entry>2 1.0</Entry></SparseVector>', None,
         r"<SparseVector> 1 <Entry> 1: index 2 is outside 0\.\.1 \(vectorLength=2\)"),
        ('<SparseVector action="0" obsValue="0"><Entry>1</Entry></SparseVector>', None,
         r"<SparseVector> 1 <Entry> 1: '1', expected 'index value'"),
        ('<SparseVector action="0" obsValue="0"><Entry>a 1</Entry></SparseVector>', None,
         r"<SparseVector> 1 <Entry> 1: index 'a' is not an integer"),
        ('<SparseVector action="0" obsValue="0"><Entry>0 x</Entry></SparseVector>', None,
         r"<SparseVector> 1 <Entry> 1: 'x' is not a number"),
        ('<SparseVector action="0" obsValue="0"><Item>0 1</Item></SparseVector>', None,
         r"<SparseVector> 1 <Entry> 1: unexpected element <Item>, expected <Entry>index value</Entry>"),
        ('<Vector action="0" obsValue="0">1 2</Vector>', 'numObsValue="1" numVectors="1"',
         r'<AlphaVector>: missing attribute vectorLength="\.\.\."'),
        ('<Vector action="0" obsValue="0">1 2</Vector>', 'vectorLength="0"',
         r'<AlphaVector>: vectorLength="0", expected the number of states'),
        ('<Vector action="0" obsValue="0">1 2</Vector>', 'vectorLength="2" numObsValue="3" numVectors="1"',
         r'<AlphaVector>: numObsValue="3": a MOMDP policy'),
        ('<Vector action="0" obsValue="0">1 2</Vector>', 'vectorLength="2" numVectors="2"',
         r'<AlphaVector>: numVectors="2" but 1 vectors were found'),
        ("", None, r"<AlphaVector>: contains no <Vector> or <SparseVector>"),
        ('<Vector action="0" obsValue="0">1 2</Vectr>', None, r"bad\.policy: line 4: not well-formed XML"),
    ],
)
def test_sarsop_errors_name_the_file_the_element_and_the_expectation(tmp_path, body, alpha, message):
    path = _sarsop(tmp_path, body, alpha) if alpha else _sarsop(tmp_path, body)
    with pytest.raises(PolicyFileError, match=message):
        read_sarsop(path)


def test_sarsop_document_errors(tmp_path):
    path = _sarsop(tmp_path, '<Vector action="0" obsValue="0">1 2</Vector>', policy='type="action"')
    with pytest.raises(PolicyFileError, match=r'<Policy>: type="action", only type="value" is supported'):
        read_sarsop(path)
    path.write_text('<?xml version="1.0"?><Values><AlphaVector vectorLength="1"/></Values>')
    with pytest.raises(PolicyFileError, match=r"bad\.policy: <Values>: root element must be <Policy>"):
        read_sarsop(path)
    path.write_text('<?xml version="1.0"?><Policy type="value"></Policy>')
    with pytest.raises(PolicyFileError, match=r"<Policy>: no <AlphaVector vectorLength=\.\.\.> element"):
        read_sarsop(path)
    path.write_text('<Policy><Vector action="0">1</Vector></Policy>')
    with pytest.raises(PolicyFileError, match=r"<Policy>: no <AlphaVector"):
        read_sarsop(path)


def test_sarsop_with_a_model_checks_sizes(tmp_path):
    path = tmp_path / "p.policy"
    write_sarsop(AlphaPolicy([[1.0, 2.0, 3.0]], [0]), path, model_name="m")
    with pytest.raises(PolicyFileError, match=r"p\.policy: vectors: vectors have 3 entries, model 'tiger' has 2 states"):
        read_sarsop(path, model=tiger_model())
    write_sarsop(AlphaPolicy([[1.0, 2.0]], [3]), path, model_name="tiger")
    with pytest.raises(PolicyFileError, match=r"actions: action index 3, model 'tiger' has 3 actions"):
        load_any(path, model=tiger_model())


# -- either ---------------------------------------------------------------------------------
def test_load_any_dispatches_on_content(tmp_path):
    p = AlphaPolicy([[1.5, -2.0], [0.25, 4.0]], [1, 0], {"model": "tiger"})
    save(p, tmp_path / "ours.policy")  # misleading extension: content decides
    write_sarsop(p, tmp_path / "theirs.npz")
    for name in ("ours.policy", "theirs.npz"):
        q = load_any(tmp_path / name, model=tiger_model())
        np.testing.assert_array_equal(q.vectors, p.vectors)
        np.testing.assert_array_equal(q.actions, p.actions)
        assert q.meta["model"] == "tiger"
    (tmp_path / "junk.policy").write_text("alpha 1 2 3\n")
    with pytest.raises(PolicyFileError, match=r"junk\.policy: file: neither a layers policy archive"):
        load_any(tmp_path / "junk.policy")
