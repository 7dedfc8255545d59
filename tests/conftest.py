"""Shared fixtures: small terrains and one imagination per backend, built (and for mjx, compiled)
once per test module."""

import collections

import jax
import numpy as np
import pytest

from mjx_imagine import terrain, world
from mjx_imagine.config import IMAGINED
from mjx_imagine.terrain import Obstacle, Terrain


@pytest.fixture(scope="session")
def flat():
    return terrain.generate("flat", 0, length=3.0)


@pytest.fixture(scope="session")
def obstacle():
    """A box and a sphere right in front of the robot: its limbs hit them within the first second."""
    return Terrain("rectangles", 0, 3.0, (Obstacle("box", 0.55, 0.12, (0.12, 0.12)),
                                          Obstacle("sphere", -0.6, 0.0, (0.2,))), name="obstacle")


@pytest.fixture(scope="session")
def trap():
    """Walls on both sides, too tall to climb: the robot cannot get anywhere."""
    return Terrain("rectangles", 0, 3.0, (Obstacle("box", -0.55, 1.0, (0.1, 1.0)),
                                          Obstacle("box", 0.55, 1.0, (0.1, 1.0))), name="trap")


def start_state(t, physics=IMAGINED):
    model = world.imagination_model(t, physics)
    return world.capture(world.start(model))


@pytest.fixture(scope="session")
def rates64():
    return np.random.default_rng(0).uniform(-6, 6, (64, 4))


def primitives(fn, *args) -> collections.Counter:
    """How often each primitive occurs in fn's jaxpr, nested jaxprs (loops, conditionals, calls)
    included."""
    counts = collections.Counter()

    def walk(jaxpr):
        for eqn in jaxpr.eqns:
            counts[eqn.primitive.name] += 1
            for p in eqn.params.values():
                for sub in p if isinstance(p, tuple) else (p,):
                    if hasattr(sub, "jaxpr"):
                        walk(sub.jaxpr)
                    elif hasattr(sub, "eqns"):
                        walk(sub)
    walk(jax.make_jaxpr(fn)(*args).jaxpr)
    return counts
