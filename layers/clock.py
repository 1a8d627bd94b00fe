"""Simulated time's one period: the 20 Hz tick (DESIGN.md, "Time").

The simulator ticks at :data:`TICK_HZ` and publishes ``{ns}/clock`` each tick; the measurements
come at that rate, the filter predicts and publishes a belief per tick, and a replay that has
no recorded clock makes one at that period. Time is integer nanoseconds, as in MCAP.
"""

TICK_HZ = 20
TICK_NS = 1_000_000_000 // TICK_HZ
TICK_S = 1.0 / TICK_HZ

REAL_TIME = 1.0
"""The one rate at which the simulator runs free, as the robot does (DESIGN.md, "Time")."""


def lockstep(rate: float | None) -> bool:
    """Whether the simulator at ``rate`` (simulated seconds per wall second; None or 0, as a
    :class:`~layers.transport.messages.Clock` says it: as fast as possible) waits each tick for
    its consumers' answers to it: at every rate but :data:`REAL_TIME`. ``--rate R`` means "at
    most R times real time": a run at any rate is then the run at ``--rate max``, only slower.
    At real time the world does not wait for the robot's software, so neither does the simulator."""
    return rate is None or rate != REAL_TIME
