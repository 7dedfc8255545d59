"""The searches through one protocol, on a toy landscape, in a Python loop (jitted, as plan_cycle
drives them on the cpu backend) and inside lax.scan."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_imagine.constants import RATE_LIMIT
from mjx_imagine.planning import search

P, G = 12, 15
TARGET = jnp.array([3.0, -2.0, 1.0, 4.5])


def toy_fitness(rates):
    """A known landscape over the rates: best at TARGET."""
    return -jnp.sum((rates - TARGET) ** 2, axis=1)


def run_loop(s, key, generations=G, population=P):
    """A jitted search (search.jitted) in a Python loop, as plan_cycle drives it on the cpu backend."""
    state = s.init(key, population)
    trace = []
    for k in jax.random.split(key, generations):
        ka, kt = jax.random.split(k)
        rates, state = s.ask(ka, state)
        fitness = toy_fitness(rates)
        trace.append((rates, fitness, state))
        state = s.tell(kt, rates, fitness, state)
    return state, trace


def run_scan(s, key, generations=G, population=P):
    return _scan(s, generations, population)(key)


@functools.lru_cache(maxsize=None)
def _scan(s, generations, population):
    def gen(state, k):
        ka, kt = jax.random.split(k)
        rates, state = s.ask(ka, state)
        fitness = toy_fitness(rates)
        state = s.tell(kt, rates, fitness, state)
        return state, (rates, fitness, state.best_fitness)

    return jax.jit(lambda key: jax.lax.scan(gen, s.init(key, population),
                                            jax.random.split(key, generations)))


# One jitted instance each, made once: jax's compile caches hit across the tests.
SEARCHES = {name: search.jitted(search.make(name)) for name in search.SEARCHES}


@pytest.fixture(params=sorted(search.SEARCHES))
def algo(request):
    return request.param


def test_rates_stay_in_bounds(algo):
    s = SEARCHES[algo]
    for seed in range(3):
        _, trace = run_loop(s, jax.random.key(seed))
        assert all(float(jnp.max(jnp.abs(r))) <= RATE_LIMIT for r, _, _ in trace)
        _, (rates, _, _) = run_scan(s, jax.random.key(seed))
        assert float(jnp.max(jnp.abs(rates))) <= RATE_LIMIT


def test_loop_and_scan_agree(algo):
    s = SEARCHES[algo]
    state, _ = run_loop(s, jax.random.key(5))
    state_scan, _ = run_scan(s, jax.random.key(5))
    np.testing.assert_allclose(state.best_rates, state_scan.best_rates, rtol=1e-6)


def test_best_so_far_never_decreases_and_improves_on_first_generation(algo):
    # A budget of p x g = 12 x 30 evaluations. A lucky first generation can stay unbeaten for one
    # seed, so the improvement is asserted over ten seeds, not one.
    s = SEARCHES[algo]
    improved, first, last = 0, [], []
    for seed in range(10):
        state, (_, fitness, best) = run_scan(s, jax.random.key(seed), generations=2 * G)
        assert np.all(np.diff(np.asarray(best)) >= 0)  # elitism: the best so far never gets worse
        # and the best fitness is the best rates' own
        assert float(best[-1]) == pytest.approx(float(toy_fitness(state.best_rates[None])[0]), rel=1e-5)
        first.append(float(jnp.max(fitness[0])))
        last.append(float(best[-1]))
        improved += last[-1] > first[-1]
    assert improved >= 6, improved
    assert np.mean(last) > np.mean(first) + 5.0


def test_pso_beats_uniform_random_on_a_smooth_problem():
    """Over five seeds PSO ends nearer the optimum than uniform random search. (The paper's DE does
    not: its trial r1 + round(beta (r2 - r3)) moves in whole rad/s, too coarse near an optimum, and
    in the paper's Table I neither search beats random significantly.)"""
    def mean_best(algo):
        return np.mean([float(run_loop(SEARCHES[algo], jax.random.key(seed), 20, 16)[0].best_fitness)
                        for seed in range(5)])

    assert mean_best("pso") > mean_best("random")


def test_de_never_changes_the_fittest():
    s = SEARCHES["de"]
    _, trace = run_loop(s, jax.random.key(1))
    for (rates, fitness, _), (next_rates, _, _) in zip(trace, trace[1:]):
        i = int(jnp.argmax(fitness))
        np.testing.assert_array_equal(next_rates[i], rates[i])


def test_de_trial_is_r1_plus_rounded_difference_or_kept_or_random():
    s = SEARCHES["de"]
    _, trace = run_loop(s, jax.random.key(2), generations=6, population=30)
    kept = trials = changed = 0
    for (rates, _, _), (new, _, _) in zip(trace, trace[1:]):
        rates, new = np.asarray(rates), np.asarray(new)
        same = np.all(new == rates, axis=1)
        kept += same.sum()
        for row in new[~same]:
            changed += 1
            offsets = row[None] - rates  # a DE trial is some r1 plus an integer vector
            trials += np.any(np.all(np.abs(offsets - np.round(offsets)) < 1e-5, axis=1))
    # rr = 0.1 re-initialises; cr = 0.3 tries a trial, dropped when it leaves [-6, 6]; the rest keep r_p.
    assert 0.6 < kept / (kept + changed) < 0.97
    assert trials >= 1 and changed - trials >= 1


@pytest.mark.parametrize("p", [4, 7, 64, search.PERMUTATION_DRAW_MAX + 1, 65_536])
def test_de_partners_are_three_distinct_others(p):
    r = np.asarray(search._partners(jax.random.key(p), p))
    i = np.arange(p)[:, None]
    assert r.shape == (p, 3) and r.min() >= 0 and r.max() < p
    assert (r != i).all() and (r[:, 0] != r[:, 1]).all() and (r[:, 0] != r[:, 2]).all() and (r[:, 1] != r[:, 2]).all()


@pytest.mark.parametrize("above", [False, True])
def test_de_partners_take_every_ordered_triple_alike(above, monkeypatch):
    """At p = 5 a robot has 4 others, so 24 ordered triples of partners: over 2,000 draws each comes
    about 83 times (a chi-square test, 23 degrees of freedom, passes below the 0.1% point's 49.7),
    by the permutation draw and by the O(p) one that populations past PERMUTATION_DRAW_MAX take."""
    from scipy.stats import chisquare

    if above:
        monkeypatch.setattr(search, "PERMUTATION_DRAW_MAX", 4)
    draws = jax.vmap(lambda k: search._partners(k, 5))(jax.random.split(jax.random.key(0), 400))
    offsets = (np.asarray(draws).reshape(-1, 3) - np.tile(np.arange(5), 400)[:, None]) % 5
    _, counts = np.unique(offsets @ np.array([25, 5, 1]), return_counts=True)
    assert len(counts) == 24
    assert chisquare(counts).statistic < 49.7


def test_pso_velocities_stay_clamped():
    s = search.jitted(search.particle_swarm(max_velocity=2.0))
    _, trace = run_loop(s, jax.random.key(3), generations=20)
    for _, _, state in trace:
        assert float(jnp.max(jnp.abs(state.velocity))) <= 2.0


def test_fresh_cycle_forgets_fitness(algo):
    s = SEARCHES[algo]
    state = s.init(jax.random.key(0), P)
    assert float(state.best_fitness) == -np.inf


def test_unknown_algo():
    with pytest.raises(ValueError, match="unknown algo"):
        search.make("cmaes")
