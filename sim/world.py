"""The PyBullet cafeteria: a Husky with a Panda arm, a counter with cups, tables A and B, a person.

``World(layout, config, seed)`` builds the scene headless (``pybullet.DIRECT``; ``gui=True`` for a
window) and is deterministic for a seed: :meth:`World.reset` rebuilds it from scratch. Physics
runs at ``config.physics_hz`` (default 120 Hz with 10 solver iterations; at 60 or 80 Hz the arm
no longer reaches its poses with the gains used here); :meth:`World.tick` advances one control
tick (20 Hz of simulated time) and returns the tick's :class:`Measurements`. The Husky is
pybullet_data's with its rigid parts merged exactly into one link (:mod:`sim.robot`), on an
infinite ground plane, and the arm's upper links have no contacts: the same bodies, a cheaper step.

- the EKF pose estimate (:mod:`sim.localization`) from noisy odometry of the true base motion
  and range-bearing fixes of the layout's landmarks;
- the wrist wrench (:mod:`sim.forcetorque`) of the cup held by the gripper;
- the person's events (:mod:`sim.people`), with the recognisers' n-best lists
  (:mod:`sim.recognizer`) for each utterance and, for the gesture, every ``activity_period_s``
  while the camera looks at the person (during MonitorHumanActivity, or always with
  ``camera_always_on``) and every ``glance_period_s`` otherwise (the person tracker of a
  service robot keeps an eye on the person's place while the robot waits, drives or talks);
  their conditions are the true robot-person distance and the ambient levels (:mod:`sim.ambient`);
  with ``config.recognizers=False`` the lists are left to the recogniser processes
  (:mod:`sim.recognizer_node`) and ``gesture_seen`` says when the camera looked;
- the ground truth (never for the filter).

Actuators for the skills (:mod:`sim.skills`): :meth:`World.drive` (wheel speeds from (v, w);
stopped, the base keeps station: it holds the pose it stopped at by its own estimate, as a
robot's base controller does, since zero-speed wheel motors let it creep 0.1-0.2 m a minute),
:meth:`World.arm_to` (IK to a hand pose), :meth:`World.grip` (finger width and force),
:meth:`World.attach` / :meth:`World.detach` and :meth:`World.say`. The grasp is physical up to
the contact check; then the cup is fixed to the hand (see :mod:`sim.skills`). A person served
(:meth:`World.served`) takes the cup when they leave, and a clean one appears on a free slot of
the counter, so the cafeteria does not run out of cups.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from dataclasses import dataclass, field

import numpy as np

from layers.clock import TICK_HZ
from sim.ambient import Ambient, OrnsteinUhlenbeck
from sim.forcetorque import wrench
from sim.layout import Layout, default_layout
from sim.localization import Ekf, LandmarkSensor, OdometryNoise, increment, wrap_float
from sim.people import Event, HumanBehaviour, People
from sim.recognizer import (Accuracy, CalibratedRecognizer, activity_accuracy, activity_features,
                            activity_recognizer, speech_accuracy, speech_features, speech_recognizer)
from sim.robot import husky_urdf
from sim.streams import rng_for

log = logging.getLogger(__name__)


@contextlib.contextmanager
def quiet():
    """Silence what PyBullet's C code prints to fds 1 and 2 (build time, URDF warnings)."""
    saved = os.dup(1), os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


with quiet():
    import pybullet as pb
    import pybullet_data

WHEEL_NAMES = ("front_left_wheel", "front_right_wheel", "rear_left_wheel", "rear_right_wheel")
WHEEL_RADIUS_M = 0.165
SKID_TRACK_M = 0.555 * 1.6     # effective track of a skid-steered base (slip widens it)
ARM_JOINTS = tuple(range(7))
FINGERS = (9, 10)
HAND = 11                      # panda_grasptarget: between the finger tips
ARM_HOME = (0.0, -1.0, 0.0, -2.6, 0.0, 1.7, 0.785)
PANDA_MOUNT = (0.25, 0.0, 0.40)  # on the Husky's top plate, relative to base_footprint
CUP_RADIUS_M = 0.025
CUP_HEIGHT_M = 0.10
PERSON_RADIUS_M = 0.25
HAND_SPEED_MPS = 0.2


