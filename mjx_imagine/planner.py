"""Planning by imagination: the paper's Algorithm 1, the real-world loop.

Before every one-second move the robot copies its real state into the imagination, searches motor
rates over g generations of p imagined robots, and executes the fittest rates in the real world (C
MuJoCo, float64). When it is stuck it moves randomly to get free. `run_episode` returns the record
that `python -m mjx_imagine.plan` writes as run.json.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
import time
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_imagine import __version__, constants, guards, imagine, search, world
from mjx_imagine.terrain import Terrain


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    algo: str = "random"
    generations: int = 4
    population: int = 32
    seed: int = 0
    backend: str = "auto"
    max_seconds: float = 300.0  # the time cap in real seconds
    real_physics: world.Physics = world.REAL
    imagined_physics: world.Physics = world.IMAGINED
    reverse_and_repeat: bool = False  # the paper's early behaviour, off for its trials
    memory: int = 0  # K favourite motions seeded into every cycle's first generation (0 = off)
    memory_file: str | None = None  # favourite motions carried over from an earlier run
    warm_start: bool = False  # seed the previous cycle's winner (and DE/PSO: its population)
    calibrate: bool = False  # estimate the imagination's physics from every real move

    def __post_init__(self):
        if self.algo not in search.SEARCHES:
            raise ValueError(f"unknown algo {self.algo!r} (choose from {', '.join(search.SEARCHES)})")
        if self.generations < 1 or self.population < 1:
            raise ValueError("generations and population must be >= 1")
        imagine.resolve_backend(self.backend)  # an unknown one, or warp without warp-lang, is refused
        if not (self.max_seconds > 0 and math.isfinite(self.max_seconds)):
            raise ValueError("max_seconds must be a positive number")


class Cycle(NamedTuple):
    """One planning cycle's outcome."""

    rates: np.ndarray  # (4,) the fittest rates I_F
    fitness: float  # their imagined dx
    history: np.ndarray  # (g,) best fitness after each generation
    last_rates: np.ndarray  # (p, 4) the final generation (for drawing the imagined population)
    first_rates: np.ndarray  # (p, 4) the first generation (seeded candidates included)
    first_fitness: np.ndarray  # (p,) its fitness


# ------------------------------------------------------------------------------------------------
# One planning cycle


@functools.partial(jax.jit, static_argnames=("algo", "generations", "population", "steps_per_frame",
                                             "sharding"))
def plan_cycle_mjx(mx, d0, key, seeds, mask, algo: str, generations: int, population: int,
                   steps_per_frame: int, sharding=None):
    """All g generations of one planning cycle as one jitted function on the mjx backend; with a
    sharding, each generation's rollout is split over the devices (the search's ask/tell run on the
    same arrays unchanged)."""
    s = search.make(algo)
    k_init, key = jax.random.split(key)
    state = search.seed(s.init(k_init, population), seeds, mask)

    def generation(state, k):
        k_ask, k_tell = jax.random.split(k)
        rates, state = s.ask(k_ask, state)
        qpos, flagged, _ = imagine.rollout_population(mx, d0, rates, steps_per_frame, False, sharding)
        fitness = imagine.fitness_of(qpos[:, 0] - d0.qpos[0], flagged)
        state = s.tell(k_tell, rates, fitness, state)
        return state, (state.best_fitness, rates, fitness)

    state, (history, rates, fitness) = jax.lax.scan(generation, state,
                                                    jax.random.split(key, generations))
    return state.best_rates, state.best_fitness, history, state.population, rates[0], fitness[0]


@functools.lru_cache(maxsize=None)
def _jitted(algo: str):
    s = search.make(algo)
    return jax.jit(s.init, static_argnums=1), jax.jit(s.ask), jax.jit(s.tell)


def seed_arrays(seeds, population: int):
    """(p, 4) seeds and (p,) mask from up to p known rate vectors (None or (k, 4))."""
    padded = np.zeros((population, constants.N_MOTORS), np.float32)
    mask = np.zeros(population, bool)
    if seeds is not None and len(seeds):
        seeds = np.asarray(seeds, np.float32)[:population]
        padded[:len(seeds)], mask[:len(seeds)] = seeds, True
    return jnp.asarray(padded), jnp.asarray(mask)


