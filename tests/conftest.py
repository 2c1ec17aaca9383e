"""Shared fixtures and Hypothesis strategies: random robots and states of plausible size."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st

from bipedsym import Params, Terrain, simulate

# CI draws the same examples on every run (a failure there can be replayed anywhere); a developer's
# runs keep exploring new ones. The examples database stays out of the repository.
settings.register_profile("ci", derandomize=True, database=None)
settings.register_profile("dev", database=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


@pytest.fixture
def p() -> Params:
    return Params()


@st.composite
def robots(draw, inertias: bool = True) -> Params:
    """Random valid robots: lengths 0.1-1 m, masses 0.5-50 kg, COMs on their links."""
    length = st.floats(0.1, 1.0)
    mass = st.floats(0.5, 50.0)
    frac = st.floats(0.05, 1.0)
    l0, l1, l2 = draw(length), draw(length), draw(length)
    values = dict(l0=l0, l1=l1, l2=l2, m0=draw(mass), m1=draw(mass), m2=draw(mass),
                  r0=draw(frac) * l0, r1=draw(frac) * l1, r2=draw(frac) * l2, g=draw(st.floats(0.0, 20.0)))
    if inertias:
        values.update(I0=draw(st.floats(0.0, 2.0)), I1=draw(st.floats(0.0, 1.0)), I2=draw(st.floats(0.0, 1.0)))
    return Params(**values)


def states(seed: int, n: int, speed: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """n random states (q, qd): any angles, velocities of `speed` scale."""
    rng = np.random.default_rng(seed)
    q = np.concatenate([rng.normal(0, 1, (n, 2)) + [0, 1.3], rng.uniform(-np.pi, np.pi, (n, 5))], axis=1)
    return q, rng.normal(0, speed, (n, 7))


@pytest.fixture(scope="session")
def flat_walk() -> dict[str, np.ndarray]:
    """3 s of the walking controller on flat ground, as a plain mapping (what np.load gives): t, q,
    qd, M, F, contact, terrain."""
    from bipedsym.control.walking import WalkingController, start_state

    p, terrain = Params(), Terrain.flat()
    q0, qd0 = start_state(p, terrain)
    traj = simulate(p, terrain, WalkingController(p, terrain), q0, qd0, 3.0)
    return {**{k: getattr(traj, k) for k in ("t", "q", "qd", "M", "F", "contact", "command")},
            "terrain": terrain.points}
