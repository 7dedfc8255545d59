"""Planning by imagination: the paper's Algorithm 1, the real-world loop.

Before every one-second move the robot copies its real state into the imagination, searches motor
rates over g generations of p imagined robots (cycle.py), and executes the fittest rates in the real
world (real.py: C MuJoCo, float64). When it is stuck it moves randomly to get free. `run_episode`
returns the record that `python -m mjx_imagine.plan` writes as run.json. The world waits while the
robot thinks (stop-and-think); realtime.py runs the same Episode with the world on the clock.

Given `stop` (the command line passes its Ctrl-C flag), a run stops cleanly when stop() is true
between moves or a KeyboardInterrupt arrives during one: the half-made move is dropped, the real
world put back where the last recorded move ended, and the record of the moves so far returned with
"interrupted": true. Without it a KeyboardInterrupt propagates (trials' resumable stop).
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Callable, NamedTuple

import jax
import numpy as np

from mjx_imagine import __version__, constants, world
from mjx_imagine import robot as robots
from mjx_imagine import task as tasks
from mjx_imagine.config import PlanConfig, describe
from mjx_imagine.errors import InputError
from mjx_imagine.imagination.imagine import Imagination, backend_for_run, chassis_offset, clip_rates
from mjx_imagine.planning import search
from mjx_imagine.planning.cycle import Cycle, plan_cycle
from mjx_imagine.planning.real import execute, sector
from mjx_imagine.terrain import Terrain

GUARD_RETRIES = 3  # replacement moves tried after a guard trips, before standing still for a second


class Request(NamedTuple):
    """What an episode needs from the imagination before its next move."""

    state: world.State  # the real state the imagined robots start from
    key: jax.Array
    seeds: np.ndarray | None  # (k, nu) known rates for the first generation


class Episode:
    """Algorithm 1 as a state machine, one real move at a time, so that a single run and many runs
    advanced together (episodes.py) share every rule:

        while not episode.done:
            request = episode.begin()          # None when the next move needs no planning
            cycle = plan_cycle(...) if request else None
            episode.finish(cycle)
    """

    def __init__(self, terrain: Terrain, config: PlanConfig = PlanConfig(),
                 imagination: Imagination | None = None,
                 progress: Callable[[str], None] | None = None,
                 on_move: Callable[..., None] | None = None, watch=None):
        self.wall0 = time.perf_counter()
        self.watch = watch  # planning/watch.py; None: nothing more is recorded
        self.terrain, self.config = terrain, config
        self.imagination = imagination
        self.progress, self.on_move = progress, on_move
        self.robot = robots.resolve(config.robot)
        self.real_model = world.real_world(terrain, config.real_physics, guard_sensors=True, robot=self.robot)
        self.data = world.start(self.real_model)
        self.offset = chassis_offset(self.real_model)
        self.task = tasks.parse(config.task).placed(self.offset[0])
        tasks.check_course(self.task, terrain.length)
        self.bounds = self.robot.bounds
        if (config.memory or config.memory_file or config.calibrate) and self.robot.name != robots.DEFAULT:
            raise InputError("favourite motions (--memory) and calibration (--calibrate) are the "
                             "tumblebot's: give them without --robot")
        theirs = (getattr(imagination, "robot", None) or self.robot, getattr(imagination, "task", self.task))
        if imagination is not None and (theirs[0].path != self.robot.path or theirs[1].spec != self.task.spec):
            raise ValueError(f"the imagination's robot and task ({theirs[0].describe()}, {theirs[1].spec}) "
                             f"are not the run's ({self.robot.describe()}, {self.task.spec})")
        self.key = jax.random.key(config.seed)
        self.moves: list[dict] = []
        self.stuck = self.stuck_events = self.recovery_left = 0
        self.finished, self.real_seconds, self.planning_wall = False, 0.0, 0.0
        self.pending_reverse = None
        self.guard_log: list[dict] = []  # real moves rolled back because a guard tripped
        self.previous: Cycle | None = None
        self.memory = self.calibrator = None
        if config.memory or config.memory_file:
            from mjx_imagine.planning import memory as favourites

            self.memory = (favourites.Memory.load(config.memory_file, config.memory or None)
                           if config.memory_file else favourites.Memory(config.memory))
        if config.calibrate:
            from mjx_imagine.planning import calibrate

            self.calibrator = calibrate.Calibrator(terrain, config.imagined_physics)
        self._next = None
        self.interrupted = False

    @property
    def done(self) -> bool:
        return self.finished or self.data.time >= self.config.max_seconds - 1e-9

    @property
    def will_plan(self) -> bool:
        """Whether the next move is a planned one (not a reverse or a recovery move)."""
        return self.pending_reverse is None and self.recovery_left == 0

    @property
    def begun_rates(self) -> np.ndarray | None:
        """The rates of the move begun by begin() if it needs no planning (reverse, recovery)."""
        return self._next[2]

    def seeds(self, previous: Cycle | None) -> np.ndarray | None:
        """(k, nu) known rates for a cycle's first generation, or None: the favourite motions and,
        with warm starts, the previous cycle's winner (DE/PSO: its final generation too)."""
        seeds = [] if self.memory is None else list(self.memory.seeds())
        if self.config.warm_start and previous is not None:
            seeds.append(previous.rates)
            if self.config.algo != "random":
                seeds.extend(previous.last_rates)
        if not seeds:
            return None
        # the last winner is often a favourite motion too: imagine each once
        seeds = np.unique(np.asarray(seeds, np.float32), axis=0, return_index=True)
        return np.asarray([s for s, _ in sorted(zip(*seeds), key=lambda si: si[1])])

    def ahead(self, state: world.State, previous: Cycle | None) -> Request:
        """The request for the move after the one executing, made as it starts (realtime.py): planned
        from `state`, the start predicted for it, with a fresh key and the seeds known now (previous:
        the cycle executing, or the last one)."""
        self.key, key = jax.random.split(self.key)
        return Request(state, key, self.seeds(previous))

    def cross(self, frames: np.ndarray, t0: float) -> None:
        """Marks the finish if the chassis crosses the line in `frames` (50 Hz qpos from time t0);
        a reach task's episode ends at its X instead (reach)."""
        if self.task.name == "reach":
            return
        crossed = np.nonzero(frames[:, 0] + self.offset[0] > self.terrain.length)[0]
        if crossed.size:
            self.finished = True
            self.real_seconds = t0 + (crossed[0] + 1) / constants.FRAME_RATE

    def begin(self, planned: Request | None = None) -> Request | None:
        """Decides the next move; returns what the imagination must plan, or None. planned: the
        request the pipelined loop (realtime.py) planned for this move while the last one executed;
        a planned move returns it rather than a fresh one from the real state."""
        self.key, k_cycle = jax.random.split(self.key)
        before = world.capture(self.data)
        if self.pending_reverse is not None:
            self._next = ("reverse", before, self.pending_reverse, None)
            self.pending_reverse = None
            return None
        if self.recovery_left > 0:
            self.recovery_left -= 1
            rates = np.asarray(search.uniform_rates(k_cycle, 1, self.bounds)[0], np.float64)
            self._next = ("recovery", before, rates, None)
            return None
        request = planned or Request(before, k_cycle, self.seeds(self.previous))
        self._next = ("plan", before, None, 0 if request.seeds is None else len(request.seeds))
        return request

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
                pool = clip_rates(pool, self.robot)
                ghosts, fittest = self.imagination.imagine(before, pool, record=True).frames, 0
        rates = clip_rates(rates, self.robot)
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
                kind, rates = "guard-hold", np.zeros(self.robot.motor_count)
                break
            self.key, k_guard = jax.random.split(self.key)
            rates = np.asarray(search.uniform_rates(k_guard, 1, self.bounds)[0], np.float64)
            kind = "guard-recovery"
            frames, reason = execute(self.real_model, data, rates)

        dx, dz = float(data.qpos[0] - before.qpos[0]), float(data.qpos[1] - before.qpos[1])
        pose = data.qpos[:3] + self.offset
        self.cross(frames, before.time)
        if self.task.reached(float(pose[0])):
            self.finished, self.real_seconds = True, float(data.time)
        move = {
            "index": len(self.moves), "t": round(float(data.time), 6), "kind": kind,
            "rates": [float(r) for r in rates],
            "imagined_dx": None if imagined_dx is None else float(imagined_dx),
            "real_dx": dx, "real_dz": dz,
            "x": float(pose[0]), "z": float(pose[1]), "pitch": float(pose[2]),
            "sector": sector(dx, dz), "stuck": False,
        }
        if not self.task.default:
            # The winner's imagined fitness is the task's score, no dx: fidelity leaves the move out.
            move["imagined_fitness"], move["imagined_dx"] = move["imagined_dx"], None
        if retries:
            move["guard_retries"] = retries
        if kind == "plan" and (self.memory is not None or config.warm_start):
            move["seeded"] = min(n_seeds, config.population)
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
        if self.memory is not None and kind == "plan":  # beside the append: one move, one memory
            self.memory.remember(rates, dx)
        self.moves.append(move)
        if self.watch is not None:
            self.watch.moved(move, frames, cycle if kind == "plan" else None)
        if self.on_move is not None:
            self.on_move(move, frames, ghosts, fittest)
        if self.progress is not None:
            idx = f"{imagined_dx:+.2f}" if imagined_dx is not None else "  -  "
            self.progress(f"move {len(self.moves):3d} {kind:8s} t={data.time:6.1f}s  "
                          f"x={pose[0]:6.2f}/{self.terrain.length:.2f} m  imagined dx {idx}  "
                          f"real dx {dx:+.2f}  stuck events {self.stuck_events}")
        return move

    def interrupt(self, recorded: int, state: world.State | None) -> None:
        """Ends the run early; `recorded` moves had been recorded and the real world was in `state`
        when the move under way began (None: stopped before it was taken, the world untouched). A
        move stopped half-made is dropped: the real world goes back to `state`."""
        self.interrupted = True
        if len(self.moves) == recorded and state is not None:
            world.restore(self.real_model, self.data, state)
            self.finished = False  # a crossing in the dropped move is not one

    def record(self, backend: str, device: str, devices: int = 1) -> dict:
        """The run record (run.json)."""
        config, terrain = self.config, self.terrain
        real_seconds = self.real_seconds if self.finished else float(self.data.time)
        extra = {} if self.memory is None else {"memory": self.memory.to_dict()}
        # Named where they are not the paper's tumblebot and forward task, so that the records of
        # runs made before robots and tasks existed read as they were.
        if not self.robot.shipped or self.robot.name != robots.DEFAULT:
            extra["robot"] = self.robot.describe()
        if not self.task.default:
            extra["task"] = self.task.spec
        if self.interrupted and not self.done:
            extra["interrupted"] = True
        if self.calibrator is not None:
            from mjx_imagine.planning import calibrate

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
            # what an operator waits: the world stood still while the robot planned
            "mission_wall_seconds": float(real_seconds) + self.planning_wall,
            "stuck_events": self.stuck_events,
            "guard_events": len(self.guard_log),
            "guard_log": self.guard_log,
            "reverse_and_repeat": config.reverse_and_repeat,
            "max_seconds": config.max_seconds,
            "physics": {"real": describe(config.real_physics),
                        "imagined": describe(robots.fit_caps(config.imagined_physics, self.robot))},
            "pixels_per_metre": constants.PIXELS_PER_METRE,
            "fidelity": fidelity(self.moves),
            "moves": self.moves,
        }


