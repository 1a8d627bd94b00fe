"""Our errors cross a process pool intact (``layers experiment --jobs`` runs in worker processes):
an error raised in a worker reaches the parent as the same type with the same message, not as
``BrokenProcessPool`` (which is what a KbError raised in a worker gave before)."""

import pickle
from pathlib import Path

import pytest

from layers.faults.plan import PlanError
from layers.kb.errors import KbError
from layers.pomdp.cassandra import CassandraError
from layers.pomdp.hierarchy import HierarchyError
from layers.pomdp.model import ImpossibleObservation
from layers.pomdp.policy_file import PolicyFileError
from layers.reasoner.policy_store import PolicyMismatch
from layers.sequencer.condition import ConditionError
from layers.sequencer.loader import ProgramError
from layers.transport.recording import RecordingError


@pytest.mark.parametrize("error", [
    KbError("kb/waiter/holding.toml", ("holding", "grasp"), "unknown key 'grasp'", line=18),
    KbError(None, None, "no scenario"),
    ProgramError(Path("kb/waiter/programs.toml"), ("programs", "pick"), "unknown skill"),
    PlanError("plan.toml", ("faults", 0, "kind"), "unknown kind 'dorp'"),
    CassandraError("tiger.POMDP", 3, "expected a number"),
    PolicyFileError("p.npz", "vectors", "shape (2, 3) for 4 states"),
    RecordingError(Path("run.mcap"), "truncated"),
    HierarchyError(("tasks", "serve"), "unknown child 'fech'"),
    ImpossibleObservation("listen", "hear-left"),
    ConditionError("holding == cup and", "expected a name", 17),
    PolicyMismatch("policy.npz", "fingerprint differs"),
], ids=lambda e: type(e).__name__)
def test_an_error_survives_pickling_with_its_type_and_message(error):
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error) and str(back) == str(error)
