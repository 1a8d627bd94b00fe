"""Decision latency of ``reasoner/decide`` and the cost of the executive's tick (printed, not asserted).

    python benchmarks/reasoner.py [--repeat N] [--policy FILE]

The waiter's policy: ``--policy`` if given, else kb/waiter/policy.npz (it must match the
model), else QMDP solved here. Cases (median and 99th percentile of wall time per call):

- ``controller.decide``: the check of the belief and argmax_k alpha_k · b, in-process;
- ``decide, MemoryBus``: a DecideRequest through the codec to the node and back (one thread);
- ``decide, Zenoh loopback``: the same query from one ZenohBus client to another through a
  router on a free loopback port, all in this process (target: p99 under 5 ms);
- ``executive tick, drive running``: a clock tick while fetch_cup's drive runs (nothing new);
- ``executive tick, skill done``: the drive succeeds and the grasp subtree starts;
- ``executive decided``: a decision is expanded into its program and ticked once.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from layers import kb  # noqa: E402
from layers.reasoner import node as rnode  # noqa: E402
from layers.reasoner import policy_store  # noqa: E402
from layers.sequencer import node as snode  # noqa: E402
from layers.sequencer.executive import Choice, Snapshot, goals  # noqa: E402
from layers.transport.bus import MemoryBus  # noqa: E402
from layers.transport.messages import Belief, DecideRequest, Decision  # noqa: E402

WAITER = REPO / "kb" / "waiter"
MS = 1_000_000


def percentile(us: list[float], q: float) -> float:
    us = sorted(us)
    return us[min(len(us) - 1, int(q * len(us)))]


def summary(name: str, us: list[float]) -> None:
    print(f"{name:32s} median {statistics.median(us):8.1f} us  p95 {percentile(us, 0.95):8.1f} us  "
          f"p99 {percentile(us, 0.99):8.1f} us  (n={len(us)})")


def timed(call, repeat: int) -> list[float]:
    out = []
    for k in range(repeat):
        t0 = time.perf_counter_ns()
        call(k)
        out.append((time.perf_counter_ns() - t0) / 1e3)
    return out


def beliefs(model, n: int, rng: np.random.Generator) -> list[Belief]:
    B = rng.dirichlet(np.full(model.n_states, 0.3), size=n)
    B /= B.sum(axis=1, keepdims=True)
    return [Belief(stamp_ns=k * 50 * MS, states=model.states, probs=tuple(b.tolist())) for k, b in enumerate(B)]


def zenoh_latency(reasoner: rnode.ReasonerNode, reqs: list[DecideRequest], warmup: int) -> list[float]:
    from layers.transport.zenoh_bus import ZenohBus, free_port, open_router, wait_for

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router([endpoint])
    try:
        with ZenohBus("reasoner", namespace="bench", connect=[endpoint]) as rbus, \
                ZenohBus("sequencer", namespace="bench", connect=[endpoint]) as sbus:
            reasoner.start(rbus)
            try:
                ask = lambda k: sbus.query("reasoner/decide", reqs[k % len(reqs)], Decision, 2.0)  # noqa: E731
                ready = wait_for(lambda: _answers(ask), timeout_s=5.0)
                if not ready:
                    raise RuntimeError("the reasoner's queryable did not become reachable")
                timed(ask, warmup)
                return timed(ask, len(reqs))
            finally:
                reasoner.close()
    finally:
        router.close()


def _answers(ask) -> bool:
    try:
        ask(0)
    except Exception:  # not reachable yet  # noqa: BLE001
        return False
    return True


def executive_cases(repeat: int) -> None:
    sc = kb.load(WAITER)
    probs = tuple((np.ones(len(sc.state_names)) / len(sc.state_names)).tolist())

    def fresh():
        ex = snode.build(WAITER, "fpomdp", stale_after_s=1e6).executive
        ex.on_belief(Snapshot(0, sc.state_names, probs))
        ex.tick(0)
        return ex

    def driving():
        ex = fresh()
        ex.actions = {**ex.actions, "fetch": ("fetch_cup", {})}
        (g,) = goals(ex.decided(0, Choice("fetch", 0)))
        return ex, g

    tick_idle, tick_done, decided = [], [], []
    for k in range(repeat):
        ex, g = driving()
        t0 = time.perf_counter_ns()
        ex.tick(MS)
        tick_idle.append((time.perf_counter_ns() - t0) / 1e3)
        ex.on_skill(g.goal_id, "succeeded")
        t0 = time.perf_counter_ns()
        step = ex.tick(2 * MS)
        tick_done.append((time.perf_counter_ns() - t0) / 1e3)
        assert [c.skill for c in goals(step)] == ["GraspObject"]
        ex = fresh()
        t0 = time.perf_counter_ns()
        ex.decided(0, Choice("ask_want_cup", 0))
        decided.append((time.perf_counter_ns() - t0) / 1e3)
    summary("executive tick, drive running", tick_idle)
    summary("executive tick, skill done", tick_done)
    summary("executive decided (talk)", decided)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=2000)
    ap.add_argument("--policy", default=None, help="policy file (default: kb/waiter/policy.npz, else QMDP)")
    ap.add_argument("--no-zenoh", action="store_true", help="skip the Zenoh case")
    args = ap.parse_args()
    n = args.repeat
    with tempfile.TemporaryDirectory() as cache:
        model, _ = kb.compile_model(kb.load(WAITER))
        shipped = WAITER / "policy.npz"
        try:
            reasoner = rnode.build(WAITER, "fpomdp", solver="qmdp", policy=args.policy, cache=cache)
        except policy_store.PolicyMismatch as exc:
            print(f"policy refused: {exc}")
            return 2
        p = reasoner.loaded.policy
        print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (p95/p99 of in-process cases above "
              "~1 ms are the scheduler's time slices when the machine is busy)")
        print(f"waiter: {model.n_states} states, {model.n_actions} actions; policy from {reasoner.source} "
              f"({reasoner.loaded.path if reasoner.source != 'solved' else 'qmdp'}), solver {reasoner.loaded.solver}, "
              f"{len(p)} vectors; shipped policy present: {shipped.is_file()}")
        rng = np.random.default_rng(0)
        bs = beliefs(model, n, rng)
        reqs = [DecideRequest(stamp_ns=b.stamp_ns, belief=b) for b in bs]
        c = reasoner.controller
        summary("controller.decide", timed(lambda k: c.decide(bs[k].states, bs[k].probs), n))
        bus = MemoryBus(process="reasoner")
        reasoner.start(bus)
        peer = bus.peer("sequencer")
        summary("decide, MemoryBus", timed(lambda k: peer.query("reasoner/decide", reqs[k], Decision, 1.0), n))
        reasoner.close()
        bus.close()
        if not args.no_zenoh:
            us = zenoh_latency(reasoner, reqs, warmup=min(200, n))
            summary("decide, Zenoh loopback", us)
            p99 = percentile(us, 0.99)
            print(f"{'':32s} target p99 < 5 ms: {'met' if p99 < 5000 else 'NOT met'}")
        executive_cases(max(1, n // 4))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
