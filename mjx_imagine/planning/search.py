"""The searches over motor rates: uniform random, the paper's modified DE (Algorithm 2) and its modified
PSO (Algorithm 3), behind one protocol.

Each factory returns a `Search` of pure, jit-able functions over a small pytree state, key first:

    state = search.init(key, population)          # once per planning cycle
    rates, state = search.ask(key, state)         # (p, nu) rates for the next generation
    state = search.tell(key, rates, fitness, state)

`state.best_rates` / `state.best_fitness` hold the fittest candidate seen in this planning cycle: the
winner the real robot executes. Fitness is never carried from one planning cycle to the next (it
would be stale once the real robot has moved), so `init` starts each cycle afresh.

Rates lie within the robot's Bounds (its actuators' ctrlrange, robot.py): the tumblebot's four
motors in [-6, 6] rad/s by default.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from mjx_imagine.robot import Bounds

RR = 0.1  # probability that a robot is re-initialised with fresh random rates (DE and PSO)


TUMBLEBOT = Bounds()  # the tumblebot's four motors in [-6, 6] rad/s


class Search(NamedTuple):
    init: Callable[..., Any]
    ask: Callable[..., Any]
    tell: Callable[..., Any]


def uniform_rates(key, population: int, bounds: Bounds = TUMBLEBOT):
    """(p, motors) rates uniform within the bounds ([-6, 6] for the tumblebot)."""
    low, high = bounds.arrays()
    return jax.random.uniform(key, (population, bounds.motors), minval=low, maxval=high)


def _best(rates, fitness, best_rates, best_fitness):
    i = jnp.argmax(fitness)
    better = fitness[i] > best_fitness
    return jnp.where(better, rates[i], best_rates), jnp.where(better, fitness[i], best_fitness)


# ------------------------------------------------------------------------------------------------
# Uniform random


class RandomState(NamedTuple):
    population: jax.Array  # (p, 4) the generation last asked
    best_rates: jax.Array  # (4,)
    best_fitness: jax.Array  # ()
    generation: jax.Array  # () generations told so far


def _init_state(key, population: int, bounds: Bounds):
    return uniform_rates(key, population, bounds), jnp.zeros(bounds.motors), jnp.array(-jnp.inf), jnp.array(0)


def random_search(bounds: Bounds = TUMBLEBOT) -> Search:
    """Every generation draws p fresh uniform rate vectors; the best over all generations wins."""

    def init(key, population: int) -> RandomState:
        return RandomState(*_init_state(key, population, bounds))

    def ask(key, state: RandomState):
        # The first generation is init's draw (so seeded candidates are imagined), later ones fresh.
        rates = jnp.where(state.generation == 0, state.population,
                          uniform_rates(key, state.population.shape[0], bounds))
        return rates, state._replace(population=rates)

    def tell(key, rates, fitness, state: RandomState) -> RandomState:
        best_rates, best_fitness = _best(rates, fitness, state.best_rates, state.best_fitness)
        return state._replace(population=rates, best_rates=best_rates, best_fitness=best_fitness,
                              generation=state.generation + 1)

    return Search(init, ask, tell)


# ------------------------------------------------------------------------------------------------
# Modified Differential Evolution (Algorithm 2)


class DEState(NamedTuple):
    population: jax.Array  # (p, 4) rates of the current generation
    fitness: jax.Array  # (p,) their fitness (-inf before the first tell)
    best_rates: jax.Array
    best_fitness: jax.Array
    generation: jax.Array


# Populations up to this draw DE's partners as the paper's runs and the reference runs were drawn (a
# permutation a robot, jax.random.choice without replacement: p x p, 0.22 s a generation at
# p = 1,024 on a 2-core CPU, 6.9 s at 4,096, 112 GiB at 65,536); larger ones in O(p). Both draw
# every ordered triple of distinct partners alike; only the random stream differs.
PERMUTATION_DRAW_MAX = 256


def _partners(key, population: int):
    """(p, 3) indices of three distinct robots other than robot i, for every i: offsets from i among
    1..p-1 without replacement, so none equals i. With p < 4 there are not three others and partners
    repeat (a degenerate population the paper never uses)."""
    p = population
    if p <= PERMUTATION_DRAW_MAX:
        keys = jax.random.split(key, p)
        if p >= 4:
            offsets = jax.vmap(lambda k: jax.random.choice(k, p - 1, (3,), replace=False))(keys) + 1
        else:
            offsets = jax.vmap(lambda k: jax.random.randint(k, (3,), 1, max(p, 2)))(keys)
        return (jnp.arange(p)[:, None] + offsets) % p
    # One after another: the second among the p - 2 offsets the first left (skipping it), the third
    # among the p - 3 past both.
    k1, k2, k3 = jax.random.split(key, 3)
    a = jax.random.randint(k1, (p,), 0, p - 1)
    b = jax.random.randint(k2, (p,), 0, p - 2)
    b = b + (b >= a)
    c = jax.random.randint(k3, (p,), 0, p - 3)
    lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
    c = c + (c >= lo)
    c = c + (c >= hi)
    return (jnp.arange(p)[:, None] + 1 + jnp.stack([a, b, c], axis=1)) % p


def differential_evolution(bounds: Bounds = TUMBLEBOT, rr: float = RR, cr: float = 0.3, beta: float = 2.0,
                           r_beta: float = 1.0 / 40.0) -> Search:
    """The paper's modified DE, one synchronous step per generation, vectorised over the robots."""

    def init(key, population: int) -> DEState:
        rates, best_rates, best_fitness, gen = _init_state(key, population, bounds)
        return DEState(rates, jnp.full(population, -jnp.inf), best_rates, best_fitness, gen)

    def ask(key, state: DEState):
        # The first generation is the uniform population drawn by init.
        return jax.lax.cond(state.generation == 0, lambda: (state.population, state),
                            lambda: _evolve(key, state))

    def _evolve(key, state: DEState):
        pop, fit = state.population, state.fitness
        p = pop.shape[0]
        k_rand, k_reset, k_pick, k_cross = jax.random.split(key, 4)
        fittest = jnp.argmax(fit)
        # beta_v falls by r_beta after each robot (all but I_F, which Step 4 skips) while > r_beta.
        order = jnp.arange(p) - (jnp.arange(p) > fittest)
        decrements = jnp.minimum(order, jnp.ceil((beta - r_beta) / r_beta - 1e-9))
        beta_v = beta - decrements * r_beta
        r = _partners(k_pick, p)
        r1, r2, r3 = pop[r[:, 0]], pop[r[:, 1]], pop[r[:, 2]]
        trial = r1 + jnp.round(beta_v[:, None] * (r2 - r3))
        crossed = jax.random.uniform(k_cross, (p,)) <= cr
        in_bounds = bounds.inside(trial)
        # Step 9: a trial that leaves [-6, 6] (the robot's bounds) is dropped and r_p kept.
        evolved = jnp.where((crossed & in_bounds)[:, None], trial, pop)
        # Step 7 as printed ("random(0,1) > rr") would randomise 90% of robots; the text says 10%,
        # so a robot is re-initialised when random(0,1) < rr.
        reset = jax.random.uniform(k_reset, (p,)) < rr
        new = jnp.where(reset[:, None], uniform_rates(k_rand, p, bounds), evolved)
        # Elitism: the fittest robot I_F keeps its rates unchanged.
        new = new.at[fittest].set(pop[fittest])
        return new, state._replace(population=new)

    def tell(key, rates, fitness, state: DEState) -> DEState:
        best_rates, best_fitness = _best(rates, fitness, state.best_rates, state.best_fitness)
        return DEState(rates, fitness, best_rates, best_fitness, state.generation + 1)

    return Search(init, ask, tell)


