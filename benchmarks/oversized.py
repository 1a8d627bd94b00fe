"""Where the memory of oversized payloads goes (a script, not a CI test).

``--batches`` batches of ``--count`` ``huge`` corruptions each (layers/transport/corruption.py: a
message with 1 MiB of padding) are published on ``control/force_torque`` through a router
process to three subscriber processes, one per way of receiving them:

- ``bounded``: the bus's typed subscription, which refuses them by the stream's size bound
  before decoding (layers/transport/registry.py, ``Stream.max_bytes``);
- ``decoded``: the same subscription decoding whatever the size (receivers before the bound);
- ``untouched``: a bare Zenoh subscriber whose callback does nothing with the payload.

It prints the resident set size (``VmRSS``) of each subscriber and of the router before and
after each batch, so that the cost of Zenoh's receive path tells itself from the cost of
decoding, and a high-water mark (the second batch adds nothing) from a growth:

    python benchmarks/oversized.py [--count 9] [--batches 2]

Loopback only; every process it starts is stopped on every exit path.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from layers.transport import codec, messages as m  # noqa: E402
from layers.transport.corruption import corrupt  # noqa: E402
from layers.transport.zenoh_bus import ZenohBus, free_port, wait_for  # noqa: E402

KEY = "control/force_torque"
MODES = ("bounded", "decoded", "untouched")


def rss_mb(pid: int | str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def subscriber(mode: str, endpoint: str, count: int, timeout_s: float) -> None:
    """One subscriber process: 'ready', then one JSON line each time ``count`` more payloads came
    (until its stdin closes)."""
    if mode == "decoded":
        bounded_decode = codec.decode
        codec.decode = lambda data, kind, max_bytes=None: bounded_decode(data, kind)
    with ZenohBus("filter", connect=[endpoint]) as bus:
        got = [0]
        if mode == "untouched":
            handle = bus.session.declare_subscriber(f"{bus.namespace}/{KEY}", lambda _: got.__setitem__(0, got[0] + 1))
            received = lambda: got[0]  # noqa: E731
        else:
            bus.subscribe(KEY, m.ForceTorque, lambda _: None)
            received = lambda: bus.diagnostics.received.get(KEY, 0)  # noqa: E731
        print("ready", flush=True)
        target = 0
        while sys.stdin.readline():   # one line per batch, from the publisher
            before, target = rss_mb(), target + count
            wait_for(lambda: received() >= target, timeout_s)
            time.sleep(1.0)
            print(json.dumps({"mode": mode, "received": received(), "before_mb": round(before, 1),
                              "after_mb": round(rss_mb(), 1), "rejected": bus.diagnostics.rejected}), flush=True)
        if mode == "untouched":
            handle.undeclare()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=9, help="huge payloads per batch (default: 9)")
    p.add_argument("--batches", type=int, default=2, help="batches, a second apart (default: 2)")
    p.add_argument("--timeout", type=float, default=60.0, help="wall seconds the subscribers wait at most")
    p.add_argument("--subscriber", choices=MODES, help=argparse.SUPPRESS)
    p.add_argument("--connect", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.subscriber:
        subscriber(args.subscriber, args.connect, args.count, args.timeout)
        return 0
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    started: list[subprocess.Popen] = []
    try:
        router = subprocess.Popen([sys.executable, "-P", "-m", "layers.cli", "router", "--listen", endpoint],
                                  cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        started.append(router)
        time.sleep(2.0)
        subs = []
        for mode in MODES:
            s = subprocess.Popen([sys.executable, __file__, "--subscriber", mode, "--connect", endpoint,
                                  "--count", str(args.count), "--timeout", str(args.timeout)],
                                 cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                 text=True)
            started.append(s)
            subs.append(s)
        for s in subs:
            if s.stdout is None or s.stdout.readline().strip() != "ready":
                raise RuntimeError("a subscriber did not start")
        good = m.ForceTorque(stamp_ns=1, force_n=(0.0, 0.0, 0.0), torque_nm=(0.0, 0.0, 0.0), frame="wrist_gravity")
        rng = np.random.default_rng(0)
        lines = []
        with ZenohBus("sim", connect=[endpoint]) as bus:
            time.sleep(1.0)
            for batch in range(args.batches):
                router_before = rss_mb(router.pid)
                for s in subs:
                    s.stdin.write("batch\n")
                    s.stdin.flush()
                for _ in range(args.count):
                    bus.publish_raw(KEY, corrupt(codec.encode(good), rng, "huge")[1])
                    time.sleep(0.05)
                results = [json.loads(s.stdout.readline()) for s in subs]
                router_after = rss_mb(router.pid)
                lines.append(f"batch {batch + 1}: {args.count} payloads of {1 << 20} bytes of padding on {KEY}; "
                             "RSS before -> after (MB):")
                lines.append(f"  router     {router_before:7.1f} -> {router_after:7.1f}  ({router_after - router_before:+.1f})")
                lines += [f"  {r['mode']:10s} {r['before_mb']:7.1f} -> {r['after_mb']:7.1f}  "
                          f"({r['after_mb'] - r['before_mb']:+.1f}), received {r['received']}, "
                          f"rejected {r['rejected'] or 'none'}" for r in results]
        for s in subs:
            s.stdin.close()
    finally:
        for proc in started:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