def run_episode(terrain: Terrain, config: PlanConfig = PlanConfig(),
                progress: Callable[[str], None] | None = None,
                on_move: Callable[..., None] | None = None,
                imagination: Imagination | None = None,
                stop: Callable[[], bool] | None = None,
                on_generation: Callable[[int, int], None] | None = None, watch=None) -> dict:
    """Algorithm 1 from the start line to the finish line (or the time cap); returns the run record.

    on_move(move, real_frames (50, nq), ghost_frames (p, 50, nq) | None, fittest_index | None) is
    called after every real move (the video recorder uses it); ghosts are imagined only then.
    stop: asked before every move; when it is true, or a KeyboardInterrupt arrives during a move,
    the run ends with the moves so far and "interrupted": true (the module docstring).
    on_generation(done, generations): after each generation of a cycle on the cpu backend.
    watch: told of every generation, cycle and move, and may pause between moves (watch.py).
    """
    imagination = imagination or Imagination(terrain, config.imagined_physics, backend_for_run(
        config.backend, config.population, config.generations, config.max_seconds),
        robot=config.robot, task=config.task)
    episode = Episode(terrain, config, imagination, progress, on_move, watch)
    # mark: (moves recorded, the real world's state) as the move under way began, each set in one
    # store, so that a Ctrl-C anywhere in the loop, its head too, drops at most the move under way.
    mark = (0, None)
    try:
        while not episode.done:
            mark = (len(episode.moves), None)
            mark = (mark[0], world.capture(episode.data))
            if stop is not None and stop():
                raise KeyboardInterrupt
            if watch is not None:
                watch.between(mark[0])
                if stop is not None and stop():  # asked for while the watch held the planner
                    raise KeyboardInterrupt
            request = episode.begin()
            cycle, wall = None, 0.0
            if request is not None:
                t0 = time.perf_counter()
                cycle = watched_cycle(imagination, request, config, watch, on_generation)
                wall = time.perf_counter() - t0
            episode.finish(cycle, wall)
    except KeyboardInterrupt:
        if stop is None:
            raise
        episode.interrupt(*mark)
    record = episode.record(imagination.backend, imagination.device, imagination.devices)
    if watch is not None:
        watch.ended(record)
    return record


def watched_cycle(imagination: Imagination, request: Request, config: PlanConfig, watch=None,
                  on_generation=None) -> Cycle:
    """plan_cycle for `request`, its generations and outcome told to `watch` (if any)."""
    cycle = plan_cycle(imagination, request.state, request.key, config.algo, config.generations,
                       config.population, seeds=request.seeds, on_generation=on_generation,
                       on_imagined=None if watch is None else watch.imagined)
    if watch is not None:
        watch.cycled(cycle, request.state)
    return cycle


WALL_CLOCK_FIELDS = ("wall_seconds", "planning_wall_seconds", "mission_wall_seconds")


def fidelity(moves: list[dict]) -> dict:
    """How well the imagination predicted reality: |imagined dx - real dx| of the planned moves."""
    err = np.array([abs(m["imagined_dx"] - m["real_dx"]) for m in moves
                    if m["imagined_dx"] is not None and m["imagined_dx"] > constants.FLAGGED_DX])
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
