"""The planner's logic (plan_cycle and the episode loop) against a fake imagination with an
analytic fitness: no physics in the imagination, no MJX compile. The searches alone, on a toy
problem, are tests/test_search.py's."""

import jax
import numpy as np
import pytest

import mjx_imagine as mi

TARGET = np.array([3.0, -2.0, 5.0, -4.0])  # the rates the fake world rewards most


def analytic(rates):
    """Fitness of (p, 4) rates: highest (0) at TARGET."""
    return -np.sum((np.asarray(rates) - TARGET) ** 2, axis=-1)


class FakeImagination:
    """What plan_cycle and the episode loop ask of an imagination, with no physics behind it."""

    backend, device, devices = "cpu", "fake", 1

    def __init__(self):
        self.calls = []  # population size of every imagine call

    def imagine(self, state, rates, record=False):
        rates = np.asarray(rates, np.float64)
        self.calls.append(len(rates))
        fitness = analytic(rates)
        n = len(rates)
        return mi.Imagined(fitness, fitness, np.zeros((n, 3)), np.zeros(n, bool), None)


def test_plan_cycle_returns_the_fittest_it_imagined():
    fake = FakeImagination()
    state = mi.capture(mi.start(mi.real_world(mi.generate_terrain("flat", 0, length=3.0))))
    cycle = mi.plan_cycle(fake, state, jax.random.key(0), "pso", 5, 12)
    assert fake.calls == [12] * 5  # one imagination call per generation, the whole population
    assert cycle.fitness == pytest.approx(float(analytic(cycle.rates[None])[0]), rel=1e-5)
    assert cycle.fitness == pytest.approx(cycle.history[-1]) and np.all(np.diff(cycle.history) >= 0)
    assert cycle.fitness >= analytic(cycle.first_rates).max() - 1e-4


def test_plan_cycle_reports_each_generation_and_plans_the_same():
    fake = FakeImagination()
    state = mi.capture(mi.start(mi.real_world(mi.generate_terrain("flat", 0, length=3.0))))
    done = []
    cycle = mi.plan_cycle(fake, state, jax.random.key(0), "de", 3, 8,
                          on_generation=lambda i, g: done.append((i, g, len(fake.calls))))
    assert done == [(1, 3, 1), (2, 3, 2), (3, 3, 3)]  # after each generation's imagining
    same = mi.plan_cycle(FakeImagination(), state, jax.random.key(0), "de", 3, 8)
    assert np.array_equal(cycle.rates, same.rates) and cycle.fitness == same.fitness


def test_seeded_rates_enter_the_first_generation():
    fake = FakeImagination()
    state = mi.capture(mi.start(mi.real_world(mi.generate_terrain("flat", 0, length=3.0))))
    cycle = mi.plan_cycle(fake, state, jax.random.key(0), "random", 1, 6, seeds=TARGET[None])
    np.testing.assert_allclose(cycle.first_rates[0], TARGET, atol=1e-6)
    np.testing.assert_allclose(cycle.rates, TARGET, atol=1e-6)  # the optimum, seeded, wins


def test_an_episode_executes_the_fittest_imagined_rates():
    """Each planned real move carries the rates and the imagined dx that the fake imagination
    rated best; the episode's bookkeeping (time, moves, record) runs on it unchanged."""
    fake = FakeImagination()
    t = mi.generate_terrain("flat", 0, length=3.0)
    record = mi.run_episode(t, mi.PlanConfig(algo="de", generations=3, population=8, backend="cpu",
                                             max_seconds=4.0), imagination=fake)
    planned = [m for m in record["moves"] if m["kind"] == "plan"]
    assert len(record["moves"]) == 4 and planned and len(fake.calls) == 3 * len(planned)
    for m in planned:
        assert m["imagined_dx"] == pytest.approx(float(analytic(np.array(m["rates"])[None])[0]), abs=1e-4)
