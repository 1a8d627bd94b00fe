"""Every message that crosses the bus, defined once (DESIGN.md, "Messages").

Each message is a frozen :class:`msgspec.Struct` (``stamp_ns`` first; pass fields by name),
with units in field names and time as integer nanoseconds of simulated time (``stamp_ns``, as
in MCAP). Semantic constraints that JSON types cannot express are checked in
``__post_init__``, which msgspec runs both when a message is built in Python and when it is
decoded from bytes. (msgspec checks field *types* and enums only when decoding; a message
built in Python with a wrong type is refused by :func:`codec.encode`.) The checks:

- every float is finite (JSON has no NaN; msgspec rejects ``NaN`` and ``1e999`` itself, and a
  NaN built in Python is caught here);
- ``stamp_ns`` (and every ``*_ns``) is a non-negative integer;
- a distribution (labels + probabilities) has as many labels as probabilities, unique labels,
  probabilities ``>= 0`` that sum to 1 within :data:`PROB_TOLERANCE`;
- a covariance is a symmetric positive semi-definite 3x3 matrix.

A violation raises :class:`MessageError` naming the message type, the field and the problem.
"""

from __future__ import annotations

import math
from typing import Literal, Sequence

import msgspec
import numpy as np

PROB_TOLERANCE = 1e-6
"""|sum(p) - 1| allowed for a probability distribution."""

SYMMETRY_TOLERANCE = 1e-9
"""Relative tolerance (times max(1, max |C_ij|)) for covariance symmetry and PSD."""

SILENCE = "silence"
"""The utterance every speech n-best list must contain (the human said nothing)."""

Param = str | float | int | bool
"""A skill or fault parameter value."""

Row3 = tuple[float, float, float]


class MessageError(ValueError):
    """A message violates a semantic constraint; names the type, the field and the problem.

    ``problem`` is a short fixed phrase (suitable as a diagnostics counter key); ``detail``
    carries the offending values.
    """

    def __init__(self, kind: str, field: str, problem: str, detail: str = "") -> None:
        self.kind = kind
        self.field = field
        self.problem = problem
        self.detail = detail
        super().__init__(f"{kind}.{field}: {problem}" + (f" ({detail})" if detail else ""))