@dataclass(frozen=True)
class WorldConfig:
    gui: bool = False
    physics_hz: int = 120
    tick_hz: int = TICK_HZ
    solver_iterations: int = 10
    cup_mass_kg: float = 0.25
    floor_friction: tuple[float, float] = (0.7, 1.0)   # drawn per reset
    activity_period_s: float = 0.5    # the camera looks this often while MonitorHumanActivity runs ...
    glance_period_s: float | None = 1.0   # ... and this often otherwise (None: only while monitoring)
    camera_always_on: bool = False    # look every activity_period_s, monitoring or not
    clear_after_s: float | None = 60.0    # staff take a cup left on a table after this (the world's)
    odometry: OdometryNoise = OdometryNoise()
    landmarks: LandmarkSensor = LandmarkSensor()
    behaviour: HumanBehaviour = HumanBehaviour()
    noise: OrnsteinUhlenbeck = Ambient().noise_process          # the world's (sim/worlds.py)
    occlusion: OrnsteinUhlenbeck = Ambient().occlusion_process
    speech_accuracy: Accuracy = speech_accuracy()
    activity_accuracy: Accuracy = activity_accuracy()
    initial_sigma: tuple[float, float, float] = (0.05, 0.05, 0.03)
    recognizers: bool = True          # False: speech/activity are recognised elsewhere (sim/recognizer_node.py)


@dataclass(frozen=True)
class Truth:
    """What really is, for the recognisers and for scoring."""

    pose: tuple[float, float, float]
    person_present: bool
    intent: str
    utterance: str
    gesture: str
    holding: int                       # index of the held cup, or -1
    cups: tuple[tuple[float, float, float], ...]
    noise: float
    occlusion: float
    person_distance_m: float


@dataclass(frozen=True)
class Measurements:
    """One control tick: stamp, pose estimate, wrench, person events and recognitions, truth."""

    stamp_ns: int
    pose_mean: np.ndarray
    pose_cov: np.ndarray
    wrench: np.ndarray
    events: tuple[Event, ...]
    speech: tuple[dict[str, float], ...]
    activity: tuple[dict[str, float], ...]
    truth: Truth
    landmarks_seen: int = 0
    gesture_seen: bool = False        # the camera looked at the person this tick


@dataclass
class _State:
    tick: int = 0
    drive: tuple[float, float] = (0.0, 0.0)
    held: int = -1
    attach_cid: int = -1
    last_activity_s: float = 0.0
    prev_pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    served: list[int] = field(default_factory=list)   # cups delivered to the person now there
    left: dict[int, float] = field(default_factory=dict)   # cup -> since when it stands away from the counter
    hold: np.ndarray | None = None     # the estimated pose the stopped base keeps (None: driving)


