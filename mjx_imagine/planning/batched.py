"""Many episodes advanced together on the mjx backend, every imagined robot of every episode on one
axis; each episode's real world is still stepped by its own C MuJoCo model.

One jitted call (`generation`) is one generation of every planning cycle in progress, whatever its
search, g and p. Each episode keeps its own generation counter: a g = 4 episode moves its real robot
after 4 calls, a g = 30 one after 30, and the calls go on while any episode still plans. Episodes
that share a search and (g, p) form a cohort, whose search states stack on an episode axis (DE and
PSO draw partners within an episode, so populations never mix). Each episode's obstacle window and
start state ride along with its robots as gathered inputs: traced values, no recompile.

Only the robots of episodes in mid-cycle are imagined. The robot axis is compacted to the next of a
few fixed sizes (FLOOR x 4^k, at most every robot of the group), so a handful of programs compile
however the episodes finish. On an accelerator each is compiled on a host thread before it is first
needed (the next size down, as soon as a size is in use), while the device runs the larger calls
(run_batched's compile_ahead says otherwise); a call whose size is still compiling runs on a larger
program that is ready rather than wait.

Episodes are admitted longest-expected first (`priority`), and only while the robots admitted fit a
budget (`admit`, ADMIT robots a device): a grid lasts at least its longest episode's calls, one after
another, so those start first and run at the small-axis cost while the short episodes fill the axis
beside them, instead of every episode starting together and the long ones paying the large-axis cost
of the first calls, then walking alone at the end. Which call an episode starts at changes none of
its keys or draws (each carries its own), so its record does not depend on the schedule beyond what
the axis's size and layout change in XLA's float32 (tests/test_batched.py bounds that).
"""

from __future__ import annotations

import concurrent.futures
import functools
import os
import sys
import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_imagine import constants
from mjx_imagine import robot as robots
from mjx_imagine.config import PlanConfig, StepOptions
from mjx_imagine.imagination import kernel
from mjx_imagine.imagination import window as windowing
from mjx_imagine.imagination.imagine import Imagination
from mjx_imagine.planning import search
from mjx_imagine.planning.cycle import Cycle, cycle_keys, seed_arrays
from mjx_imagine.planning.episode import Episode, Request
from mjx_imagine.robot import Bounds
from mjx_imagine.task import FORWARD, Task
from mjx_imagine.terrain import Terrain

WINDOW_FIELDS = ("geom_pos", "geom_size", "geom_rbound", "geom_aabb")
# The smallest robot axis. Below a few hundred robots a GPU step costs about the same whatever the
# count (it is bound by kernel latency), so smaller axes would only add compilations.
FLOOR = 256
PROGRESS_SECONDS = 10.0
# Robots admitted at once, per device. On the H100 (the grid of 2026-12-21, host work included) a
# call on a 256-robot axis cost 0.12 s and one on 4,096 robots 0.22 to 0.27 s, while every robot of
# the paper's grid at once (8,400) cost 0.33 to 0.9 s a call: 4,096 keeps the long episodes' calls
# cheap and still fits the grid's work inside them (benchmarks/grid_schedule.py --admit).
ADMIT = 4096


class Cohort(NamedTuple):
    """Episodes with the same search and (g, p): static, it shapes the compiled program."""

    algo: str
    generations: int
    population: int
    episodes: int


class Cycles(NamedTuple):
    """The planning cycles of one cohort (leading axis: its E episodes)."""

    search: Any  # the search state, stacked
    keys: jax.Array  # (E, g, ...) key data of each generation's key
    generation: jax.Array  # (E,) generations done in this cycle; g between cycles
    history: jax.Array  # (E, g) best fitness after each generation
    first_rates: jax.Array  # (E, p, nu) the first generation (seeded candidates included)
    first_fitness: jax.Array  # (E, p)


class Begin(NamedTuple):
    """Cycles that start at this call (E,) and what they start from."""

    starting: jax.Array  # (E,) bool
    key: jax.Array  # (E, ...) key data of the episode's planning key
    seeds: jax.Array  # (E, p, nu)
    mask: jax.Array  # (E, p)


def _where(mask, new, old):
    """Per-episode select over pytrees with a leading E axis; keeps old's dtypes (no recompile)."""
    def pick(a, b):
        m = mask.reshape(mask.shape + (1,) * (b.ndim - 1))
        return jnp.where(m, a, b).astype(b.dtype)

    return jax.tree.map(pick, new, old)