def plan_cycle(imagination: imagine.Imagination, state: world.State, key, algo: str,
               generations: int, population: int, seeds=None) -> Cycle:
    """Search g generations of p imagined robots from `state`; returns the fittest.

    seeds: optional (k, 4) rate vectors placed in the first generation (k <= p are used)."""
    padded, mask = seed_arrays(seeds, population)
    if imagination.backend in ("mjx", "warp"):
        d0 = imagination.start(state, population)
        key, padded, mask = imagination.place((key, padded, mask))
        out = plan_cycle_mjx(imagination.mx, d0, key, padded, mask, algo, generations, population,
                             imagination.steps_per_frame, imagination.sharding)
        rates, fitness, history, last, first, first_fitness = (np.asarray(a, np.float64) for a in out)
        return Cycle(rates, float(fitness), history, last, first, first_fitness)
    init, ask, tell = _jitted(algo)
    k_init, key = jax.random.split(key)
    s = search.seed(init(k_init, population), padded, mask)
    history, first = [], None
    for k in jax.random.split(key, generations):
        k_ask, k_tell = jax.random.split(k)
        rates, s = ask(k_ask, s)
        # float32 rates from JAX can round a hair past 6 when widened; clip to the exact bounds.
        rates_np = np.clip(np.asarray(rates, np.float64), -constants.RATE_LIMIT, constants.RATE_LIMIT)
        fitness = imagination.imagine(state, rates_np).fitness
        s = tell(k_tell, rates, jnp.asarray(fitness, jnp.float32), s)
        history.append(float(s.best_fitness))
        first = first or (rates_np, fitness)
    return Cycle(np.asarray(s.best_rates, np.float64), float(s.best_fitness), np.array(history),
                 np.asarray(s.population, np.float64), *first)


# ------------------------------------------------------------------------------------------------
# The real world


def sector(dx: float, dz: float) -> str:
    """Fig. 2: the direction of a move; the rightward sector is the widest."""
    angle = math.degrees(math.atan2(dz, dx)) % 360.0
    if angle <= constants.RIGHT_HALF_ANGLE or angle >= 360.0 - constants.RIGHT_HALF_ANGLE:
        return "right"
    if angle <= constants.UP_LEFT_BOUNDARY:
        return "up"
    if angle <= 360.0 - constants.UP_LEFT_BOUNDARY:
        return "left"
    return "down"