class World:
    """The simulated robot and its surroundings; one PyBullet client per world."""

    def __init__(self, layout: Layout | None = None, config: WorldConfig | None = None,
                 seed: int = 0) -> None:
        self.layout = layout or default_layout()
        self.config = config or WorldConfig()
        if self.config.physics_hz % self.config.tick_hz:
            raise ValueError(f"world: physics_hz {self.config.physics_hz} must be a multiple of "
                             f"tick_hz {self.config.tick_hz}")
        self.substeps = self.config.physics_hz // self.config.tick_hz
        self.dt = 1.0 / self.config.tick_hz
        self.speech: CalibratedRecognizer = speech_recognizer(accuracy=self.config.speech_accuracy)
        self.activity: CalibratedRecognizer = activity_recognizer(accuracy=self.config.activity_accuracy)
        with quiet():
            self.client = pb.connect(pb.GUI if self.config.gui else pb.DIRECT)
        self.reset(seed)

    # ---- life cycle ------------------------------------------------------------------------
    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(physicsClientId=self.client)
            self.client = -1

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def reset(self, seed: int | None = None) -> Measurements:
        """Rebuild the scene; the same seed gives the same run (each source of randomness on its
        own stream, :mod:`sim.streams`: the people and the ambient do not depend on the robot)."""
        if seed is not None:
            self.seed = seed
        self.rng = rng_for(self.seed, "sensors")
        self.ambient_rng = rng_for(self.seed, "ambient")
        c = self.client
        with quiet():
            pb.resetSimulation(physicsClientId=c)
            pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.config.physics_hz,
                                         numSolverIterations=self.config.solver_iterations,
                                         deterministicOverlappingPairs=1, enableConeFriction=0,
                                         physicsClientId=c)
            pb.setGravity(0, 0, -9.81, physicsClientId=c)
            pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
            self._build()
        self.state = _State()
        self.camera_on = self.config.camera_always_on
        self.people = People(self.config.behaviour, self.seed)
        c = self.config
        self.ambient = Ambient(c.noise.mu, c.occlusion.mu, c.noise, c.occlusion)
        sig = np.array(self.config.initial_sigma)
        true = self.true_pose()
        self.ekf = Ekf(true + self.rng.normal(0.0, sig), np.diag(sig ** 2), self.config.odometry,
                       self.config.landmarks)
        self.state.prev_pose = true
        return self._measure((), (), (), 0)

    def _build(self) -> None:
        c, L = self.client, self.layout
        # an infinite plane rather than plane.urdf's 200 m box: wheel-ground contacts are found
        # by the convex-plane algorithm instead of GJK/EPA (a step ~12 % cheaper)
        self.plane = pb.createMultiBody(0, pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c),
                                        pb.createVisualShape(pb.GEOM_MESH, fileName="plane100.obj",
                                                             physicsClientId=c), physicsClientId=c)
        mu = float(self.rng.uniform(*self.config.floor_friction))
        pb.changeDynamics(self.plane, -1, lateralFriction=mu, physicsClientId=c)
        w, h = L.room_m
        for cx, cy, sx, sy in ((w / 2, -0.05, w, 0.1), (w / 2, h + 0.05, w, 0.1),
                               (-0.05, h / 2, 0.1, h), (w + 0.05, h / 2, 0.1, h)):
            self._box(cx, cy, sx, sy, 1.0, (0.8, 0.8, 0.8, 1))
        self.furniture = {n: self._box(f.x_m, f.y_m, f.size_x_m, f.size_y_m, f.height_m, (0.6, 0.4, 0.2, 1))
                          for n, f in L.furniture.items()}
        for f in L.obstacles:
            self._box(f.x_m, f.y_m, f.size_x_m, f.size_y_m, f.height_m, (0.3, 0.3, 0.3, 1))
        self.cups = []
        col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=CUP_RADIUS_M, height=CUP_HEIGHT_M, physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=CUP_RADIUS_M, length=CUP_HEIGHT_M,
                                   rgbaColor=(0.9, 0.9, 1.0, 1), physicsClientId=c)
        for x, y in L.cups:
            top = L.furniture[L.furniture_at(x, y)].height_m
            b = pb.createMultiBody(self.config.cup_mass_kg, col, vis, (x, y, top + CUP_HEIGHT_M / 2 + 0.001),
                                   physicsClientId=c)
            pb.changeDynamics(b, -1, lateralFriction=0.5, activationState=pb.ACTIVATION_STATE_ENABLE_SLEEPING,
                              physicsClientId=c)
            self.cups.append(b)
        node = L.node(L.start)
        orn = pb.getQuaternionFromEuler((0, 0, node.yaw_rad))
        # the Husky with its fixed links merged exactly (sim/robot.py): the same rigid body, a
        # step ~10 % cheaper (URDF_MERGE_FIXED_LINKS misplaces the merged centre of mass); wheels
        # as true cylinders rather than PyBullet's default convex hulls of them
        self.husky = pb.loadURDF(str(husky_urdf(pb, pybullet_data.getDataPath())), (node.x_m, node.y_m, 0.0), orn,
                                 flags=pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_USE_IMPLICIT_CYLINDER,
                                 physicsClientId=c)
        names = {pb.getJointInfo(self.husky, j, physicsClientId=c)[1].decode(): j
                 for j in range(pb.getNumJoints(self.husky, physicsClientId=c))}
        self.wheels = tuple(names[n] for n in WHEEL_NAMES)
        # PyBullet reports (and constrains) a base by its centre of mass: keep the URDF frame apart
        info = pb.getDynamicsInfo(self.husky, -1, physicsClientId=c)
        self._com_to_frame = pb.invertTransform(info[3], info[4])
        mount_in_com = pb.multiplyTransforms(*self._com_to_frame, PANDA_MOUNT, (0, 0, 0, 1))[0]
        mount, _ = pb.multiplyTransforms((node.x_m, node.y_m, 0.0), orn, PANDA_MOUNT, (0, 0, 0, 1))
        self.panda = pb.loadURDF("franka_panda/panda.urdf", mount, orn, useFixedBase=False, physicsClientId=c)
        cid = pb.createConstraint(self.husky, -1, self.panda, -1, pb.JOINT_FIXED, (0, 0, 0), mount_in_com,
                                  (0, 0, 0), physicsClientId=c)
        pb.changeConstraint(cid, maxForce=1e5, physicsClientId=c)
        for j in range(-1, pb.getNumJoints(self.panda, physicsClientId=c)):
            for k in range(-1, pb.getNumJoints(self.husky, physicsClientId=c)):
                pb.setCollisionFilterPair(self.husky, self.panda, k, j, 0, physicsClientId=c)
        # the arm's base and upper links (panda_link0-3) stay behind the Husky's front above its
        # plate, where nothing but the Husky is (filtered above): no contacts to look for
        for j in range(-1, ARM_JOINTS[3]):
            pb.setCollisionFilterGroupMask(self.panda, j, 0, 0, physicsClientId=c)
        for j, q in zip(ARM_JOINTS, ARM_HOME):
            pb.resetJointState(self.panda, j, q, physicsClientId=c)
        for f in FINGERS:
            pb.resetJointState(self.panda, f, 0.04, physicsClientId=c)
            pb.changeDynamics(self.panda, f, lateralFriction=1.5, physicsClientId=c)
        self.arm_target = np.array(ARM_HOME)
        self.hand_target = self._line = None
        self.finger_target, self.finger_force = 0.04, 20.0
        self._sent = None                  # the motor commands last sent (World.tick)
        self._landmarks = (L, L.landmark_array())
        px, py = L.person_spot
        pcol = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=PERSON_RADIUS_M, height=1.7, physicsClientId=c)
        pvis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=PERSON_RADIUS_M, length=1.7,
                                    rgbaColor=(0.2, 0.5, 0.9, 1), physicsClientId=c)
        self.person_body = pb.createMultiBody(0, pcol, pvis, (px, py, -5.0), physicsClientId=c)
        self._person_shown = False

    def _box(self, x, y, sx, sy, h, rgba) -> int:
        c = self.client
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(sx / 2, sy / 2, h / 2), physicsClientId=c)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=(sx / 2, sy / 2, h / 2), rgbaColor=rgba,
                                   physicsClientId=c)
        return pb.createMultiBody(0, col, vis, (x, y, h / 2), physicsClientId=c)

    # ---- time ------------------------------------------------------------------------------
    @property
    def now_ns(self) -> int:
        return self.state.tick * 1_000_000_000 // self.config.tick_hz

    @property
    def now_s(self) -> float:
        return self.state.tick / self.config.tick_hz

    def tick(self) -> Measurements:
        """Advance one control tick (physics substeps, person, ambient, sensors)."""
        c = self.client
        self._follow_line()
        # motor targets stay set in PyBullet: send only what changed since the last tick
        command = (self._keep_station(), tuple(self.arm_target.tolist()), self.finger_target, self.finger_force)
        sent, self._sent = self._sent, command
        if sent is None or command[0] != sent[0]:
            v, w = command[0]
            wl = (v - w * SKID_TRACK_M / 2) / WHEEL_RADIUS_M
            wr = (v + w * SKID_TRACK_M / 2) / WHEEL_RADIUS_M
            pb.setJointMotorControlArray(self.husky, self.wheels, pb.VELOCITY_CONTROL,
                                         targetVelocities=(wl, wr, wl, wr), forces=(60.0,) * 4, physicsClientId=c)
        if sent is None or command[1] != sent[1]:
            pb.setJointMotorControlArray(self.panda, ARM_JOINTS, pb.POSITION_CONTROL,
                                         targetPositions=command[1], forces=(87.0,) * 4 + (30.0,) * 3,
                                         positionGains=(0.3,) * 7, physicsClientId=c)
        if sent is None or command[2:] != sent[2:]:
            pb.setJointMotorControlArray(self.panda, FINGERS, pb.POSITION_CONTROL,
                                         targetPositions=(self.finger_target,) * 2, forces=(self.finger_force,) * 2,
                                         physicsClientId=c)
        for _ in range(self.substeps):
            pb.stepSimulation(physicsClientId=c)
        self.state.tick += 1
        events = tuple(self.people.step(self.dt))
        if any(e.kind == "leave" and e.value == "served" for e in events):
            self._restock(self.state.served)
            self.state.served.clear()
        if self.state.tick % self.config.tick_hz == 0 and self.config.clear_after_s is not None:
            self._clear_tables()
        self.ambient.step(self.dt, self.ambient_rng)
        self._show_person()
        true = self.true_pose()
        self.ekf.predict(self.config.odometry.measure(increment(self.state.prev_pose, true), self.rng))
        self.state.prev_pose = true
        if self._landmarks[0] is not self.layout:
            self._landmarks = (self.layout, self.layout.landmark_array())
        lms = self._landmarks[1]
        seen = self.config.landmarks.measure(true, lms, self.rng)
        self.ekf.correct_all(lms, seen)
        dist = self.person_distance(true)
        recognize = self.config.recognizers
        speech = tuple(self.speech.recognize(e.value, speech_features(dist, self.ambient.noise), self.rng)
                       for e in events if e.kind == "utterance") if recognize else ()
        activity: tuple[dict[str, float], ...] = ()
        period = self.config.activity_period_s if self.camera_on else self.config.glance_period_s
        looked = period is not None and self.now_s - self.state.last_activity_s >= period - 1e-9
        if looked:
            self.state.last_activity_s = self.now_s
            if recognize:
                activity = (self.activity.recognize(self.people.gesture,
                                                    activity_features(dist, self.ambient.occlusion), self.rng),)
        return self._measure(events, speech, activity, len(seen), true, looked)

    def _measure(self, events, speech, activity, seen, pose=None, looked=False) -> Measurements:
        return Measurements(self.now_ns, self.ekf.mean.copy(), self.ekf.cov.copy(), self.wrist_wrench(),
                            tuple(events), tuple(speech), tuple(activity), self.truth(pose), seen, looked)

    def _show_person(self) -> None:
        if self.people.present != self._person_shown:
            self._person_shown = self.people.present
            px, py = self.layout.person_spot
            pb.resetBasePositionAndOrientation(self.person_body, (px, py, 0.85 if self._person_shown else -5.0),
                                               (0, 0, 0, 1), physicsClientId=self.client)

    # ---- sensing ---------------------------------------------------------------------------
    def true_pose(self) -> np.ndarray:
        pos, orn = pb.getBasePositionAndOrientation(self.husky, physicsClientId=self.client)
        pos, orn = pb.multiplyTransforms(pos, orn, *self._com_to_frame)
        return np.array([pos[0], pos[1], pb.getEulerFromQuaternion(orn)[2]])

    def person_distance(self, p: np.ndarray | None = None) -> float:
        p = self.true_pose() if p is None else p
        return float(math.hypot(p[0] - self.layout.person_spot[0], p[1] - self.layout.person_spot[1]))

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and 3x3 rotation of the grasp frame between the finger tips."""
        s = pb.getLinkState(self.panda, HAND, computeForwardKinematics=1, physicsClientId=self.client)
        return np.array(s[4]), np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)

    def cup_position(self, i: int) -> np.ndarray:
        return np.array(pb.getBasePositionAndOrientation(self.cups[i], physicsClientId=self.client)[0])

    def wrist_wrench(self) -> np.ndarray:
        pos, R = self.hand_pose()
        if self.state.held < 0:
            return wrench(0.0, np.zeros(3), R, self.rng)
        com = R.T @ (self.cup_position(self.state.held) - pos)
        return wrench(self.config.cup_mass_kg, com, R, self.rng)

    def standing_on(self, position) -> str:
        """The furniture a cup at ``position`` (x, y, z) stands on, ``floor``, or "" (in the air)."""
        x, y, z = position
        name = self.layout.furniture_at(x, y)
        top = self.layout.furniture[name].height_m if name is not None else 0.0
        if abs(z - top - CUP_HEIGHT_M / 2) > 0.02:
            return ""
        return name if name is not None else "floor"

    def finger_width(self) -> float:
        return float(sum(s[0] for s in pb.getJointStates(self.panda, FINGERS, physicsClientId=self.client)))

    def finger_contacts(self, i: int) -> tuple[bool, bool]:
        """Whether each finger touches cup ``i``."""
        return tuple(bool(pb.getContactPoints(self.panda, self.cups[i], linkIndexA=f, physicsClientId=self.client))
                     for f in FINGERS)

    def held_cup(self) -> int:
        """Index of the cup both fingers touch while nothing but the robot touches it, or -1
        (a physical check, independent of :meth:`attach`)."""
        c = self.client
        for i, b in enumerate(self.cups):
            if all(self.finger_contacts(i)):
                others = [k for k in pb.getContactPoints(bodyA=b, physicsClientId=c) if k[2] != self.panda]
                if not others:
                    return i
        return -1

    def arm_error(self) -> float:
        q = [s[0] for s in pb.getJointStates(self.panda, ARM_JOINTS, physicsClientId=self.client)]
        return max(abs(a - b) for a, b in zip(q, self.arm_target.tolist()))

    def arm_speed(self) -> float:
        """Fastest arm joint speed (rad/s)."""
        return max(abs(s[1]) for s in pb.getJointStates(self.panda, ARM_JOINTS, physicsClientId=self.client))

    def truth(self, pose: np.ndarray | None = None) -> Truth:
        p = self.true_pose() if pose is None else pose
        return Truth((float(p[0]), float(p[1]), float(p[2])), self.people.present, self.people.intent,
                     self.people.utterance, self.people.gesture, self.state.held,
                     tuple(pb.getBasePositionAndOrientation(b, physicsClientId=self.client)[0] for b in self.cups),
                     self.ambient.noise, self.ambient.occlusion, self.person_distance(p))

    # ---- actuators -------------------------------------------------------------------------
    HOLD_GAIN = (0.8, 1.5)          # 1/s: speed per metre ahead, turn rate per radian of heading
    HOLD_LIMIT = (0.05, 0.1)        # m/s, rad/s: keeping station is slow
    HOLD_DEADBAND = (0.01, 0.01)    # m, rad: within these of the held pose the wheels stay still

    def _keep_station(self) -> tuple[float, float]:
        """The wheel command of this tick: the skills' drive, or, stopped, a slow correction back
        to the pose the base stopped at (along its heading and in heading; a skid-steer base
        cannot move sideways)."""
        if self.state.drive != (0.0, 0.0):
            self.state.hold = None
            return self.state.drive
        est = self.ekf.mean
        if self.state.hold is None:
            self.state.hold = est.copy()
            return (0.0, 0.0)
        dx, dy = self.state.hold[:2] - est[:2]
        ahead = math.cos(est[2]) * dx + math.sin(est[2]) * dy
        turn = wrap_float(float(self.state.hold[2] - est[2]))
        (kv, kw), (lv, lw), (dv, dw) = self.HOLD_GAIN, self.HOLD_LIMIT, self.HOLD_DEADBAND
        v = min(max(kv * ahead, -lv), lv) if abs(ahead) > dv else 0.0
        w = min(max(kw * turn, -lw), lw) if abs(turn) > dw else 0.0
        return (v, w)

    def drive(self, v_mps: float, w_radps: float) -> None:
        """Command base speed (m/s forward, rad/s counter-clockwise) until changed."""
        self.state.drive = (float(v_mps), float(w_radps))

    def arm_home(self) -> None:
        self.arm_target = np.array(ARM_HOME)
        self.hand_target = self._line = None

    def arm_hold(self) -> None:
        """Hold the arm where it is now."""
        self.arm_target = np.array([s[0] for s in pb.getJointStates(self.panda, ARM_JOINTS,
                                                                    physicsClientId=self.client)])
        self.hand_target = self._line = None

    def arm_to(self, position: np.ndarray, yaw_rad: float, straight: bool = False) -> None:
        """Move the grasp frame to ``position``, pointing down, turned by ``yaw_rad``.

        Plain: one IK solution, reached by the joint controllers (fast, the path is a curve).
        ``straight``: the set-point moves along the straight line from where the hand is now at
        ``HAND_SPEED_MPS``, with IK solved every tick (for descending onto and lifting off things).
        """
        self.hand_target = (np.array(position, dtype=float), float(yaw_rad))
        if straight:
            self._line = [self.hand_pose()[0], self.hand_target[0], float(yaw_rad)]
            return
        self._line = None
        self._ik(self.hand_target[0], yaw_rad)

    def _ik(self, position: np.ndarray, yaw_rad: float, iterations: int = 100) -> None:
        orn = pb.getQuaternionFromEuler((math.pi, 0.0, yaw_rad))
        q = pb.calculateInverseKinematics(self.panda, HAND, tuple(position), orn, maxNumIterations=iterations,
                                          residualThreshold=1e-5, physicsClientId=self.client)
        self.arm_target = np.array(q[:7])

    def _follow_line(self) -> None:
        if self._line is None:
            return
        at, goal, yaw = self._line
        step = goal - at
        d = float(np.linalg.norm(step))
        lim = HAND_SPEED_MPS * self.dt
        if d <= lim:
            self._line = None
            self._ik(goal, yaw)
            return
        at = at + step * (lim / d)
        self._line[0] = at
        self._ik(at, yaw, 20)          # a small step from the current configuration

    def hand_error(self) -> float:
        """Distance (m) of the grasp frame from the last :meth:`arm_to` target."""
        if self.hand_target is None:
            return 0.0
        return float(np.linalg.norm(self.hand_pose()[0] - self.hand_target[0]))

    def grip(self, width_m: float, force_n: float = 20.0) -> None:
        self.finger_target, self.finger_force = max(0.0, width_m / 2), force_n

    def attach(self, i: int) -> None:
        """Fix cup ``i`` to the hand where it is now (the kinematic part of a grasp)."""
        hp, ho = pb.getLinkState(self.panda, HAND, physicsClientId=self.client)[4:6]
        cp, co = pb.getBasePositionAndOrientation(self.cups[i], physicsClientId=self.client)
        ip, io = pb.invertTransform(hp, ho)
        rp, ro = pb.multiplyTransforms(ip, io, cp, co)
        self.state.attach_cid = pb.createConstraint(self.panda, HAND, self.cups[i], -1, pb.JOINT_FIXED, (0, 0, 0),
                                                    rp, (0, 0, 0), ro, (0, 0, 0, 1), physicsClientId=self.client)
        pb.changeConstraint(self.state.attach_cid, maxForce=50.0, physicsClientId=self.client)
        self.state.held = i

    def detach(self) -> None:
        if self.state.attach_cid >= 0:
            pb.removeConstraint(self.state.attach_cid, physicsClientId=self.client)
        self.state.attach_cid, self.state.held = -1, -1

    def served(self, i: int) -> None:
        """Cup ``i`` was delivered to the person: they take it when they leave (:meth:`_restock`)."""
        self.state.served.append(i)

    def _restock(self, cups) -> None:
        """Cups taken away (by a served person, or cleared by the staff) come back clean on a
        free slot of the layout's cups (the counter), so the cafeteria never runs out."""
        for i in cups:
            others = [self.cup_position(j)[:2] for j in range(len(self.cups)) if j != i]
            for x, y in self.layout.cups:
                if all(np.hypot(x - q[0], y - q[1]) > 2 * CUP_RADIUS_M for q in others):
                    top = self.layout.furniture[self.layout.furniture_at(x, y)].height_m
                    self.move_cup(i, (x, y, top + CUP_HEIGHT_M / 2 + 0.001))
                    break
            self.state.left.pop(i, None)

    def _clear_tables(self) -> None:
        """Staff take a cup that has stood on a table (not the counter) nobody was served on
        for ``clear_after_s`` (checked once a second)."""
        home = {self.layout.furniture_at(x, y) for x, y in self.layout.cups}
        now = self.now_s
        for i in range(len(self.cups)):
            if i == self.state.held or i in self.state.served:
                self.state.left.pop(i, None)
                continue
            on = self.standing_on(self.cup_position(i))
            if on in home or on == "":
                self.state.left.pop(i, None)
                continue
            since = self.state.left.setdefault(i, now)
            if now - since >= self.config.clear_after_s:
                self._restock([i])

    def move_cup(self, i: int, position: tuple[float, float, float]) -> None:
        """Put cup ``i`` somewhere else (a test, or a person moving it)."""
        pb.resetBasePositionAndOrientation(self.cups[i], position, (0, 0, 0, 1), physicsClientId=self.client)
        pb.changeDynamics(self.cups[i], -1, activationState=pb.ACTIVATION_STATE_WAKE_UP, physicsClientId=self.client)

    def say(self, utterance: str) -> None:
        """The robot speaks; the person (if any) hears it."""
        self.people.hear(utterance)