# ------------------------------------------------------------------------------------------------
# Modified Particle Swarm Optimisation (Algorithm 3)


class PSOState(NamedTuple):
    population: jax.Array  # (p, 4) current rates r_p
    fitness: jax.Array  # (p,) I_f(t) of the current rates
    velocity: jax.Array  # (p, 4) v_p, zero at the start of each planning cycle
    personal_best: jax.Array  # (p, 4) b_p, zero at the start of each planning cycle
    personal_fitness: jax.Array  # (p,) I_f(t-1): the fitness b_p achieved
    best_rates: jax.Array
    best_fitness: jax.Array
    generation: jax.Array


def particle_swarm(bounds: Bounds = TUMBLEBOT, rr: float = RR, c1: float = 1.0, c2: float = 2.0,
                   max_velocity: float | None = None) -> Search:
    """The paper's modified PSO. Velocities are clamped to [-max_velocity, max_velocity] (the paper
    clamps without a value; half the rate range, the default, lets a particle cross it in two
    generations)."""
    if max_velocity is None:
        max_velocity = bounds.half_range

    def init(key, population: int) -> PSOState:
        rates, best_rates, best_fitness, gen = _init_state(key, population, bounds)
        zeros = jnp.zeros_like(rates)
        # Personal best fitness starts at -inf, so the first evaluation always becomes b_p.
        return PSOState(rates, jnp.full(population, -jnp.inf), zeros, zeros,
                        jnp.full(population, -jnp.inf), best_rates, best_fitness, gen)

    def ask(key, state: PSOState):
        return jax.lax.cond(state.generation == 0, lambda: (state.population, state),
                            lambda: _move(key, state))

    def _move(key, s: PSOState):
        p = s.population.shape[0]
        k_reset, k_rand, k1, k2 = jax.random.split(key, 4)
        fittest = jnp.argmax(s.fitness)
        r_F = s.population[fittest]
        C = c1 * jax.random.uniform(k1, (p, 1)) * (s.personal_best - s.population)
        S = c2 * jax.random.uniform(k2, (p, 1)) * (r_F - s.population)
        v = jnp.clip(s.velocity + C + S, -max_velocity, max_velocity)
        moved = bounds.clip(s.population + v)
        # As in DE, the text's 10% (not the printed "> rr", 90%) of robots are re-initialised.
        reset = jax.random.uniform(k_reset, (p,)) < rr
        keep = reset[:, None]
        rates = jnp.where(keep, uniform_rates(k_rand, p, bounds), moved)
        velocity = jnp.where(keep, s.velocity, v)
        # I_F is skipped by Step 4: its rates and velocity stay as they are.
        rates = rates.at[fittest].set(s.population[fittest])
        velocity = velocity.at[fittest].set(s.velocity[fittest])
        return rates, s._replace(population=rates, velocity=velocity)

    def tell(key, rates, fitness, s: PSOState) -> PSOState:
        # Step 7: b_p and I_f(t-1) follow a robot's improvement.
        improved = fitness > s.personal_fitness
        personal_best = jnp.where(improved[:, None], rates, s.personal_best)
        personal_fitness = jnp.where(improved, fitness, s.personal_fitness)
        best_rates, best_fitness = _best(rates, fitness, s.best_rates, s.best_fitness)
        return PSOState(rates, fitness, s.velocity, personal_best, personal_fitness, best_rates,
                        best_fitness, s.generation + 1)

    return Search(init, ask, tell)


def seed(state, seeds, mask, bounds: Bounds = TUMBLEBOT):
    """Puts known rate vectors into the first generation: rows where mask (p,) is true take seeds
    (p, motors). Fixed shapes, so seeding never recompiles a jitted planning cycle."""
    seeded = jnp.where(mask[:, None], bounds.clip(seeds), state.population)
    return state._replace(population=seeded.astype(state.population.dtype))


SEARCHES: dict[str, Callable[[], Search]] = {
    "random": random_search,
    "de": differential_evolution,
    "pso": particle_swarm,
}


def make(name: str, bounds: Bounds = TUMBLEBOT) -> Search:
    """The search `name` over rates within `bounds`."""
    if name not in SEARCHES:
        raise ValueError(f"unknown algo {name!r} (choose from {', '.join(SEARCHES)})")
    return SEARCHES[name](bounds)


def jitted(s: Search) -> Search:
    """`s` with init, ask and tell each jitted (init's population static), for a search driven from
    a Python loop. Make it once per search and keep it: each call wraps afresh, and compiles again."""
    return Search(jax.jit(s.init, static_argnums=1), jax.jit(s.ask), jax.jit(s.tell))
