"""One planning cycle: g generations of p imagined robots from one real state, the fittest kept.

On the mjx and warp backends the whole cycle is one jitted program over the rollout kernel, on the
fused backend on a GPU one jitted program of g launches of the fused kernel (plan_cycle_fused); on
the cpu backend, and the fused backend on Warp's CPU device (its launches then run on the host's
threads), each generation is one call of the imagination. All draw the same keys in the same order
(cycle_keys), so a search behaves alike on every backend.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_imagine import constants, world
from mjx_imagine import robot as robots
from mjx_imagine.config import StepOptions
from mjx_imagine.imagination import kernel
from mjx_imagine.imagination.imagine import Imagination, clip_rates
from mjx_imagine.planning import search
from mjx_imagine.robot import Bounds
from mjx_imagine.task import FORWARD, Task


class Cycle(NamedTuple):
    """One planning cycle's outcome."""

    rates: np.ndarray  # (nu,) the fittest rates I_F
    fitness: float  # their imagined fitness (the forward task's: their imagined dx)
    history: np.ndarray  # (g,) best fitness after each generation
    last_rates: np.ndarray  # (p, nu) the final generation (for drawing the imagined population)
    first_rates: np.ndarray  # (p, nu) the first generation (seeded candidates included)
    first_fitness: np.ndarray  # (p,) its fitness


def cycle_keys(key, generations: int):
    """The key schedule of one cycle: (the search's init key, one key per generation); each
    generation's key splits into (ask, tell)."""
    k_init, key = jax.random.split(key)
    return k_init, jax.random.split(key, generations)


@functools.partial(jax.jit, static_argnames=("algo", "generations", "population", "steps_per_frame",
                                             "options", "sharding", "bounds", "task"))
def plan_cycle_mjx(mx, d0, key, seeds, mask, algo: str, generations: int, population: int,
                   steps_per_frame: int, options: StepOptions, sharding=None, bounds: Bounds = search.TUMBLEBOT,
                   task: Task = FORWARD):
    """All g generations of one planning cycle as one jitted function on the mjx backend; with a
    sharding, each generation's rollout is split over the devices (the search's ask/tell run on the
    same arrays unchanged). bounds: the robot's rates; task: what the fitness scores."""
    s = search.make(algo, bounds)
    k_init, keys = cycle_keys(key, generations)
    state = search.seed(s.init(k_init, population), seeds, mask, bounds)

    def generation(state, k):
        k_ask, k_tell = jax.random.split(k)
        rates, state = s.ask(k_ask, state)
        fitness = kernel.population(mx, d0, rates, steps_per_frame, options, False, sharding, task).fitness
        state = s.tell(k_tell, rates, fitness, state)
        return state, (state.best_fitness, rates, fitness)

    state, (history, rates, fitness) = jax.lax.scan(generation, state, keys)
    return state.best_rates, state.best_fitness, history, state.population, rates[0], fitness[0]


@functools.partial(jax.jit, static_argnames=("population_fn", "algo", "generations", "population",
                                             "steps_per_frame", "bounds", "task"))
def plan_cycle_fused(population_fn, args, key, seeds, mask, algo: str, generations: int, population: int,
                     steps_per_frame: int, bounds: Bounds = search.TUMBLEBOT, task: Task = FORWARD):
    """All g generations of one planning cycle as one jitted function on the fused backend: each
    generation one launch of the fused kernel (population_fn: Fused.population, args: its arrays)."""
    s = search.make(algo, bounds)
    k_init, keys = cycle_keys(key, generations)
    state = search.seed(s.init(k_init, population), seeds, mask, bounds)
    q0 = args[0]

    def generation(state, k):
        k_ask, k_tell = jax.random.split(k)
        rates, state = s.ask(k_ask, state)
        qpos, code = population_fn(args, rates, steps_per_frame)
        score = jax.vmap(task.score, (None, 0, 0))(q0, qpos - q0, rates)
        fitness = kernel.fitness_of(score, code != 0)
        state = s.tell(k_tell, rates, fitness, state)
        return state, (state.best_fitness, rates, fitness)

    state, (history, rates, fitness) = jax.lax.scan(generation, state, keys)
    return state.best_rates, state.best_fitness, history, state.population, rates[0], fitness[0]


