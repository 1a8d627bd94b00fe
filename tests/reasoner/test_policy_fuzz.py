"""Fuzzing the policy readers (tests/fuzzing.py): our ``.policy.npz`` (flat and hierarchical) and
SARSOP's ``.policy`` XML, truncated and corrupted, read by ``load_any`` and by the reasoner's
``load_checked``; each gives a policy or a :class:`PolicyFileError` / :class:`PolicyMismatch`
naming the file, never another exception or a hang."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given

from layers.pomdp.model import fingerprint
from layers.pomdp.policy import AlphaPolicy
from layers.pomdp.policy_file import PolicyFileError, load_any, save, write_sarsop
from layers.reasoner.policy_store import PolicyMismatch, load_checked
from tests.conftest import tiger_model
from tests.fuzzing import FUZZ, clear_error, corrupted_bytes, mutated

TIGER = tiger_model()
POLICY = AlphaPolicy(np.array([[-10.0, 5.0], [3.5, 3.5], [5.0, -10.0]]), np.array([1, 0, 2]),
                     {"fingerprint": fingerprint(TIGER)})
HIERARCHICAL = Path(__file__).resolve().parents[2] / "kb" / "waiter" / "policy-hpomdp.npz"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("policies")
    save(POLICY, d / "tiger.policy.npz", model=TIGER)
    write_sarsop(POLICY, d / "tiger.policy", model_name="tiger")
    return {"npz": (d / "tiger.policy.npz").read_bytes(), "xml": (d / "tiger.policy").read_text(),
            "hpomdp": HIERARCHICAL.read_bytes()}


def _read(path: Path) -> None:
    clear_error(lambda: load_any(path), (PolicyFileError, FileNotFoundError), str(path))
    clear_error(lambda: load_any(path, model=TIGER), PolicyFileError, str(path))
    clear_error(lambda: load_checked(path, TIGER, fingerprint(TIGER), require_fingerprint=True),
                PolicyMismatch, str(path))


def test_the_seeds_are_read(files, tmp_path):
    for name in ("npz", "xml"):
        path = tmp_path / f"p.{name}"
        (path.write_bytes if name == "npz" else path.write_text)(files[name])
        assert clear_error(lambda: load_any(path, model=TIGER), PolicyFileError, str(path)) is None


@FUZZ
@given(data=corrupted_bytes(b"") | corrupted_bytes(b"PK\x03\x04"))
def test_tiny_files_give_a_clear_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("p") / "tiny.policy.npz"
    path.write_bytes(data)
    _read(path)


@pytest.mark.parametrize("seed", ["npz", "hpomdp"])
def test_corrupted_archives_give_a_clear_error(files, seed, tmp_path_factory):
    @FUZZ
    @given(data=corrupted_bytes(files[seed]))
    def check(data):
        path = tmp_path_factory.mktemp("p") / "bad.policy.npz"
        path.write_bytes(data)
        _read(path)
    check()


def test_mutated_sarsop_xml_gives_a_clear_error(files, tmp_path_factory):
    tokens = ("<", ">", "</Vector>", "<Vector action=\"9\" obsValue=\"0\">", "vectorLength=\"3\"", "nan", "1e999",
              "-", "numVectors=\"-1\"", "&", "&amp;", "<!DOCTYPE x [<!ENTITY a \"aaaa\">]>", "\x00")

    @FUZZ
    @given(text=mutated(files["xml"], tokens))
    def check(text):
        path = tmp_path_factory.mktemp("p") / "bad.policy"
        path.write_text(text)
        _read(path)
    check()