def _key_shape():
    return jax.random.key_data(jax.random.key(0)).shape


@functools.partial(jax.jit, static_argnames=("spec", "bounds"))
def idle(spec: tuple[Cohort, ...], bounds: Bounds = search.TUMBLEBOT) -> tuple[Cycles, ...]:
    """Every cohort between cycles (generation = g), with the dtypes `generation` keeps."""
    out = []
    for c in spec:
        s = search.make(c.algo, bounds)
        keys = jax.random.split(jax.random.key(0), c.episodes)
        state = jax.vmap(lambda k: s.init(k, c.population))(keys)
        E, g, p = c.episodes, c.generations, c.population
        cycles = Cycles(state, jnp.zeros((E, g) + _key_shape(), jnp.uint32),
                        jnp.full(E, g, jnp.int32), jnp.zeros((E, g), jnp.float32),
                        jnp.zeros((E, p, bounds.motors), jnp.float32), jnp.zeros((E, p), jnp.float32))
        out.append(jax.tree.map(lambda x: jnp.asarray(x, x.dtype), cycles))  # strong dtypes
    return tuple(out)


def _begin(s: search.Search, c: Cohort, cycles: Cycles, b: Begin, bounds: Bounds) -> Cycles:
    """Starts the cycles flagged in b as plan_cycle_mjx does: the same keys, draws and seeds."""

    def fresh(key_data, seeds, mask):
        k_init, keys = cycle_keys(jax.random.wrap_key_data(key_data), c.generations)
        state = search.seed(s.init(k_init, c.population), seeds, mask, bounds)
        return state, jax.random.key_data(keys)

    state, keys = jax.vmap(fresh)(b.key, b.seeds, b.mask)
    started = cycles._replace(search=state, keys=keys, generation=jnp.zeros_like(cycles.generation))
    return _where(b.starting, started, cycles)


def _rollout_robots(mx, template, starts, fields, owners, rates, steps_per_frame: int, options,
                    task: Task = FORWARD):
    """rates (N, nu) of robots owned by episodes owners (N,): each starts from its episode's state in
    its episode's obstacle window. Returns their fitness (N,)."""

    def one(owner, rate):
        d0 = template.replace(**{k: v[owner] for k, v in starts.items()})
        m = mx.replace(**{k: v[owner] for k, v in fields.items()})
        return kernel.rollout(m, d0, rate, steps_per_frame, options, task=task).fitness

    return jax.vmap(one)(owners, rates)


@functools.partial(jax.jit, static_argnames=("spec", "steps_per_frame", "options", "sharding", "bounds",
                                             "task"))
def generation(mx, template, cycles, begins, starts, fields, robots, owners,
               spec: tuple[Cohort, ...], steps_per_frame: int, options: StepOptions, sharding=None,
               bounds: Bounds = search.TUMBLEBOT, task: Task = FORWARD):
    """One generation of every cycle in progress (after starting those flagged in begins).

    cycles, begins: one per cohort; starts, fields: each episode's start state and obstacle window
    (leading axis: every episode, cohort after cohort); robots (N,): indices into the axis of every
    robot (cohort after cohort, episode after episode), padded with that axis's length; owners (N,):
    their episodes; bounds, task: the robot's rates and the fitness. Returns the cycles after this
    generation."""
    searches = [search.make(c.algo, bounds) for c in spec]
    asked, rates = [], []
    for s, c, cyc, b in zip(searches, spec, cycles, begins):
        cyc = _begin(s, c, cyc, b, bounds)
        g = jnp.minimum(cyc.generation, c.generations - 1)
        key = jax.random.wrap_key_data(cyc.keys[jnp.arange(c.episodes), g])
        split = jax.vmap(jax.random.split)(key)
        k_ask, k_tell = split[:, 0], split[:, 1]
        r, state = jax.vmap(s.ask)(k_ask, cyc.search)
        asked.append((cyc, state, k_tell, g))
        rates.append(r.reshape(-1, bounds.motors))
    rates = jnp.concatenate(rates)
    total = rates.shape[0]
    mine = rates.at[robots].get(mode="fill", fill_value=0.0)
    if sharding is not None:
        mine, owners = (jax.lax.with_sharding_constraint(a, sharding) for a in (mine, owners))
    fitness = _rollout_robots(mx, template, starts, fields, owners, mine, steps_per_frame, options, task)
    fitness = jnp.full(total, constants.WORST_FITNESS, fitness.dtype).at[robots].set(fitness, mode="drop")

    out, offset = [], 0
    for s, c, (cyc, state, k_tell, g) in zip(searches, spec, asked):
        n = c.episodes * c.population
        f = fitness[offset:offset + n].reshape(c.episodes, c.population)
        r = rates[offset:offset + n].reshape(c.episodes, c.population, bounds.motors)
        offset += n
        active = cyc.generation < c.generations
        told = jax.vmap(s.tell)(k_tell, r, f, state)
        first = cyc.generation == 0
        after = Cycles(told, cyc.keys, cyc.generation + 1,
                       cyc.history.at[jnp.arange(c.episodes), g].set(told.best_fitness),
                       _where(first, r, cyc.first_rates), _where(first, f, cyc.first_fitness))
        out.append(_where(active, after, cyc))
    return tuple(out)