@functools.lru_cache(maxsize=None)
def _jitted(algo: str, bounds: Bounds = search.TUMBLEBOT) -> search.Search:
    # Once per (algo, bounds), so that every planning cycle hits jax's compile cache.
    return search.jitted(search.make(algo, bounds))


def seed_arrays(seeds, population: int, motors: int = constants.N_MOTORS):
    """(p, nu) seeds and (p,) mask from up to p known rate vectors (None or (k, nu))."""
    padded = np.zeros((population, motors), np.float32)
    mask = np.zeros(population, bool)
    if seeds is not None and len(seeds):
        seeds = np.asarray(seeds, np.float32)[:population]
        padded[:len(seeds)], mask[:len(seeds)] = seeds, True
    return jnp.asarray(padded), jnp.asarray(mask)


def plan_cycle(imagination: Imagination, state: world.State, key, algo: str,
               generations: int, population: int, seeds=None, on_generation=None,
               on_imagined=None) -> Cycle:
    """Search g generations of p imagined robots from `state`; returns the fittest.

    seeds: optional (k, nu) rate vectors placed in the first generation (k <= p are used). The
    imagination's robot gives the rates' bounds, its task the fitness.
    on_generation(done, generations): called after each generation on the cpu backend (a progress
    line for long ones); the mjx and warp backends run the cycle as one program and never call it.
    on_imagined(rates (p, nu), Imagined with frames): after each generation where on_generation is
    called (a watch, planning/watch.py); the search is the same with it or without."""
    # An imagination of the library's own carries its robot and task; one without them (a stand-in
    # written against the older protocol) imagines the tumblebot's forward task.
    robot = getattr(imagination, "robot", None) or robots.resolve()
    bounds, task = robot.bounds, getattr(imagination, "task", FORWARD)
    padded, mask = seed_arrays(seeds, population, bounds.motors)
    if imagination.backend in ("mjx", "warp"):
        d0 = imagination.start(state, population)
        key, padded, mask = imagination.place((key, padded, mask))
        out = plan_cycle_mjx(imagination.mx, d0, key, padded, mask, algo, generations, population,
                             imagination.steps_per_frame, imagination.options, imagination.sharding,
                             bounds, task)
        rates, fitness, history, last, first, first_fitness = (np.asarray(a, np.float64) for a in out)
        return Cycle(rates, float(fitness), history, last, first, first_fitness)
    if imagination.backend == "fused" and imagination.fused.on_gpu:  # on Warp's CPU: the host loop's threads
        out = plan_cycle_fused(imagination.fused.population, imagination.fused.arguments(state), key, padded,
                               mask, algo, generations, population, imagination.steps_per_frame,
                               bounds, task)
        rates, fitness, history, last, first, first_fitness = (np.asarray(a, np.float64) for a in out)
        return Cycle(rates, float(fitness), history, last, first, first_fitness)
    init, ask, tell = _jitted(algo, bounds)
    k_init, keys = cycle_keys(key, generations)
    s = search.seed(init(k_init, population), padded, mask, bounds)
    history, first = [], None
    for k in keys:
        k_ask, k_tell = jax.random.split(k)
        rates, s = ask(k_ask, s)
        # float32 rates from JAX can round a hair past 6 when widened; clip to the exact bounds.
        rates_np = clip_rates(rates, robot)
        imagined = imagination.imagine(state, rates_np, record=on_imagined is not None)
        fitness = imagined.fitness
        s = tell(k_tell, rates, jnp.asarray(fitness, jnp.float32), s)
        history.append(float(s.best_fitness))
        first = first or (rates_np, fitness)
        if on_imagined is not None:
            on_imagined(rates_np, imagined)
        if on_generation is not None:
            on_generation(len(history), generations)
    return Cycle(np.asarray(s.best_rates, np.float64), float(s.best_fitness), np.array(history),
                 np.asarray(s.population, np.float64), *first)
