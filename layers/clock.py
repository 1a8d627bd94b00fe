"""Simulated time's one period: the 20 Hz tick (DESIGN.md, "Time").

The simulator ticks at :data:`TICK_HZ` and publishes ``{ns}/clock`` each tick; the measurements
come at that rate, the filter predicts and publishes a belief per tick, and a replay that has
no recorded clock makes one at that period. Time is integer nanoseconds, as in MCAP.
"""

TICK_HZ = 20
TICK_NS = 1_000_000_000 // TICK_HZ
TICK_S = 1.0 / TICK_HZ
