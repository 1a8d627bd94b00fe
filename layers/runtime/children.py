"""The OS processes ``layers launch`` starts: one :class:`Child` per process (its argv, log,
restarts), how a restarted recorder's file is named, and how children are stopped."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from layers.runtime.process import PARENT_ENV

log = logging.getLogger("layers.runtime.launch")

STOP_TIMEOUT_S = 5.0
"""Wall seconds a process has to stop after SIGTERM before SIGKILL: longer than a process's own
deadline (:data:`layers.runtime.process.EXIT_DEADLINE_S`), after which it logs where its threads
are and exits by itself."""


@dataclass
class Child:
    """One OS process started by launch."""

    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen | None = None
    restarts: int = 0
    exit_codes: list[int] = field(default_factory=list)
    first_out: str | None = None
    """A recorder's first ``--out`` (its restarts write beside it: :func:`next_recording`)."""

    def start(self) -> None:
        with open(self.log_path, "ab") as out:
            self.popen = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())},
            )
        log.info("started %s (pid %d): %s", self.name, self.popen.pid, " ".join(self.argv))

    def poll(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    @property
    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def signal_group(self, sig: int) -> None:
        if self.popen is None:
            return
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def tail(self, lines: int = 8) -> str:
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + line for line in text[-lines:])


def next_recording(child: Child) -> None:
    """Point a restarted recorder's ``--out`` at ``{stem}-restart{n}{suffix}``: the file of the
    recorder that died is kept as it was, to be recovered (``layers info``, ``read_recording``)."""
    argv = child.argv
    i = argv.index("--out") + 1
    first = Path(child.first_out or argv[i])
    child.first_out = str(first)
    argv[i] = str(first.with_name(f"{first.stem}-restart{child.restarts + 1}{first.suffix}"))


def stop_children(children: Sequence[Child], timeout_s: float = STOP_TIMEOUT_S) -> None:
    """SIGTERM each child's process group, wait up to ``timeout_s``, then SIGKILL the rest."""
    for child in children:
        if child.running:
            child.signal_group(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for child in children:
        if child.popen is None:
            continue
        try:
            child.popen.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.1f s of SIGTERM; killing it", child.name, timeout_s)
        child.signal_group(signal.SIGKILL)  # also whatever it started in its group
        child.popen.wait()