class Message(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Base of every message: the simulated time it refers to, in nanoseconds."""

    stamp_ns: int

    def __post_init__(self) -> None:
        self._check_ns("stamp_ns", self.stamp_ns)
        self.check()

    def check(self) -> None:
        """Semantic checks of the subclass (raise :class:`MessageError`)."""

    # -- helpers shared by the subclasses ------------------------------------------------

    def _fail(self, field: str, problem: str, detail: str = "") -> None:
        raise MessageError(type(self).__name__, field, problem, detail)

    def _check_ns(self, field: str, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int):
            self._fail(field, "must be an integer number of nanoseconds", f"got {value!r}")
        if value < 0:
            self._fail(field, "must be >= 0", f"got {value}")

    def _check_finite(self, field: str, *values: float) -> None:
        for v in values:
            if not math.isfinite(v):
                self._fail(field, "must be finite", f"got {v!r}")

    def _check_name(self, field: str, value: str) -> None:
        if not value:
            self._fail(field, "must not be empty")

    def _check_distribution(
        self, labels_field: str, labels: Sequence[str], probs_field: str, probs: Sequence[float]
    ) -> None:
        """labels[i] has probability probs[i]; p_i >= 0, sum_i p_i = 1, labels unique."""
        if len(labels) != len(probs):
            self._fail(
                probs_field,
                f"must have one probability per entry of {labels_field}",
                f"{len(probs)} probabilities for {len(labels)} labels",
            )
        if not labels:
            self._fail(labels_field, "must not be empty")
        seen: set[str] = set()
        for name in labels:
            if not name:
                self._fail(labels_field, "must not contain an empty name")
            if name in seen:
                self._fail(labels_field, "must not repeat a name", f"'{name}' appears twice")
            seen.add(name)
        self._check_probs(probs_field, probs, labels)

    def _check_probs(self, field: str, probs: Sequence[float], labels: Sequence[str]) -> None:
        for name, p in zip(labels, probs):
            if not math.isfinite(p):
                self._fail(field, "must be finite", f"'{name}': {p!r}")
            if p < 0.0:
                self._fail(field, "must be non-negative", f"'{name}': {p!r}")
        total = math.fsum(probs)
        if abs(total - 1.0) > PROB_TOLERANCE:
            self._fail(field, "must sum to 1", f"sum is {total!r}")


def validate(msg: Message) -> Message:
    """Re-run every check of ``msg`` (its mutable dict fields may have changed); return it."""
    msg.__post_init__()
    return msg


# -- time ------------------------------------------------------------------------------------


class Clock(Message, frozen=True):
    """Simulated time, published by the simulator on ``{ns}/clock``; ``stamp_ns`` is now."""

    rate: float = 1.0
    """Simulated seconds per wall second the simulator aims at (0 means as fast as possible)."""

    def check(self) -> None:
        self._check_finite("rate", self.rate)
        if self.rate < 0.0:
            self._fail("rate", "must be >= 0", f"got {self.rate!r}")


# -- control layer: measurements --------------------------------------------------------------


class Localization(Message, frozen=True):
    """A trivariate Gaussian over the robot pose (x_m, y_m, yaw_rad) in the map frame.

    ``covariance[i][j]`` is Cov(v_i, v_j) with v = (x_m, y_m, yaw_rad): entries in m^2, m·rad,
    rad^2. It must be symmetric positive semi-definite.
    """

    x_m: float
    y_m: float
    yaw_rad: float
    covariance: tuple[Row3, Row3, Row3]
    frame: str = "map"

    def check(self) -> None:
        self._check_finite("x_m", self.x_m)
        self._check_finite("y_m", self.y_m)
        self._check_finite("yaw_rad", self.yaw_rad)
        if not _clearly_psd(self.covariance):
            self._check_covariance()

    def _check_covariance(self) -> None:
        """The full test, with numpy (and the error naming what is wrong)."""
        c = np.asarray(self.covariance, dtype=float)
        if c.shape != (3, 3):
            self._fail("covariance", "must be 3x3", f"shape {c.shape}")
        if not np.all(np.isfinite(c)):
            self._fail("covariance", "must be finite", f"got {self.covariance!r}")
        tol = SYMMETRY_TOLERANCE * max(1.0, float(np.abs(c).max()))
        asym = float(np.abs(c - c.T).max())
        if asym > tol:
            self._fail("covariance", "must be symmetric", f"max |C - C^T| = {asym:.3g}")
        low = float(np.linalg.eigvalsh(c).min())
        if low < -tol:
            self._fail("covariance", "must be positive semi-definite", f"smallest eigenvalue {low:.3g}")


def _clearly_psd(rows: object) -> bool:
    """True if ``rows`` is a 3x3 tuple of floats that :meth:`Localization._check_covariance` accepts.

    A fast path in pure Python (a numpy eigendecomposition costs ~25 us per message): finite,
    symmetric within ``tol = SYMMETRY_TOLERANCE * max(1, max |C_ij|)``, and C + (tol/2) I has a
    Cholesky factorisation with positive pivots, which proves lambda_min(C) > -tol/2; the
    rounding of either test (~1e-16 ||C||) is far below the tol/2 margin, so whatever this
    accepts the eigenvalue test accepts too. False means "not shown here": the full test decides.
    """
    if type(rows) is not tuple or len(rows) != 3:
        return False
    r0, r1, r2 = rows
    if not (type(r0) is tuple and type(r1) is tuple and type(r2) is tuple
            and len(r0) == 3 and len(r1) == 3 and len(r2) == 3):
        return False
    a, b, c = r0
    d, e, f = r1
    g, h, i = r2
    values = (a, b, c, d, e, f, g, h, i)
    for v in values:
        if type(v) is not float or not math.isfinite(v):
            return False
    tol = SYMMETRY_TOLERANCE * max(1.0, max(abs(v) for v in values))
    if abs(b - d) > tol or abs(c - g) > tol or abs(f - h) > tol:
        return False
    # LDL^T of the lower triangle (d, g, h: what eigvalsh reads) plus tol/2 on the diagonal
    shift = 0.5 * tol
    p0 = a + shift
    if not p0 > 0.0:
        return False
    l10, l20 = d / p0, g / p0
    p1 = e + shift - l10 * d
    if not p1 > 0.0:
        return False
    l21 = (h - g * l10) / p1
    p2 = i + shift - l20 * g - l21 * l21 * p1
    return p2 > 0.0


class Speech(Message, frozen=True):
    """An n-best list of the speech recogniser: ``utterances[i]`` with ``probs[i]``.

    It is a full distribution over what the human said, including :data:`SILENCE`. ``heard``
    says whether the recogniser detected an utterance in this period (voice activity); a report
    with ``heard=False`` keeps the stream alive between utterances.
    """

    utterances: tuple[str, ...]
    probs: tuple[float, ...]
    heard: bool = True

    def check(self) -> None:
        self._check_distribution("utterances", self.utterances, "probs", self.probs)
        if SILENCE not in self.utterances:
            self._fail("utterances", f"must include '{SILENCE}'", f"got {list(self.utterances)}")


class Activity(Message, frozen=True):
    """A distribution over human activities: ``activities[i]`` with ``probs[i]``.

    ``seen`` says whether the camera looked at the person in this period; a report with
    ``seen=False`` (the recogniser's prior: no evidence) keeps the stream alive, one per tick."""

    activities: tuple[str, ...]
    probs: tuple[float, ...]
    seen: bool = True

    def check(self) -> None:
        self._check_distribution("activities", self.activities, "probs", self.probs)


class ForceTorque(Message, frozen=True):
    """A wrench at the wrist: force (x, y, z) in newtons, torque (x, y, z) in newton metres.

    ``frame`` names the axes: ``wrist`` (the sensor's own) or ``wrist_gravity`` (the map's
    axes, z up, at the wrist: a held load of mass m reads f_z = -m g)."""

    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]
    frame: str = "wrist"

    def check(self) -> None:
        self._check_finite("force_n", *self.force_n)
        self._check_finite("torque_nm", *self.torque_nm)


# -- control layer: skills ---------------------------------------------------------------------

SkillState = Literal["accepted", "running", "succeeded", "failed", "aborted"]
TERMINAL_SKILL_STATES: frozenset[str] = frozenset({"succeeded", "failed", "aborted"})


def _check_params(msg: Message, field: str, params: dict[str, Param]) -> None:
    for name, value in params.items():
        if not name:
            msg._fail(field, "must not have an empty parameter name")
        if isinstance(value, float) and not math.isfinite(value):
            msg._fail(field, "must be finite", f"'{name}': {value!r}")


class SkillGoal(Message, frozen=True):
    """A goal for skill ``skill`` on ``{ns}/control/skill/{skill}/goal``.

    ``timeout_ns`` is a budget in simulated time after which the skill server aborts the goal
    (0: none).
    """

    goal_id: str
    skill: str
    params: dict[str, Param] = {}
    timeout_ns: int = 0
    cancel: bool = False
    """True: cancel goal ``goal_id`` of ``skill`` if it is still running (it ends ``aborted``);
    ``params`` may carry a ``reason`` (str) for the status, other parameters are ignored."""

    def check(self) -> None:
        self._check_name("goal_id", self.goal_id)
        self._check_name("skill", self.skill)
        self._check_ns("timeout_ns", self.timeout_ns)
        _check_params(self, "params", self.params)


class SkillStatus(Message, frozen=True):
    """The state of goal ``goal_id`` of skill ``skill``; ``reason`` explains failures."""

    goal_id: str
    skill: str
    state: SkillState
    reason: str = ""

    def check(self) -> None:
        self._check_name("goal_id", self.goal_id)
        self._check_name("skill", self.skill)


# -- middle layer: filter ----------------------------------------------------------------------


class Features(Message, frozen=True):
    """Each feature's filtered distribution: ``features[feature][category] = P(category)``.

    ``stale`` names the features whose sensor has been silent longer than the filter's bound
    (they keep predicting, so their uncertainty grows)."""

    features: dict[str, dict[str, float]]
    stale: tuple[str, ...] = ()

    def check(self) -> None:
        if not self.features:
            self._fail("features", "must not be empty")
        for name in self.stale:
            if name not in self.features:
                self._fail("stale", f"names '{name}', which is not one of the features")
        for feature, dist in self.features.items():
            field = f"features['{feature}']"
            if not feature:
                self._fail("features", "must not contain an empty feature name")
            if not dist:
                self._fail(field, "must not be empty")
            self._check_probs(field, tuple(dist.values()), tuple(dist))


class Belief(Message, frozen=True):
    """The fused POMDP belief: ``probs[i] = P(states[i])``."""

    states: tuple[str, ...]
    probs: tuple[float, ...]

    def check(self) -> None:
        self._check_distribution("states", self.states, "probs", self.probs)


# -- top layer: reasoner -----------------------------------------------------------------------


class DecideRequest(Message, frozen=True):
    """A query to ``{ns}/reasoner/decide``: decide on ``belief`` (``stamp_ns``: time of asking)."""

    belief: Belief


class Decision(Message, frozen=True):
    """The action chosen for the belief stamped ``belief_stamp_ns``, with its value.

    ``path`` lists the abstract actions traversed top-down by a hierarchical policy, ending
    before ``action`` (empty for flat policies).
    """

    action: str
    value: float
    belief_stamp_ns: int
    path: tuple[str, ...] = ()

    def check(self) -> None:
        self._check_name("action", self.action)
        self._check_finite("value", self.value)
        self._check_ns("belief_stamp_ns", self.belief_stamp_ns)


# -- middle layer: sequencer ---------------------------------------------------------------------

SequencerState = Literal["idle", "running", "succeeded", "failed", "aborted"]
Outcome = Literal["succeeded", "failed", "aborted"]


class SequencerStatus(Message, frozen=True):
    """The Flexible Program being run, the path of its current node and its state."""

    program: str
    node_path: tuple[str, ...]
    state: SequencerState
    action: str = ""

    def check(self) -> None:
        if self.state != "idle":
            self._check_name("program", self.program)


class Executed(Message, frozen=True):
    """An action whose program ran from ``start_ns`` to ``end_ns`` with ``outcome``."""

    action: str
    start_ns: int
    end_ns: int
    outcome: Outcome

    def check(self) -> None:
        self._check_name("action", self.action)
        self._check_ns("start_ns", self.start_ns)
        self._check_ns("end_ns", self.end_ns)
        if self.end_ns < self.start_ns:
            self._fail("end_ns", "must be >= start_ns", f"{self.end_ns} < {self.start_ns}")


# -- simulator ground truth (for recognisers and scoring, never the filter) ------------------------


class TruthIntent(Message, frozen=True):
    """What human ``human`` actually wants (``{ns}/sim/truth/intent``), published when it changes.

    ``intent`` is ``absent`` while nobody is there; ``person`` numbers the people in order of
    arrival (1, 2, ...; the one who just left, with ``absent``), and ``reason`` says why the
    person left (``served``, ``wandered off``, ``mid-dialogue``, ``impatient``) when ``intent``
    becomes ``absent``. ``x_m``, ``y_m``: where the person stands (map frame).
    """

    human: str
    intent: str
    person: int = 0
    reason: str = ""
    x_m: float = 0.0
    y_m: float = 0.0


class TruthUtterance(Message, frozen=True):
    """What human ``human`` actually said; :data:`SILENCE` when nothing.

    The conditions it was said in, for the speech recogniser: ``distance_m`` from the robot
    and the background ``noise`` level in [0, 1].
    """

    human: str
    utterance: str
    distance_m: float = 0.0
    noise: float = 0.0

    def check(self) -> None:
        self._check_name("utterance", self.utterance)
        _check_conditions(self, distance_m=self.distance_m, noise=self.noise)


class TruthGesture(Message, frozen=True):
    """The gesture or activity human ``human`` actually performs.

    ``seen``: the robot's camera looked at the person at this instant (the activity recogniser
    reports it); the conditions: ``distance_m`` from the robot, ``occlusion`` level in [0, 1].
    """

    human: str
    gesture: str
    distance_m: float = 0.0
    occlusion: float = 0.0
    seen: bool = False

    def check(self) -> None:
        self._check_name("gesture", self.gesture)
        _check_conditions(self, distance_m=self.distance_m, occlusion=self.occlusion)


def _check_conditions(msg: Message, distance_m: float, **levels: float) -> None:
    """A distance (finite, >= 0) and levels in [0, 1] of a truth event's conditions."""
    msg._check_finite("distance_m", distance_m)
    if distance_m < 0.0:
        msg._fail("distance_m", "must be >= 0", f"got {distance_m!r}")
    for name, value in levels.items():
        msg._check_finite(name, value)
        if not 0.0 <= value <= 1.0:
            msg._fail(name, "must be in [0, 1]", f"got {value!r}")


class TruthRobotPose(Message, frozen=True):
    """The robot's true planar pose in the map frame."""

    x_m: float
    y_m: float
    yaw_rad: float

    def check(self) -> None:
        self._check_finite("x_m", self.x_m)
        self._check_finite("y_m", self.y_m)
        self._check_finite("yaw_rad", self.yaw_rad)


class TruthCup(Message, frozen=True):
    """The true position of cup ``cup``, who holds it, and the furniture it stands on (``on``:
    ``counter``, ``table_a`` ... or ``floor``; empty while it is held or moving)."""

    cup: str
    x_m: float
    y_m: float
    z_m: float
    held_by: Literal["nobody", "robot", "human"] = "nobody"
    on: str = ""

    def check(self) -> None:
        self._check_finite("x_m", self.x_m)
        self._check_finite("y_m", self.y_m)
        self._check_finite("z_m", self.z_m)


# -- tools -----------------------------------------------------------------------------------------


class FaultEvent(Message, frozen=True):
    """A fault injected on ``target`` (a key or a process), e.g. kind 'drop', 'delay', 'garbage'.

    ``active`` is False when the fault is lifted.
    """

    kind: str
    target: str
    params: dict[str, Param] = {}
    active: bool = True

    def check(self) -> None:
        self._check_name("kind", self.kind)
        self._check_name("target", self.target)
        _check_params(self, "params", self.params)


class Diagnostics(Message, frozen=True):
    """Counters of one process since it started (``{ns}/diagnostics/{process}``).

    ``received`` and ``published`` count messages per relative key; ``rejected`` counts
    rejected payloads per reason (``"{key}: {Type}.{field}: {problem}"``). Latency is the wall
    time from publish to delivery, measured where both ends carry a send time.
    """

    process: str
    received: dict[str, int] = {}
    published: dict[str, int] = {}
    rejected: dict[str, int] = {}
    last_rejection: str = ""
    latency_samples: int = 0
    latency_mean_ns: float = 0.0
    latency_max_ns: int = 0

    def check(self) -> None:
        self._check_name("process", self.process)
        for field, counts in (("received", self.received), ("published", self.published),
                              ("rejected", self.rejected)):
            for key, n in counts.items():
                if n < 0:
                    self._fail(field, "counts must be >= 0", f"'{key}': {n}")
        if self.latency_samples < 0:
            self._fail("latency_samples", "must be >= 0", f"got {self.latency_samples}")
        self._check_finite("latency_mean_ns", self.latency_mean_ns)
        if self.latency_mean_ns < 0:
            self._fail("latency_mean_ns", "must be >= 0", f"got {self.latency_mean_ns!r}")
        if self.latency_max_ns < 0:
            self._fail("latency_max_ns", "must be >= 0", f"got {self.latency_max_ns}")


ControlCommand = Literal["status", "pause", "resume", "split", "step"]


class Control(Message, frozen=True):
    """A command to a tool's control queryable (``{ns}/recorder/control``, ``{ns}/replay/control``).

    ``status`` changes nothing; ``pause``/``resume`` stop and restart recording or playing;
    ``split`` starts a new recording file; ``step`` plays the next ``count`` messages of a
    paused replay.
    """

    command: ControlCommand
    count: int = 1

    def check(self) -> None:
        if self.count < 1:
            self._fail("count", "must be >= 1", f"got {self.count}")


class ControlState(Message, frozen=True):
    """The reply of a control queryable: the tool's state after the command, and its counters."""

    process: str
    state: str
    detail: dict[str, Param] = {}

    def check(self) -> None:
        self._check_name("process", self.process)
        self._check_name("state", self.state)
        _check_params(self, "detail", self.detail)


ALL_TYPES: tuple[type[Message], ...] = (
    Clock, Localization, Speech, Activity, ForceTorque, SkillGoal, SkillStatus, Features,
    Belief, DecideRequest, Decision, SequencerStatus, Executed, TruthIntent, TruthUtterance,
    TruthGesture, TruthRobotPose, TruthCup, FaultEvent, Diagnostics, Control, ControlState,
)
"""Every message type, for registries, schemas and tests."""