def execute(model: mujoco.MjModel, data: mujoco.MjData, rates):
    """Runs the real world for one second with `rates`, the guards checking every physics step.
    Returns (qpos at each 50 Hz frame (50, nq), None), or (the frames before the first failing step,
    reason) if a guard trips; the caller then rolls the data back.

    A model with the guards' sensors (world.real_world(..., guard_sensors=True)) runs the second as
    one mujoco.rollout call, C from start to end, and the guards are applied to every step
    afterwards (guards.first_trip): the same motion, the same trips and reasons as checking after
    each step from Python, in a third of the time. Other models are stepped one step at a time."""
    if not guards.has_sensors(model):
        return execute_stepwise(model, data, rates)
    nstep = round(constants.MOVE_SECONDS / model.opt.timestep)
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(model, full))
    mujoco.mj_getState(model, data, state, full)
    warmstart = data.qacc_warmstart.copy()
    control = np.broadcast_to(np.asarray(rates, np.float64), (1, nstep, model.nu))
    states, sensordata = mj_rollout.rollout(model, data, state[None], control,
                                            initial_warmstart=warmstart[None])
    reset = guards.diverged(data)  # rollout starts from a reset MjData: the second's own warnings
    if not reset and states[0, -1, 0] != guards.step_times(state[0], model.opt.timestep, nstep)[-1]:
        # rollout stopped early at a warning the guards do not judge: redo the second step by step.
        mujoco.mj_setState(model, data, state, full)
        data.qacc_warmstart[:] = warmstart
        return execute_stepwise(model, data, rates)
    step, reason = guards.first_trip(model, states[0], sensordata[0], state[0], reset)
    spf = nstep // constants.FRAME_RATE
    frames = states[0, spf - 1::spf, 1:1 + model.nq]
    return (frames, None) if reason is None else (frames[:step // spf], reason)


def execute_stepwise(model: mujoco.MjModel, data: mujoco.MjData, rates):
    """execute() one physics step at a time, guards.check() after each (stops at the first trip)."""
    steps_per_frame = round(constants.MOVE_SECONDS / model.opt.timestep) // constants.FRAME_RATE
    data.ctrl[:] = rates
    frames = np.empty((constants.FRAME_RATE, model.nq))
    saturated = guards.fresh(model)
    for f in range(constants.FRAME_RATE):
        for _ in range(steps_per_frame):
            mujoco.mj_step(model, data)
            ok, reason, saturated = guards.check(model, data, saturated)
            if not ok:
                return frames[:f], reason
        frames[f] = data.qpos
    return frames, None


GUARD_RETRIES = 3  # replacement moves tried after a guard trips, before standing still for a second


class Request(NamedTuple):
    """What an episode needs from the imagination before its next move."""

    state: world.State  # the real state the imagined robots start from
    key: jax.Array
    seeds: np.ndarray | None  # (k, 4) known rates for the first generation


class Episode:
    """Algorithm 1 as a state machine, one real move at a time, so that a single run and many runs
    advanced together (episodes.py) share every rule:

        while not episode.done:
            request = episode.begin()          # None when the next move needs no planning
            cycle = plan_cycle(...) if request else None
            episode.finish(cycle)
    """

    def __init__(self, terrain: Terrain, config: PlanConfig = PlanConfig(),
                 imagination: imagine.Imagination | None = None,
                 progress: Callable[[str], None] | None = None,
                 on_move: Callable[..., None] | None = None):
        self.wall0 = time.perf_counter()
        self.terrain, self.config = terrain, config
        self.imagination = imagination
        self.progress, self.on_move = progress, on_move
        self.real_model = world.real_world(terrain, config.real_physics, guard_sensors=True)
        self.data = world.start(self.real_model)
        self.offset = imagine.chassis_offset(self.real_model)
        self.key = jax.random.key(config.seed)
        self.moves: list[dict] = []
        self.stuck = self.stuck_events = self.recovery_left = 0
        self.finished, self.real_seconds, self.planning_wall = False, 0.0, 0.0
        self.pending_reverse = None
        self.guard_log: list[dict] = []  # real moves rolled back because a guard tripped
        self.previous: Cycle | None = None
        self.memory = self.calibrator = None
        if config.memory or config.memory_file:
            from mjx_imagine import memory as favourites

            self.memory = (favourites.Memory.load(config.memory_file, config.memory or None)
                           if config.memory_file else favourites.Memory(config.memory))
        if config.calibrate:
            from mjx_imagine import calibrate

            self.calibrator = calibrate.Calibrator(terrain, config.imagined_physics)
        self._next = None

    @property
    def done(self) -> bool:
        return self.finished or self.data.time >= self.config.max_seconds - 1e-9

    def begin(self) -> Request | None:
        """Decides the next move; returns what the imagination must plan, or None."""
        self.key, k_cycle = jax.random.split(self.key)
        before = world.capture(self.data)
        if self.pending_reverse is not None:
            self._next = ("reverse", before, self.pending_reverse, None)
            self.pending_reverse = None
            return None
        if self.recovery_left > 0:
            self.recovery_left -= 1
            rates = np.asarray(search.uniform_rates(k_cycle, 1)[0], np.float64)
            self._next = ("recovery", before, rates, None)
            return None
        seeds = [] if self.memory is None else list(self.memory.seeds())
        if self.config.warm_start and self.previous is not None:
            seeds.append(self.previous.rates)
            if self.config.algo != "random":
                seeds.extend(self.previous.last_rates)
        if seeds:  # the last winner is often a favourite motion too: imagine each once
            seeds = np.unique(np.asarray(seeds, np.float32), axis=0, return_index=True)
            seeds = np.asarray([s for s, _ in sorted(zip(*seeds), key=lambda si: si[1])])
        self._next = ("plan", before, None, len(seeds))
        return Request(before, k_cycle, np.asarray(seeds) if len(seeds) else None)

    def finish(self, cycle: Cycle | None = None, planning_wall: float = 0.0) -> dict:
        """Executes the move begun by begin() (with the planned cycle's fittest rates) in the real
        world for one second, applies the stuck rule and records the move."""
        kind, before, rates, n_seeds = self._next
        config, data = self.config, self.data
        imagined_dx, ghosts, fittest = None, None, None
        if kind == "plan":
            self.planning_wall += planning_wall
            self.previous = cycle
            rates, imagined_dx = cycle.rates, cycle.fitness
            if self.on_move is not None and self.imagination is not None:
                pool = np.vstack([cycle.rates[None], cycle.last_rates])
                pool = np.clip(pool, -constants.RATE_LIMIT, constants.RATE_LIMIT)
                ghosts, fittest = self.imagination.imagine(before, pool, record=True).frames, 0
        rates = np.clip(rates, -constants.RATE_LIMIT, constants.RATE_LIMIT)
        frames, reason = execute(self.real_model, data, rates)
        retries = 0
        while reason is not None:
            # Roll back to the last good state and replace the move with a random recovery move.
            self.guard_log.append({"move": len(self.moves), "t": round(before.time, 6), "kind": kind,
                                   "rates": [float(r) for r in rates], "reason": reason})
            world.restore(self.real_model, data, before)
            retries += 1
            if retries > GUARD_RETRIES:  # give up on this second: stand still through it
                data.time = before.time + constants.MOVE_SECONDS
                frames = np.repeat(data.qpos[None], constants.FRAME_RATE, 0)
                kind, rates = "guard-hold", np.zeros(constants.N_MOTORS)
                break
            self.key, k_guard = jax.random.split(self.key)
            rates = np.asarray(search.uniform_rates(k_guard, 1)[0], np.float64)
            kind = "guard-recovery"
            frames, reason = execute(self.real_model, data, rates)

        dx, dz = float(data.qpos[0] - before.qpos[0]), float(data.qpos[1] - before.qpos[1])
        pose = data.qpos[:3] + self.offset
        crossed = np.nonzero(frames[:, 0] + self.offset[0] > self.terrain.length)[0]
        if crossed.size:
            self.finished = True
            self.real_seconds = before.time + (crossed[0] + 1) / constants.FRAME_RATE
        move = {
            "index": len(self.moves), "t": round(float(data.time), 6), "kind": kind,
            "rates": [float(r) for r in rates],
            "imagined_dx": None if imagined_dx is None else float(imagined_dx),
            "real_dx": dx, "real_dz": dz,
            "x": float(pose[0]), "z": float(pose[1]), "pitch": float(pose[2]),
            "sector": sector(dx, dz), "stuck": False,
        }
        if retries:
            move["guard_retries"] = retries
        if kind == "plan" and (self.memory is not None or config.warm_start):
            move["seeded"] = min(n_seeds, config.population)
        if self.memory is not None and kind == "plan":
            self.memory.remember(rates, dx)
        if self.calibrator is not None and self.imagination is not None and kind != "guard-hold":
            move["calibration"] = self.calibrator.update(self.imagination, before, rates, frames)
        if kind == "plan":
            moved_px = math.hypot(dx, dz) * constants.PIXELS_PER_METRE
            self.stuck = self.stuck + 1 if moved_px < constants.STUCK_PIXELS else 0
            if self.stuck >= constants.STUCK_MOVES and not self.finished:
                move["stuck"] = True
                self.stuck_events += 1
                self.stuck, self.recovery_left = 0, constants.RECOVERY_MOVES
            elif config.reverse_and_repeat and dx <= 0 and not self.finished:
                self.pending_reverse = -rates
        self.moves.append(move)
        if self.on_move is not None:
            self.on_move(move, frames, ghosts, fittest)
        if self.progress is not None:
            idx = f"{imagined_dx:+.2f}" if imagined_dx is not None else "  -  "
            self.progress(f"move {len(self.moves):3d} {kind:8s} t={data.time:6.1f}s  "
                          f"x={pose[0]:6.2f}/{self.terrain.length:.2f} m  imagined dx {idx}  "
                          f"real dx {dx:+.2f}  stuck events {self.stuck_events}")
        return move

    def record(self, backend: str, device: str, devices: int = 1) -> dict:
        """The run record (run.json)."""
        config, terrain = self.config, self.terrain
        real_seconds = self.real_seconds if self.finished else float(self.data.time)
        extra = {} if self.memory is None else {"memory": self.memory.to_dict()}
        if self.calibrator is not None:
            from mjx_imagine import calibrate

            extra["calibration"] = calibrate.settings(self.calibrator)
        return extra | {
            "version": __version__,
            "terrain": terrain.name or terrain.kind,
            "terrain_kind": terrain.kind,
            "terrain_seed": terrain.seed,
            "course_length": terrain.length,
            "algo": config.algo,
            "generations": config.generations,
            "population": config.population,
            "seed": config.seed,
            "backend": backend,
            "device": device,
            "devices": devices,
            # GPU kernels are bitwise repeatable only with --xla_gpu_deterministic_ops=true
            "xla_flags": os.environ.get("XLA_FLAGS", "") if backend in ("mjx", "warp") else None,
            "finished": self.finished,
            "real_seconds": round(float(real_seconds), 6),
            "wall_seconds": time.perf_counter() - self.wall0,
            "planning_wall_seconds": self.planning_wall,
            "stuck_events": self.stuck_events,
            "guard_events": len(self.guard_log),
            "guard_log": self.guard_log,
            "reverse_and_repeat": config.reverse_and_repeat,
            "max_seconds": config.max_seconds,
            "physics": {"real": world.describe(config.real_physics),
                        "imagined": world.describe(config.imagined_physics)},
            "pixels_per_metre": constants.PIXELS_PER_METRE,
            "fidelity": fidelity(self.moves),
            "moves": self.moves,
        }


def run_episode(terrain: Terrain, config: PlanConfig = PlanConfig(),
                progress: Callable[[str], None] | None = None,
                on_move: Callable[..., None] | None = None,
                imagination: imagine.Imagination | None = None) -> dict:
    """Algorithm 1 from the start line to the finish line (or the time cap); returns the run record.

    on_move(move, real_frames (50, nq), ghost_frames (p, 50, nq) | None, fittest_index | None) is
    called after every real move (the video recorder uses it); ghosts are imagined only then.
    """
    imagination = imagination or imagine.Imagination(terrain, config.imagined_physics, config.backend)
    episode = Episode(terrain, config, imagination, progress, on_move)
    while not episode.done:
        request = episode.begin()
        cycle, wall = None, 0.0
        if request is not None:
            t0 = time.perf_counter()
            cycle = plan_cycle(imagination, request.state, request.key, config.algo,
                               config.generations, config.population, seeds=request.seeds)
            wall = time.perf_counter() - t0
        episode.finish(cycle, wall)
    return episode.record(imagination.backend, imagination.device, imagination.devices)


WALL_CLOCK_FIELDS = ("wall_seconds", "planning_wall_seconds")


def fidelity(moves: list[dict]) -> dict:
    """How well the imagination predicted reality: |imagined dx - real dx| of the planned moves."""
    err = np.array([abs(m["imagined_dx"] - m["real_dx"]) for m in moves
                    if m["imagined_dx"] is not None and m["imagined_dx"] > -1e5])
    if err.size == 0:
        return {"moves": 0, "mean_abs_dx_error": None, "trend_per_move": None,
                "first_half": None, "second_half": None}
    half = max(1, err.size // 2)
    return {
        "moves": int(err.size),
        "mean_abs_dx_error": float(err.mean()),
        # slope of the error over the planned moves (m per move): negative when prediction improves
        "trend_per_move": float(np.polyfit(np.arange(err.size), err, 1)[0]) if err.size > 1 else 0.0,
        "first_half": float(err[:half].mean()),
        "second_half": float(err[half:].mean()) if err.size > 1 else float(err.mean()),
    }


def stderr_progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
