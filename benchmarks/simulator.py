"""Real-time factor of the simulator alone: physics, person, every measurement, the five skills.

    python benchmarks/simulator.py [--seconds 120] [--seed 0] [--physics-hz 120]

The robot runs the waiter mission in a loop (counter, grasp, table A or B, place, wait, speak,
monitor) with the camera always on, so that localisation, force-torque, speech and activity
measurements are all produced. Prints simulated seconds per wall-clock second (and per CPU
second of this process, which is what matters on a shared machine), the share of time in
``pybullet.stepSimulation`` and the count of each kind of measurement. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time

from layers.control.skills import SkillGoal
from sim.skills import skill_server
from sim.world import World, WorldConfig, pb  # sim.world imports pybullet quietly

MISSION = (("DriveToPos", {"target": "counter"}), ("GraspObject", {}), ("DriveToPos", {"target": "table_a"}),
           ("PlaceObject", {}), ("DriveToPos", {"target": "wait"}), ("SpeakText", {"text": "ask"}),
           ("MonitorHumanActivity", {"duration_s": 3.0}), ("DriveToPos", {"target": "table_a"}),
           ("GraspObject", {}), ("DriveToPos", {"target": "counter"}), ("PlaceObject", {}),
           ("DriveToPos", {"target": "wait"}), ("SpeakText", {"text": "ask_where"}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=120.0, help="simulated seconds to run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--physics-hz", type=int, default=120)
    args = ap.parse_args()

    w = World(config=WorldConfig(physics_hz=args.physics_hz, camera_always_on=True), seed=args.seed)
    srv = skill_server(w)
    ticks = int(args.seconds * w.config.tick_hz)
    counts = {"localization": 0, "force_torque": 0, "speech": 0, "activity": 0, "landmark fixes": 0}
    outcomes: dict[str, int] = {}
    mission = itertools.cycle(MISSION)
    physics = 0.0
    step = pb.stepSimulation

    def timed_step(*a, **k):
        nonlocal physics
        t = time.perf_counter()
        step(*a, **k)
        physics += time.perf_counter() - t

    pb.stepSimulation = timed_step
    goal = 0
    cpu_by: dict[str, float] = {}
    sim_by: dict[str, int] = {}
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        for _ in range(ticks):
            if not srv.active:
                skill, params = next(mission)
                goal += 1
                srv.submit(SkillGoal(skill, str(goal), params), w.now_ns)
            for s in srv.step(w.now_ns):
                if s.state.terminal:
                    key = f"{s.skill} {s.state.value}"
                    outcomes[key] = outcomes.get(key, 0) + 1
            c0 = time.process_time()
            m = w.tick()
            for name in srv.active or {"idle": ""}:
                cpu_by[name] = cpu_by.get(name, 0.0) + time.process_time() - c0
                sim_by[name] = sim_by.get(name, 0) + 1
            counts["localization"] += 1
            counts["force_torque"] += 1
            counts["speech"] += len(m.speech)
            counts["activity"] += len(m.activity)
            counts["landmark fixes"] += m.landmarks_seen
    finally:
        pb.stepSimulation = step
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    w.close()
    sim_s = ticks / w.config.tick_hz
    print(f"simulated {sim_s:.0f} s ({ticks} ticks of 20 Hz, physics {args.physics_hz} Hz) "
          f"in {wall:.2f} s wall, {cpu:.2f} s CPU")
    print(f"real-time factor: {sim_s / wall:.1f}x wall clock, {sim_s / cpu:.1f}x per CPU second")
    print(f"time in stepSimulation: {100 * physics / wall:.0f} % of wall clock")
    print("measurements: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print("CPU real-time factor of World.tick by running skill: " + ", ".join(
        f"{k} {sim_by[k] / w.config.tick_hz / v:.0f}x" for k, v in sorted(cpu_by.items()) if v > 0))
    print("skills: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
