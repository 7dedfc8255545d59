"""The planner's and the searches' logic against a fake imagination with an analytic fitness, as
evosax tests every algorithm on a cheap problem: no physics in the imagination, no MJX compile."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_imagine as mi
from mjx_imagine import constants
from mjx_imagine.planning import search
from mjx_imagine.planning.cycle import cycle_keys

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


@functools.cache
def jitted(name):
    """A search's init, ask and tell, each compiled once for the module (they are pure)."""
    s = search.make(name)
    return jax.jit(s.init, static_argnums=1), jax.jit(s.ask), jax.jit(s.tell)


def run_search(name, generations=20, population=16, seed=0):
    """A search on the analytic problem in a Python loop -> (best fitness per generation, asked
    rates, final state)."""
    init, ask, tell = jitted(name)
    k_init, keys = cycle_keys(jax.random.key(seed), generations)
    state = init(k_init, population)
    history, asked = [], []
    for k in keys:
        k_ask, k_tell = jax.random.split(k)
        rates, state = ask(k_ask, state)
        asked.append(np.asarray(rates))
        state = tell(k_tell, rates, jnp.asarray(analytic(rates), jnp.float32), state)
        history.append(float(state.best_fitness))
    return np.array(history), np.array(asked), state


@pytest.mark.parametrize("name", sorted(search.SEARCHES))
def test_every_search_keeps_its_best_and_its_bounds(name):
    history, asked, state = run_search(name)
    assert np.all(np.diff(history) >= 0)  # elitism: the best so far never gets worse
    assert np.all(np.abs(asked) <= constants.RATE_LIMIT + 1e-6)
    assert history[-1] == pytest.approx(float(analytic(np.asarray(state.best_rates))), rel=1e-5)
    assert history[-1] > history[0]


def test_pso_beats_uniform_random_on_a_smooth_problem():
    """Over five seeds PSO ends nearer the optimum than uniform random search. (The paper's DE does
    not: its trial r1 + round(beta (r2 - r3)) moves in whole rad/s, too coarse near an optimum, and
    in the paper's Table I neither search beats random significantly.)"""
    ours = np.mean([run_search("pso", seed=s)[0][-1] for s in range(5)])
    theirs = np.mean([run_search("random", seed=s)[0][-1] for s in range(5)])
    assert ours > theirs


@pytest.mark.parametrize("name", sorted(search.SEARCHES))
def test_a_search_runs_alike_in_a_loop_and_in_lax_scan(name):
    s = search.make(name)
    k_init, keys = cycle_keys(jax.random.key(1), 6)

    def generation(state, k):
        k_ask, k_tell = jax.random.split(k)
        rates, state = s.ask(k_ask, state)
        fitness = -jnp.sum((rates - jnp.asarray(TARGET, rates.dtype)) ** 2, axis=-1)
        return s.tell(k_tell, rates, fitness, state), state.best_fitness

    scanned, _ = jax.jit(lambda state: jax.lax.scan(generation, state, keys))(s.init(k_init, 16))
    looped = run_search(name, generations=6, population=16, seed=1)[2]
    np.testing.assert_allclose(np.asarray(scanned.best_rates), np.asarray(looped.best_rates), rtol=1e-6)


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
