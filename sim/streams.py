"""The simulated world's random streams: one per source of randomness, all from the run's seed.

What the people do must not depend on what the robot does (except where they answer it), so
that every controller meets the same people for the same seed. Each source therefore draws from
its own generator, seeded by ``(seed, stream, *index)`` (numpy's SeedSequence entropy tuples
give independent streams):

============ ====================================================================================
stream       what draws from it
============ ====================================================================================
speech       the speech recogniser (``sim.recognizer_node``)
activity     the activity recogniser
people       person ``k``'s plan: arrival gap, intent and its changes, natural stay, wave (index k)
answers      person ``k``'s answers to the robot: whether, what, pointing, patience (index k)
ambient      background noise and occlusion (``sim.ambient``)
sensors      the robot's own sensors and the physics: floor friction, odometry, landmarks, wrench,
             cup perception, the EKF's initial error
voices       person ``k``'s voice for the sphinx speech backend (``sim.sphinx_node``; index k)
============ ====================================================================================
"""

from __future__ import annotations

import numpy as np

STREAMS = {"speech": 1, "activity": 2, "people": 3, "answers": 4, "ambient": 5, "sensors": 6, "voices": 7}


def rng_for(seed: int, stream: str, *index: int) -> np.random.Generator:
    """The generator of ``stream`` (a name of :data:`STREAMS`) for run ``seed`` (and ``index``)."""
    if stream not in STREAMS:
        raise ValueError(f"unknown random stream '{stream}'; expected one of {list(STREAMS)}")
    return np.random.default_rng((int(seed), STREAMS[stream], *(int(i) for i in index)))
