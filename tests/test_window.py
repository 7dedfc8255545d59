"""Obstacle windowing (mjx backend): the windowed imagination agrees with the full course, and moving
the window recompiles nothing."""

import jax
import numpy as np
import pytest

from mjx_imagine import terrain, world
from mjx_imagine.imagination import imagine, window
from mjx_imagine.planning.cycle import plan_cycle, plan_cycle_mjx

# The same geoms in the same places, the rest parked far away: only the order of contacts in the
# float32 solve differs. Over one second, contact-rich motion amplifies that rounding, so most
# candidates agree to FITNESS_ATOL and all rank alike.
FITNESS_ATOL = 5e-3  # m
AGREEING = 0.9  # fraction of candidates within FITNESS_ATOL
P = 16


@pytest.fixture(scope="module")
def course():
    return terrain.generate("rectangles", 4, length=12.0, count=30)


def dropped_at(course, x):
    """A settled robot dropped among the obstacles at x."""
    model = world.imagination_model(course)
    return world.capture(world.start(model, x, world.drop_lift(course, x) + 0.3))


@pytest.fixture(scope="module")
def both(course):
    return (imagine.Imagination(course, backend="mjx", window=None),
            imagine.Imagination(course, backend="mjx", window=window.HALF_WIDTH))


@pytest.mark.parametrize("x", [3.0, 7.5])
def test_window_matches_full_course(course, both, x):
    full, win = both
    s = dropped_at(course, x)
    rates = np.random.default_rng(int(x)).uniform(-6, 6, (P, 4))
    a, b = full.imagine(s, rates), win.imagine(s, rates)
    # The window is wide enough: no candidate's chassis leaves it in one second.
    assert np.abs(a.dx).max() < window.MAX_SECOND_TRAVEL
    close = np.abs(a.fitness - b.fitness) < FITNESS_ATOL
    assert close.mean() >= AGREEING, np.abs(a.fitness - b.fitness)
    # ... and the obstacles matter here: a flat imagination would disagree.
    flat = imagine.Imagination(terrain.generate("flat", 0, length=12.0), backend="cpu")
    assert np.abs(flat.imagine(s, rates).fitness - a.fitness).max() > 0.05


def test_window_is_smaller_than_the_course(course, both):
    slots = window.slots_for(course)
    assert sum(slots) < len(course.obstacles)
    assert both[1].model.ngeom < both[0].model.ngeom
    assert window.slots_for(terrain.generate("rectangles", 5)) == window.SLOTS["rectangles"]
    with pytest.raises(ValueError, match="mjx"):
        imagine.Imagination(course, backend="cpu", window=2.0)


def test_moving_the_window_does_not_recompile(course, both):
    _, im = both
    key = jax.random.key(0)
    plan_cycle(im, dropped_at(course, 1.0), key, "random", 1, P)
    before = plan_cycle_mjx._cache_size()
    for x in (2.5, 4.0, 9.0):
        s = dropped_at(course, x)
        c = plan_cycle(im, s, key, "random", 1, P)
        assert im.window_centre == pytest.approx(s.qpos[0] + im.offset[0])
        assert np.isfinite(c.fitness)
    assert plan_cycle_mjx._cache_size() == before
