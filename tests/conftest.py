"""Shared fixtures: small models built in code, and the location of the shared benchmarks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from layers.pomdp.model import Pomdp

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
BENCHMARKS = SHARED / "pomdp-benchmarks"


def tiger_model(discount: float = 0.95) -> Pomdp:
    """The tiger problem (Kaelbling, Littman, Cassandra 1998): listening is 85% accurate."""
    half = np.full((2, 2), 0.5)
    T = np.stack([np.eye(2), half, half])
    Z = np.stack([np.array([[0.85, 0.15], [0.15, 0.85]]), half, half])
    R = np.array([[-1.0, -1.0], [-100.0, 10.0], [10.0, -100.0]])
    return Pomdp(
        states=("tiger-left", "tiger-right"),
        actions=("listen", "open-left", "open-right"),
        observations=("tiger-left", "tiger-right"),
        T=T, Z=Z, R=R, discount=discount, initial=np.array([0.5, 0.5]), name="tiger",
    )


@pytest.fixture
def tiger() -> Pomdp:
    return tiger_model()


@pytest.fixture
def benchmarks() -> Path:
    if not BENCHMARKS.is_dir():
        pytest.skip(f"shared benchmarks not found at {BENCHMARKS} (they are not shipped with the project)")
    return BENCHMARKS
