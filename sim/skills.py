"""The five skills of seed 001 (IV.C) on the simulated robot, behind :mod:`layers.control.skills`.

Each skill is stepped once per control tick *before* :meth:`sim.world.World.tick`; it reads the
robot's own estimates (EKF pose, finger width, contacts, wrist wrench), never the ground truth,
except where a real robot has a perception module (the cup's position, seen with noise).

- :class:`DriveToPos` drives the graph path to a node with a turn-then-go controller on the EKF
  mean; it can stop short (the estimate is off), get stuck (wheels spin against furniture, a
  person or a wall: no progress for ``stuck_s``) or time out.
- :class:`GraspObject` is a physical grasp up to the contact check: a straight-line approach
  from above, the fingers closed with 30 N, a check that both touch the cup; then the cup is
  *attached kinematically* (a fixed constraint hand-cup, :meth:`World.attach`), lifted, and
  checked on the gripper width and the wrist wrench (the held mass). Without the attachment,
  friction alone held the cup through the lift and the drive, but in one of four trial missions
  it crept out of the fingers while the arm moved over the table, so the carry is kinematic.
- :class:`PlaceObject` lowers the held cup onto the furniture in front, releases it and checks it
  stands there; a cup put on ``table_a`` / ``table_b`` is a delivery to the person.
- :class:`SpeakText` says one robot utterance; the person hears it when it ends.
- :class:`MonitorHumanActivity` switches the activity recogniser on for a while.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import Any, Mapping

import numpy as np

from layers.control.skills import SKILLS as SPECS, Param, SkillFeedback, SkillResult, SkillServer
from sim.forcetorque import held_mass
from sim.localization import wrap_float
from sim.people import ROBOT_UTTERANCES
from sim.world import CUP_HEIGHT_M, CUP_RADIUS_M, PANDA_MOUNT, World

log = logging.getLogger(__name__)

CUP_CLEARANCE_M = 2 * CUP_RADIUS_M + 0.04
"""PlaceObject puts a cup no nearer than this (centre to centre) to a cup already on the surface."""


class SimSkill:
    """Shared plumbing: the world, the start time, a timeout."""

    name = ""
    params: tuple[Param, ...] = ()
    resources: frozenset[str] = frozenset()

    def __init__(self, world: World) -> None:
        self.world = world
        self.t0_ns = 0
        self.p: dict[str, Any] = {}

    def start(self, params: Mapping[str, Any], now_ns: int) -> None:
        self.p = dict(params)
        self.t0_ns = now_ns
        self._start()

    def elapsed_s(self, now_ns: int) -> float:
        return (now_ns - self.t0_ns) * 1e-9

    def _start(self) -> None:
        pass

    def step(self, now_ns: int) -> SkillFeedback | SkillResult:
        if self.elapsed_s(now_ns) > self.p.get("timeout_s", math.inf):
            self.halt()
            return SkillResult(False, f"timeout after {self.p['timeout_s']:.1f} s in phase {self.phase()}")
        return self._step(now_ns)

    def phase(self) -> str:
        return ""

    def _step(self, now_ns: int) -> SkillFeedback | SkillResult:
        raise NotImplementedError

    def halt(self) -> None:
        pass


class DriveToPos(SimSkill):
    name = "DriveToPos"
    resources = SPECS[name].resources
    V_MAX, W_MAX = 0.6, 0.8

    def __init__(self, world: World) -> None:
        super().__init__(world)
        nodes = tuple(world.layout.nodes)
        self.params = SPECS[self.name].robot_params({"target": nodes})

    APPROACH_M = 0.45

    def _start(self) -> None:
        L, est = self.world.layout, self.world.ekf.mean
        first = L.nearest_node(est[0], est[1])
        path = L.path(first, self.p["target"])
        n = L.nodes[first]
        if len(path) > 1 and math.hypot(n.x_m - est[0], n.y_m - est[1]) < 0.5:
            path = path[1:]
        goal = L.nodes[path[-1]]
        pts = [(L.nodes[k].x_m, L.nodes[k].y_m, 0.25) for k in path[:-1]]
        if math.hypot(goal.x_m - est[0], goal.y_m - est[1]) > self.APPROACH_M + 0.1:
            # dock: arrive along the goal's heading, so that the last turn is small
            pts.append((goal.x_m - self.APPROACH_M * math.cos(goal.yaw_rad),
                        goal.y_m - self.APPROACH_M * math.sin(goal.yaw_rad), 0.12))
        pts.append((goal.x_m, goal.y_m, self.p["tolerance_m"]))
        self.points = np.array(pts)
        self.goal_yaw = goal.yaw_rad
        self.i = 0
        self.turning = False
        # the estimates of the last stuck_s (and one more): the oldest is compared with the newest
        self.history: deque[tuple[float, float, float]] = deque(
            maxlen=int(round(self.p["stuck_s"] * self.world.config.tick_hz)) + 1)
        self.total = self._remaining(est)

    def _remaining(self, est) -> float:
        """Path length left: to the current waypoint, then from waypoint to waypoint."""
        x, y = float(est[0]), float(est[1])
        total = 0.0
        for px, py in self.points[self.i:, :2].tolist():
            total += math.hypot(px - x, py - y)
            x, y = px, py
        return total

    def phase(self) -> str:
        return f"turning at {self.p['target']}" if self.turning else f"to waypoint {self.i}"

    def _step(self, now_ns: int) -> SkillFeedback | SkillResult:
        w = self.world
        est = tuple(w.ekf.mean.tolist())
        self.history.append(est)
        px, py, radius = self.points[self.i].tolist()
        dx, dy = px - est[0], py - est[1]
        d = math.hypot(dx, dy)
        last = self.i == len(self.points) - 1
        if last and self.turning and d > 2 * radius:
            self.turning = False          # pushed off the goal while turning: drive back
        if last and (self.turning or d < radius):
            self.turning = True
            e = wrap_float(self.goal_yaw - est[2])
            if abs(e) < 0.03 and d > 1.5 * radius:
                self.turning = False      # the turn pushed it off (an arm swinging past furniture)
            elif abs(e) < 0.03:
                w.drive(0.0, 0.0)
                return SkillResult(True, "", {"x_m": est[0], "y_m": est[1], "yaw_rad": est[2],
                                              "error_m": d})
            w.drive(0.0, math.copysign(min(max(1.5 * abs(e), 0.15), self.W_MAX), e))
        elif not last and d < radius:
            self.i += 1
            return self._step_feedback(est)
        else:
            e = wrap_float(math.atan2(dy, dx) - est[2])
            w_cmd = min(max(2.0 * e, -self.W_MAX), self.W_MAX)
            v_cmd = 0.0 if abs(e) > 0.4 else min(self.V_MAX, 0.8 * d + 0.05) * math.cos(e)
            w.drive(v_cmd, w_cmd)
        if len(self.history) == self.history.maxlen:
            old = self.history[0]
            moved = math.hypot(est[0] - old[0], est[1] - old[1]) + 0.3 * abs(wrap_float(est[2] - old[2]))
            if moved < 0.03:
                self.halt()
                return SkillResult(False, f"stuck at ({est[0]:.2f}, {est[1]:.2f}): moved {moved:.3f} m in "
                                          f"{self.p['stuck_s']:.1f} s, {self._remaining(est):.2f} m short of "
                                          f"{self.p['target']}", {"x_m": est[0], "y_m": est[1]})
        return self._step_feedback(est)

    def _step_feedback(self, est) -> SkillFeedback:
        rem = self._remaining(est)
        prog = 1.0 - rem / self.total if self.total > 1e-9 else 1.0
        return SkillFeedback(min(max(prog, 0.0), 1.0), self.phase(), {"remaining_m": rem})

    def halt(self) -> None:
        self.world.drive(0.0, 0.0)


class _ArmSkill(SimSkill):
    """A sequence of phases, each an arm/gripper target and a check when it has settled."""

    resources = SPECS["GraspObject"].resources   # PlaceObject's too: the arm on the base
    REACH_M = 0.65
    SETTLE_S = 4.0

    def _start(self) -> None:
        self.k = 0
        self.phase_t0 = None
        self.refines = 0

    def phase(self) -> str:
        return self.phases[self.k] if self.k < len(self.phases) else "done"

    def _advance(self, now_ns: int) -> None:
        self.k += 1
        self.phase_t0 = None
        self.refines = 0

    def arm_base(self) -> tuple[np.ndarray, float]:
        """Estimated arm mount position (x, y) and heading, from the EKF pose."""
        x, y, yaw = self.world.ekf.mean
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * PANDA_MOUNT[0], y + s * PANDA_MOUNT[0]]), float(yaw)

    def settled(self, now_ns: int, min_s: float = 0.15) -> bool | None:
        """True once the arm has stopped near its target (after ``min_s``); None when it gives up.

        When the arm has stopped but the grasp frame is more than 6 mm off (IK residual, sag under
        load), IK is solved again from the current configuration, up to six times; the arm is then
        accepted within 15 mm.
        """
        if self.phase_t0 is None:
            self.phase_t0 = now_ns
        t = (now_ns - self.phase_t0) * 1e-9
        w = self.world
        if t >= min_s and w._line is None and (w.arm_error() < 0.01 or w.arm_speed() < 0.02):
            err = w.hand_error()
            if err <= 0.006 or (self.refines >= 6 and err <= 0.015):
                return True
            if self.refines < 6:
                self.refines += 1
                w.arm_to(*w.hand_target)
                return False
        return None if t > self.SETTLE_S else False

    def halt(self) -> None:
        self.world.arm_hold()


class GraspObject(_ArmSkill):
    name = "GraspObject"
    phases = ("perceive", "pregrasp", "descend", "close", "lift")
    params = SPECS[name].robot_params({"object": ("cup",)}, {"object": "cup"})
    PERCEPTION_SIGMA_M = 0.004
    PERCEIVE_S = 1.0
    """The camera looks at the surface this long before the arm moves (or the grasp gives up)."""

    def _step(self, now_ns: int) -> SkillFeedback | SkillResult:
        w, ph = self.world, self.phase()
        if ph == "perceive":
            if w.state.held >= 0:
                return SkillResult(False, "already holding a cup")
            if self.elapsed_s(now_ns) + 1e-9 < self.PERCEIVE_S:
                return SkillFeedback(0.0, ph)
            base, yaw = self.arm_base()
            free = [i for i in range(len(w.cups))]
            seen = [w.cup_position(i) + w.rng.normal(0.0, self.PERCEPTION_SIGMA_M, 3) for i in free]
            dist = [float(np.hypot(*(p[:2] - base))) for p in seen]
            if not dist or min(dist) > self.REACH_M:
                near = f" (nearest {min(dist):.2f} m from the arm)" if dist else ""
                return SkillResult(False, f"no cup within reach {self.REACH_M:.2f} m{near}")
            j = int(np.argmin(dist))
            self.cup, self.target, self.yaw = free[j], seen[j], yaw
            w.grip(0.08)
            w.arm_to(self.target + [0, 0, 0.12], yaw, straight=True)
            self._advance(now_ns)
        elif ph in ("pregrasp", "descend", "lift"):
            ok = self.settled(now_ns)
            if ok is None:
                self.halt()
                return SkillResult(False, f"arm did not reach the {ph} pose (error {w.arm_error():.3f} rad)")
            if ok:
                if ph == "pregrasp":
                    w.arm_to(self.target + [0, 0, -0.015], self.yaw, straight=True)
                elif ph == "descend":
                    w.grip(0.0, 30.0)
                else:
                    m = held_mass(w.wrist_wrench(), w.hand_pose()[1])
                    if m < 0.1 or w.finger_width() < 0.01:
                        w.detach()
                        return SkillResult(False, f"cup slipped while lifting (wrist reads {m:.2f} kg)")
                    return SkillResult(True, "", {"mass_kg": m, "width_m": w.finger_width()})
                self._advance(now_ns)
        elif ph == "close":
            if self.phase_t0 is None:
                self.phase_t0 = now_ns
            if (now_ns - self.phase_t0) * 1e-9 < 0.8:
                return SkillFeedback(self.k / len(self.phases), ph)
            width, contacts = w.finger_width(), w.finger_contacts(self.cup)
            if width < 0.01 or not all(contacts):
                w.grip(0.08)
                return SkillResult(False, f"gripper closed empty (width {max(0.0, width):.3f} m, finger contacts "
                                          f"{sum(contacts)}/2)")
            w.attach(self.cup)
            w.arm_to(self.target + [0, 0, 0.17], self.yaw, straight=True)
            self._advance(now_ns)
        return SkillFeedback(self.k / len(self.phases), self.phase())


class PlaceObject(_ArmSkill):
    name = "PlaceObject"
    phases = ("above", "lower", "release", "retreat")

    def __init__(self, world: World) -> None:
        super().__init__(world)
        self.params = SPECS[self.name].robot_params({"location": ("here",) + tuple(world.layout.furniture)},
                                                     {"location": "here"})

    def _step(self, now_ns: int) -> SkillFeedback | SkillResult:
        w, ph, L = self.world, self.phase(), self.world.layout
        if ph == "above":
            if self.phase_t0 is None:
                if w.state.held < 0:
                    return SkillResult(False, "not holding a cup")
                self.cup = w.state.held
                base, yaw = self.arm_base()
                ahead = np.array([math.cos(yaw), math.sin(yaw)])
                side = np.array([-ahead[1], ahead[0]])
                # the nearest point in front, 0.45-0.60 m from the arm (straight ahead first, then up
                # to 0.2 m aside), 6 cm inside a surface and clear of the cups already standing there
                others = [w.cup_position(i)[:2] for i in range(len(w.cups)) if i != w.state.held]
                spot, name, crowded = base + 0.45 * ahead, None, None
                for lateral in (0.0, 0.1, -0.1, 0.2, -0.2):
                    for reach in (0.45, 0.50, 0.55, 0.60):
                        p = base + reach * ahead + lateral * side
                        inside = [n for n, f in L.furniture.items() if f.contains(*p, margin=-0.06)]
                        if not inside:
                            continue
                        f = L.furniture[inside[0]]
                        p = np.clip(p, [f.x_m - f.size_x_m / 2 + 0.08, f.y_m - f.size_y_m / 2 + 0.08],
                                    [f.x_m + f.size_x_m / 2 - 0.08, f.y_m + f.size_y_m / 2 - 0.08])
                        if any(np.hypot(*(p - q)) < CUP_CLEARANCE_M for q in others):
                            crowded = crowded or inside[0]
                            continue
                        spot, name = p, inside[0]
                        break
                    if name is not None:
                        break
                want = self.p["location"]
                if name is None and crowded is not None and want in ("here", crowded):
                    return SkillResult(False, f"no free spot on '{crowded}' within reach: cups stand there")
                if name is None or (want != "here" and name != want):
                    where = f"'{name}'" if name else "no surface"
                    return SkillResult(False, f"{where} within reach in front of the arm, expected "
                                              f"{'a surface' if want == 'here' else repr(want)}")
                f = L.furniture[name]
                self.where = name
                self.spot = np.array([*np.clip(spot, [f.x_m - f.size_x_m / 2 + 0.08, f.y_m - f.size_y_m / 2 + 0.08],
                                               [f.x_m + f.size_x_m / 2 - 0.08, f.y_m + f.size_y_m / 2 - 0.08]),
                                      f.height_m])
                # the grasp frame sits above the cup's centre by the same offset it was grasped with
                hand, _ = w.hand_pose()
                self.offset = hand[2] - w.cup_position(w.state.held)[2]
                self.yaw = yaw
                w.arm_to(self.spot + [0, 0, CUP_HEIGHT_M / 2 + self.offset + 0.12], yaw, straight=True)
            ok = self.settled(now_ns)
            if ok:
                w.arm_to(self.spot + [0, 0, CUP_HEIGHT_M / 2 + self.offset + 0.01], self.yaw, straight=True)
                self._advance(now_ns)
            elif ok is None:
                self.halt()
                return SkillResult(False, f"arm did not reach above {self.where}")
        elif ph == "lower":
            ok = self.settled(now_ns)
            if ok:
                self.cup = w.state.held if w.state.held >= 0 else self.cup
                w.detach()
                w.grip(0.08)
                self._advance(now_ns)
            elif ok is None:
                self.halt()
                return SkillResult(False, f"arm did not lower the cup onto {self.where}")
        elif ph == "release":
            if self.phase_t0 is None:
                self.phase_t0 = now_ns
            if (now_ns - self.phase_t0) * 1e-9 >= 0.5:
                w.arm_to(self.spot + [0, 0, CUP_HEIGHT_M / 2 + self.offset + 0.15], self.yaw, straight=True)
                self._advance(now_ns)
        elif ph == "retreat":
            ok = self.settled(now_ns)
            if ok or ok is None:
                w.arm_home()
                p = w.cup_position(self.cup)
                top = L.furniture[self.where].height_m
                if L.furniture_at(p[0], p[1]) != self.where or abs(p[2] - top - CUP_HEIGHT_M / 2) > 0.02:
                    return SkillResult(False, f"the cup did not stay on {self.where} (it is at "
                                              f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}))")
                served = self.where in ("table_a", "table_b") and w.people.deliver(self.where[-1])
                if served:
                    w.served(self.cup)
                return SkillResult(True, "", {"x_m": p[0], "y_m": p[1], "delivered": float(served)})
        return SkillFeedback(self.k / len(self.phases), self.phase())


class SpeakText(SimSkill):
    name = "SpeakText"
    resources = SPECS[name].resources
    params = SPECS[name].robot_params({"utterance": ROBOT_UTTERANCES})

    def _step(self, now_ns: int) -> SkillFeedback | SkillResult:
        t = self.elapsed_s(now_ns)
        if t + 1e-9 >= self.p["duration_s"]:
            self.world.say(self.p["utterance"])
            return SkillResult(True, "", {"duration_s": t})
        return SkillFeedback(t / self.p["duration_s"], "speaking")


class MonitorHumanActivity(SimSkill):
    name = "MonitorHumanActivity"
    resources = SPECS[name].resources
    params = SPECS[name].robot_params(defaults={"duration_s": 3.0})

    def _start(self) -> None:
        self.world.camera_on = True

    def _step(self, now_ns: int) -> SkillFeedback | SkillResult:
        t = self.elapsed_s(now_ns)
        if t + 1e-9 >= self.p["duration_s"]:
            self.halt()
            return SkillResult(True, "", {"duration_s": t})
        return SkillFeedback(t / self.p["duration_s"], "watching")

    def halt(self) -> None:
        self.world.camera_on = self.world.config.camera_always_on


SKILLS = (DriveToPos, GraspObject, PlaceObject, SpeakText, MonitorHumanActivity)


def skill_server(world: World) -> SkillServer:
    """A server with the five skills bound to ``world``."""
    return SkillServer(cls(world) for cls in SKILLS)