def axis_size(live: int, total: int, floor: int = FLOOR, devices: int = 1) -> int:
    """The compacted robot axis for `live` robots out of `total`: floor x 4^k, at most `total`
    rounded up to a multiple of the devices (FLOOR x 4^k is a multiple of any power-of-two device
    count up to 256)."""
    size = floor
    while size < live:
        size *= 4
    return min(size, -(-total // devices) * devices)


def axis_sizes(total: int, floor: int = FLOOR, devices: int = 1) -> list[int]:
    """Every size axis_size can give for up to `total` live robots, largest first."""
    sizes, size = [], floor
    while True:
        sizes.append(axis_size(size, total, floor, devices))
        if size >= total:
            return sorted(set(sizes), reverse=True)
        size *= 4


class Programs:
    """`generation` compiled once per robot-axis size, each size before it is first needed.

    A size first met mid-sweep would otherwise hold up every episode for a whole compilation (about
    20 s on an H100, several times in the paper's grid). The axis mostly shrinks as episodes end, so
    when a size is first used the next size down is compiled on a host thread while the device runs
    the calls at this one. compile(size) returns the program for that size; ahead=False compiles
    each size only when it is needed."""

    def __init__(self, sizes: list[int], compile: Callable[[int], Callable], ahead: bool = True):
        self.sizes, self.ahead = sorted(sizes, reverse=True), ahead
        self._compile = compile
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="compile")
        self._futures: dict[int, concurrent.futures.Future] = {}

    def get(self, size: int) -> Callable:
        """The program for `size` (waits for its compilation), the next size down queued behind it."""
        program = self._submit(size).result()
        smaller = [s for s in self.sizes if s < size]
        if self.ahead and smaller:
            self._submit(smaller[0])
        return program

    def pick(self, size: int) -> tuple[int, Callable]:
        """(size used, program) for a call of `size` robots: its own program if it is ready or no
        larger one is (then it waits for it), else the smallest larger one ready, the call padded to
        it: a call never waits out a compilation while a program that fits sits idle (the H100 grid
        of 2026-12-21 lost about 100 s so, its axis jumping past the size compiled ahead). Without
        `ahead`, as get."""
        own = self._submit(size)
        if self.ahead and not own.done():
            ready = [s for s in self.sizes if s > size and s in self._futures and self._futures[s].done()]
            if ready:
                return min(ready), self._futures[min(ready)].result()
        return size, self.get(size)

    def submitted(self) -> list[int]:
        return list(self._futures)

    def close(self) -> None:
        """Drops a compilation not yet started. One in progress finishes on its thread (XLA cannot
        stop it), and the process's exit waits for it: at most one size the sweep never used."""
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _submit(self, size: int) -> concurrent.futures.Future:
        if size not in self._futures:
            self._futures[size] = self._pool.submit(self._compile, size)
        return self._futures[size]


def priority(configs: list[PlanConfig]) -> list[int]:
    """Episode indices, longest-expected first. An episode takes g + 1 calls a planned move, so g
    orders its length in calls before it runs; at the same g a smaller population plans weaker moves
    and needs more of them (the H100 grid of 2026-12-21: 30x5's DE episodes planned 25 to 43 moves
    where they ended, one over 58). Ties keep the order given."""
    return sorted(range(len(configs)), key=lambda i: (-configs[i].generations, configs[i].population))


def admit(pending: list[int], populations: list[int], running: int, budget: int | None) -> list[int]:
    """Which of `pending` (episode indices in priority order) start now, given `running` robots
    admitted and not yet done: each in turn that fits what the budget leaves (a smaller one behind a
    larger that does not fit takes the room), and the first alone when nothing runs (so an episode
    larger than the budget still runs). budget None: all of them, every episode at once."""
    if budget is None:
        return list(pending)
    if budget < 1:
        raise ValueError(f"the admission budget must be a positive number of robots, got {budget}")
    chosen = []
    for i in pending:
        if running + populations[i] <= budget or (running == 0 and not chosen):
            chosen.append(i)
            running += populations[i]
    return chosen


def _ahead() -> bool:
    """Whether to compile axis sizes ahead: only where the host's cores are idle while the device
    runs a call. On a CPU backend the compilation takes the cores the calls run on (no gain there:
    benchmarks/RESULTS.md)."""
    return jax.default_backend() != "cpu"


def _group_key(config: PlanConfig):
    return config.imagined_physics, config.robot, config.task  # one model and fitness: one robot axis


def run_batched(jobs: list[tuple[Terrain, PlanConfig]],
                progress: Callable[[str], None] | None = None,
                on_record: Callable[[int, dict], None] | None = None,
                devices: int | None = None, floor: int = FLOOR,
                compile_ahead: bool | None = None,
                on_compile: Callable[[int, float], None] | None = None,
                admit_robots: int | None = ADMIT) -> list[dict]:
    """Runs every (terrain, config) episode; returns their records in the order given.

    Episodes with the same imagined physics share one robot axis (see the module docstring).
    on_record(index, record) is called the moment an episode ends (so a sweep can save it at once).
    compile_ahead: whether each robot-axis size is compiled on a host thread before it is first
    needed (Programs); None: on an accelerator only (_ahead). on_compile(size, seconds) is called
    on the compiling thread as each size's program is ready (lowering and XLA's compile).
    admit_robots: robots admitted at once per device (`admit`); None: every episode at once."""
    records: list[dict | None] = [None] * len(jobs)
    for i, record in iter_batched(jobs, progress, devices, floor, compile_ahead, on_compile, admit_robots):
        records[i] = record
        if on_record is not None:
            on_record(i, record)
    return records


def iter_batched(jobs: list[tuple[Terrain, PlanConfig]],
                 progress: Callable[[str], None] | None = None,
                 devices: int | None = None, floor: int = FLOOR,
                 compile_ahead: bool | None = None,
                 on_compile: Callable[[int, float], None] | None = None,
                 admit_robots: int | None = ADMIT):
    """run_batched as a generator: yields (index in jobs, record) the moment each episode ends (what
    a Ray task streams back to its driver, studies/trials/ray_executor.py)."""
    for _, config in jobs:
        if config.calibrate:
            raise ValueError("calibration changes an episode's own model: run it unbatched")
    groups: dict = {}
    for i, (_, config) in enumerate(jobs):
        groups.setdefault(_group_key(config), []).append(i)
    ahead = _ahead() if compile_ahead is None else compile_ahead
    for indices in groups.values():
        for i, record in _run_group([jobs[i] for i in indices], progress, devices, floor, ahead,
                                    on_compile, admit_robots):
            yield indices[i], record


def _run_group(jobs, progress, devices, floor, ahead, on_compile, admit_robots):
    """Yields (index in jobs, record) as each episode ends."""
    with concurrent.futures.ThreadPoolExecutor(min(32, os.cpu_count() or 1)) as movers:
        yield from _run_stacked(jobs, progress, devices, floor, movers, ahead, on_compile, admit_robots)


def _run_stacked(jobs, progress, devices, floor, movers, ahead, on_compile, admit_robots):
    config = jobs[0][1]
    robot = robots.resolve(config.robot)
    half_width = windowing.half_width_for(robot.reach)
    slots = windowing.merge_slots(*(windowing.slots_for(t, half_width) for t, _ in jobs))
    # One imagination (model, template, sharding) for the whole group; each episode its window.
    im = Imagination(jobs[0][0], config.imagined_physics, "mjx", devices=devices,
                     window=half_width, slots=slots, robot=robot, task=config.task)
    windows = [windowing.Window(t, im.model, half_width) for t, _ in jobs]
    episodes = [Episode(t, c) for t, c in jobs]
    stack = _Stack(jobs, im, floor, ahead, on_compile)
    budget = None if admit_robots is None else admit_robots * im.devices
    try:
        yield from _advance(jobs, im, windows, episodes, stack, progress, movers, budget)
    finally:
        stack.programs.close()


def _advance(jobs, im, windows, episodes, stack, progress, movers, budget):
    t_start = t_shown = time.perf_counter()
    calls, reported, previous = 0, set(), None
    wall = [0.0] * len(jobs)  # planning wall of each episode's cycle in progress
    populations = [c.population for _, c in jobs]
    pending, admitted = priority([c for _, c in jobs]), set()
    while True:
        running = sum(populations[i] for i in admitted - reported)
        for i in admit(pending, populations, running, budget):
            pending.remove(i)
            admitted.add(i)
            episodes[i].wall0 = time.perf_counter()  # its wall clock starts with its first call
        for i in sorted(admitted):
            ep = episodes[i]
            if stack.planning[i] or stack.waiting[i]:
                continue
            while not ep.done:  # moves that need no planning (recovery) are executed at once
                request = ep.begin()
                if request is not None:
                    x = float(request.state.qpos[0] + im.offset[0])
                    stack.start(i, request, windows[i].fields(x))
                    break
                ep.finish(None, 0.0)
            if ep.done and i not in reported:
                reported.add(i)
                yield i, ep.record("mjx", f"{im.device} (stacked: {len(episodes)} episodes)",
                                   im.devices)
        planning = [i for i in range(len(jobs)) if stack.planning[i]]
        if not planning and previous is None:
            if not pending:
                return
            continue  # every episode admitted has ended: admit the next
        t0 = time.perf_counter()
        # Dispatched without waiting for it: while the device imagines, the host executes the real
        # moves the previous call's cycles chose (those episodes sit this call out).
        ended = stack.dispatch() if planning else []
        calls += bool(planning)
        if previous is not None:
            # The real moves, on host threads: each is one mujoco.rollout (real.execute), which
            # runs without the GIL, and each touches only its own episode.
            ended_cycles = stack.results(*previous)

            def move(item):
                i, cycle = item
                episodes[i].finish(cycle, wall[i])

            list(movers.map(move, ended_cycles.items()))
            for i in ended_cycles:
                stack.waiting[i] = False
                wall[i] = 0.0
        previous = (stack.cycles, ended) if ended else None
        for i in planning:
            wall[i] += (time.perf_counter() - t0) / len(planning)
        if progress is not None and time.perf_counter() - t_shown >= PROGRESS_SECONDS:
            t_shown = time.perf_counter()
            progress(f"stacked: {len(reported)}/{len(episodes)} episodes done, call {calls}, "
                     f"{stack.live} robots imagined (axis {stack.axis}), {len(pending)} not started, "
                     f"{t_shown - t_start:.0f} s")


class _Stack:
    """The host side of `generation`: which episodes plan, their inputs, and their results."""

    def __init__(self, jobs, im: Imagination, floor: int, ahead: bool, on_compile=None):
        self.im, self.floor, self.on_compile = im, floor, on_compile
        cohorts: dict[tuple, list[int]] = {}
        for i, (_, c) in enumerate(jobs):
            cohorts.setdefault((c.algo, c.generations, c.population), []).append(i)
        self.spec = tuple(Cohort(*k, len(v)) for k, v in cohorts.items())
        self.order = [i for v in cohorts.values() for i in v]  # episode slots, cohort after cohort
        self.slot = {i: k for k, i in enumerate(self.order)}
        self.cohort_of, self.local, robot0 = {}, {}, {}
        first = 0
        for c, (cohort, members) in enumerate(zip(self.spec, cohorts.values())):
            for e, i in enumerate(members):
                self.cohort_of[i], self.local[i] = c, e
                robot0[i] = first + e * cohort.population
            first += cohort.episodes * cohort.population
        self.total = first
        self.robots = {i: np.arange(robot0[i], robot0[i] + jobs[i][1].population) for i in robot0}
        self.planning = [False] * len(jobs)  # a cycle in progress
        self.waiting = [False] * len(jobs)  # its cycle ended at the last call, not yet read
        self.left = [0] * len(jobs)  # generations left in the cycle (the device counts the same)
        n, t = len(jobs), im.template
        self.starts = {k: np.zeros((n,) + np.shape(getattr(t, k)), np.float32) for k in kernel.START_FIELDS}
        self.fields = {k: np.repeat(np.asarray(getattr(im.model, k), np.float32)[None], n, 0)
                       for k in WINDOW_FIELDS}
        # Placed where the model is, as generation's results are: the same signature every call.
        self.cycles = jax.device_put(idle(self.spec, im.bounds), im.mx.geom_pos.sharding)
        self._clear()
        self.live = self.axis = 0
        self._inputs = None
        self.programs = Programs(axis_sizes(self.total, floor, im.devices), self._compile, ahead)

    def _compile(self, size: int):
        """_lower, timed for on_compile."""
        t0 = time.perf_counter()
        program = self._lower(size)
        if self.on_compile is not None:
            self.on_compile(size, time.perf_counter() - t0)
        return program

    def _lower(self, size: int):
        """`generation` compiled for a robot axis of `size` (on the compiling thread)."""
        im = self.im
        axis = im.place((np.zeros(size, np.int32), np.zeros(size, np.int32)))
        return generation.lower(im.mx, im.template, *self._inputs, *axis, spec=self.spec,
                                steps_per_frame=im.steps_per_frame, options=im.options,
                                sharding=im.sharding, bounds=im.bounds, task=im.task).compile()

    def _clear(self):
        self.begins = [Begin(np.zeros(c.episodes, bool),
                             np.zeros((c.episodes,) + _key_shape(), np.uint32),
                             np.zeros((c.episodes, c.population, self.im.bounds.motors), np.float32),
                             np.zeros((c.episodes, c.population), bool)) for c in self.spec]

    def start(self, i: int, request: Request, window: dict) -> None:
        """Episode i's next cycle starts at the next call, from request.state in this window."""
        k, b = self.slot[i], self.begins[self.cohort_of[i]]
        e, cohort = self.local[i], self.spec[self.cohort_of[i]]
        for name in kernel.START_FIELDS:
            self.starts[name][k] = getattr(request.state, name)
        for name, value in window.items():
            self.fields[name][k] = value
        seeds, mask = seed_arrays(request.seeds, cohort.population, self.im.bounds.motors)
        b.starting[e] = True
        b.key[e] = np.asarray(jax.random.key_data(request.key))
        b.seeds[e], b.mask[e] = np.asarray(seeds), np.asarray(mask)
        self.planning[i], self.left[i] = True, cohort.generations

    def dispatch(self) -> list[int]:
        """Queues one call: every planning episode's next generation. Returns the episodes whose
        cycle it ends (known here without waiting for the device)."""
        im = self.im
        live = [i for i in self.order if self.planning[i]]
        robots = np.concatenate([self.robots[i] for i in live]).astype(np.int32)
        owners = np.concatenate([np.full(len(self.robots[i]), self.slot[i]) for i in live])
        inputs = im.place((self.cycles, self.begins, self.starts, self.fields))
        if self._inputs is None:
            self._inputs = inputs  # what every program is lowered for (only the axis differs)
        self.live = len(robots)
        self.axis, program = self.programs.pick(axis_size(self.live, self.total, self.floor, im.devices))
        pad = self.axis - len(robots)
        robots = np.concatenate([robots, np.full(pad, self.total, np.int32)])
        owners = np.concatenate([owners, np.zeros(pad, owners.dtype)]).astype(np.int32)
        self.cycles = program(im.mx, im.template, *inputs, *im.place((robots, owners)))
        self._clear()
        ended = []
        for i in live:
            self.left[i] -= 1
            if self.left[i] == 0:
                self.planning[i], self.waiting[i] = False, True
                ended.append(i)
        return ended

    def results(self, cycles: tuple[Cycles, ...], ended: list[int]) -> dict[int, Cycle]:
        """The cycles of `ended` episodes, read from the call that ended them (waits for it)."""
        done = {}
        for c in sorted({self.cohort_of[i] for i in ended}):
            cyc, members = cycles[c], [i for i in ended if self.cohort_of[i] == c]
            local = [self.local[i] for i in members]
            assert np.all(np.asarray(cyc.generation)[local] == self.spec[c].generations), \
                "host and device disagree on a cycle's end"
            s = cyc.search
            rates, fitness, last = (np.asarray(a, np.float64)
                                    for a in (s.best_rates, s.best_fitness, s.population))
            history, first, first_fit = (np.asarray(a, np.float64)
                                         for a in (cyc.history, cyc.first_rates, cyc.first_fitness))
            for i, e in zip(members, local):
                done[i] = Cycle(rates[e], float(fitness[e]), history[e], last[e], first[e], first_fit[e])
        return done


def stderr_progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
