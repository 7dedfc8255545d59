"""Planning while moving: the pipelined loop, in which the real world never waits for the imagination.

    record = run_pipelined(terrain, config, WallClock(1.0))    # the world on the wall clock
    record = run_pipelined(terrain, config, FixedLatency(0.0))  # its deterministic twin

As move k starts, the robot predicts where it will end (predict: the winner's imagined end state,
imagined once from move k's real start) and plans move k+1 from there while move k executes. When
move k ends, move k+1 starts at once if its plan is ready. A plan that is late leaves the robot
holding its last rates until it arrives (hold): the world does not wait, and the late time is
counted. The first plan is late by all of its latency: the robot stands on the start line until it
arrives. The stuck rule, the guards, favourite motions and calibration are Episode's own
(episode.py), each fed only what the robot knows when the plan starts (the seeds and the imagined
physics as move k starts, not move k's outcome); a plan whose move turns out not to be planned (a
recovery or a reverse move follows) is discarded.

Two clocks say when a plan is ready, in real seconds after it starts:
- WallClock(time_scale): the real world advances time_scale real seconds per wall second, so a plan
  is late when its planning wall time exceeds 1/time_scale s. The planning wall time is measured
  with the machine to the planner alone and the world's physics advanced on its own clock, as a real
  robot's world is: on 2 cores a simulated world run beside the planner would slow it down, which a
  real one does not. Nothing sleeps; mission_wall_seconds is real seconds / time_scale.
- FixedLatency(latency): every plan takes `latency` real seconds (0: always ready), whatever the
  machine: the cost of planning from a predicted start, reproducible bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, NamedTuple

import jax
import numpy as np

from mjx_imagine import constants, world
from mjx_imagine.config import PlanConfig
from mjx_imagine.errors import InputError
from mjx_imagine.imagination.imagine import Imagination, backend_for_run
from mjx_imagine.planning.cycle import Cycle, plan_cycle
from mjx_imagine.planning.episode import Episode, Request, watched_cycle
from mjx_imagine.planning.real import execute
from mjx_imagine.terrain import Terrain

MODES = ("stop-and-think", "realtime", "latency")  # run.json's "mode"


@dataclasses.dataclass(frozen=True)
class WallClock:
    """The real world on the wall clock: time_scale real seconds per wall second."""

    time_scale: float = 1.0
    mode = "realtime"

    def __post_init__(self):
        if not (isinstance(self.time_scale, (int, float)) and 0 < self.time_scale < math.inf):
            raise InputError(f"--time-scale must be a positive number, got {self.time_scale!r}")

    def latency(self, planning_wall: float) -> float:
        """Real seconds that pass while a plan takes planning_wall wall seconds."""
        return planning_wall * self.time_scale

    def mission_wall(self, real_seconds: float) -> float:
        return real_seconds / self.time_scale

    def describe(self) -> dict:
        return {"time_scale": self.time_scale}


@dataclasses.dataclass(frozen=True)
class FixedLatency:
    """The deterministic twin: every plan takes `latency` real seconds (at one wall second each)."""

    latency_seconds: float = 0.0
    mode = "latency"

    def __post_init__(self):
        if not (isinstance(self.latency_seconds, (int, float)) and 0 <= self.latency_seconds < math.inf):
            raise InputError(f"--latency must be a number >= 0, got {self.latency_seconds!r}")

    def latency(self, planning_wall: float) -> float:
        return float(self.latency_seconds)

    def mission_wall(self, real_seconds: float) -> float:
        return real_seconds

    def describe(self) -> dict:
        return {"latency": self.latency_seconds}


Clock = WallClock | FixedLatency


def predict(imagination: Imagination, state: world.State, rates) -> world.State:
    """The predicted start of the next move: the imagined end state of one second of the winner's
    `rates` (4,) from this move's real start `state`, on the imagination that ranked the winner
    (Imagination.end_state: its own engine and model, in the real state's coordinates)."""
    return imagination.end_state(state, rates)


class Pending(NamedTuple):
    """A plan made for the next move while the current one executes."""

    request: Request  # request.state: the predicted start it was planned from
    cycle: Cycle
    wall: float  # planning wall seconds (the prediction included)
    late: float  # real seconds after the move should start that the plan arrives (0: in time)


def plan_ahead(episode: Episode, imagination: Imagination, clock: Clock, state: world.State,
               previous: Cycle | None, elapsed: float, wall0: float = 0.0, watch=None) -> Pending:
    """Plans the next move from `state`; elapsed: the real seconds until that move should start
    (one move, or 0 on the start line); wall0: wall seconds already spent on the prediction."""
    config = episode.config
    t0 = time.perf_counter()
    request = episode.ahead(state, previous)
    cycle = watched_cycle(imagination, request, config, watch)
    wall = wall0 + time.perf_counter() - t0
    return Pending(request, cycle, wall, max(0.0, clock.latency(wall) - elapsed))


def hold(episode: Episode, rates, seconds: float) -> dict:
    """The plan is late: the robot keeps its last `rates` for `seconds` real seconds (whole 50 Hz
    frames, up to the time cap) until it arrives. A guard that trips rolls the hold back and the
    robot stands still through it. Returns the hold's record."""
    data = episode.data
    frames_n = math.ceil(seconds * constants.FRAME_RATE - 1e-6)
    frames_n = min(frames_n, math.ceil((episode.config.max_seconds - data.time) * constants.FRAME_RATE - 1e-6))
    before = world.capture(data)
    entry = {"before_move": len(episode.moves), "t": round(before.time, 6), "seconds": 0.0,
             "rates": [float(r) for r in rates], "guard": None}
    if frames_n <= 0:
        return entry
    held = frames_n / constants.FRAME_RATE
    frames, reason = execute(episode.real_model, data, np.asarray(rates, np.float64), held)
    if reason is not None:
        world.restore(episode.real_model, data, before)
        data.time = before.time + held
        frames, entry["guard"] = np.repeat(data.qpos[None], frames_n, 0), reason
    episode.cross(frames, before.time)
    entry["seconds"] = held
    if episode.progress is not None:
        episode.progress(f"    late plan: holding the last rates for {held:.2f} s from t={before.time:.2f}s")
    return entry


def state_dict(state: world.State) -> dict:
    """A State as run.json holds it (everything a rollout starts from)."""
    return {"time": float(state.time)} | {k: [float(v) for v in getattr(state, k)]
                                          for k in ("qpos", "qvel", "act", "qacc_warmstart")}


def state_from(d: dict) -> world.State:
    """state_dict's inverse."""
    return world.State(d["time"], *(np.asarray(d[k], np.float64)
                                    for k in ("qpos", "qvel", "act", "qacc_warmstart")))


def start_error(predicted: world.State, real: world.State) -> dict:
    """How far the predicted start of a move was from the real one."""
    dq, dv = real.qpos - predicted.qpos, real.qvel - predicted.qvel
    return {"dx": float(dq[0]), "dz": float(dq[1]), "dpitch": float(dq[2]),
            "qpos_max_abs": float(np.abs(dq).max()), "qvel_max_abs": float(np.abs(dv).max())}


def warm_up(imagination: Imagination, config: PlanConfig, prediction: bool = True) -> None:
    """Compiles the search's programs for this (algo, p) and, with prediction, the prediction's
    (planning while moving only) before the clock starts, so that no plan is late because JAX
    compiled it (its key is its own: the episode's keys are untouched)."""
    state = world.capture(world.start(imagination.model))
    plan_cycle(imagination, state, jax.random.key(0), config.algo, config.generations, config.population)
    if prediction:
        predict(imagination, state, np.zeros(imagination.robot.motor_count))


def run_pipelined(terrain: Terrain, config: PlanConfig = PlanConfig(), clock: Clock = FixedLatency(0.0),
                  progress: Callable[[str], None] | None = None,
                  on_move: Callable[..., None] | None = None,
                  imagination: Imagination | None = None,
                  stop: Callable[[], bool] | None = None, watch=None) -> dict:
    """The pipelined loop from the start line to the finish line (or the time cap); returns the run
    record (run.json): run_episode's, with per planned move its predicted and real start, their
    difference, its planning wall time and whether it was late, and for the run the mode, the
    late moves and seconds, the holds and the discarded plans. stop: as run_episode's (a move
    stopped half-made is dropped with its hold; the plan under way is discarded). watch: as
    run_episode's (watch.py); a pause holds the world too, between moves."""
    imagination = imagination or Imagination(terrain, config.imagined_physics, backend_for_run(
        config.backend, config.population, config.generations, config.max_seconds),
        robot=config.robot, task=config.task)
    if isinstance(clock, WallClock):
        warm_up(imagination, config)
    episode = Episode(terrain, config, imagination, progress, on_move, watch)
    holds, discarded, discarded_wall = [], 0, 0.0
    last_rates = np.zeros(episode.robot.motor_count)  # standing still on the start line
    pending = None
    # mark: (moves recorded, the real world's state, holds) as the move under way began, each set in
    # one store, so that a Ctrl-C anywhere in the loop, its head too, drops at most the move under way.
    mark = (0, None, 0)
    try:
        while not episode.done:
            mark = (len(episode.moves), None, len(holds))
            mark = (mark[0], world.capture(episode.data), mark[2])
            recorded = mark[0]
            if stop is not None and stop():
                raise KeyboardInterrupt
            if watch is not None:
                watch.between(recorded)
                if stop is not None and stop():
                    raise KeyboardInterrupt
            if pending is not None and not episode.will_plan:
                discarded, discarded_wall = discarded + 1, discarded_wall + pending.wall
                pending = None
            if pending is None and episode.will_plan:
                # The first plan (from the start line), late by all its latency: nothing executes
                # meanwhile, the robot stands still.
                pending = plan_ahead(episode, imagination, clock, world.capture(episode.data),
                                     episode.previous, 0.0, watch=watch)
            if pending is not None and pending.late > 0:
                # Late: the world does not wait; the robot keeps its last rates until the plan arrives.
                holds.append(hold(episode, last_rates, pending.late))
                if episode.done:
                    break
            request = episode.begin(pending.request if pending is not None else None)
            cycle = None if request is None else pending.cycle
            rates = episode.begun_rates if cycle is None else cycle.rates
            start = world.capture(episode.data)  # the real start of this move
            following = None
            if episode.recovery_left == 0:  # the next move may be planned: plan it while this one runs
                t0 = time.perf_counter()
                predicted = predict(imagination, start, rates)
                following = plan_ahead(episode, imagination, clock, predicted,
                                       cycle if cycle is not None else episode.previous,
                                       constants.MOVE_SECONDS, time.perf_counter() - t0, watch=watch)
            move = episode.finish(cycle, 0.0 if cycle is None else pending.wall)
            if cycle is not None:
                move.update({
                    "planning_wall": pending.wall, "late": pending.late > 0,
                    "late_seconds": holds[-1]["seconds"] if pending.late > 0 else 0.0,
                    "predicted_start": state_dict(pending.request.state), "real_start": state_dict(start),
                    "start_error": start_error(pending.request.state, start)})
            last_rates = np.asarray(move["rates"], np.float64)
            pending = following
    except KeyboardInterrupt:
        if stop is None:
            raise
        recorded, state, held = mark
        episode.interrupt(recorded, state)
        if len(episode.moves) == recorded:  # the dropped move's hold goes with it
            del holds[held:]
    record = episode.record(imagination.backend, imagination.device, imagination.devices)
    real_seconds = record["real_seconds"]
    errors = [m["start_error"] for m in record["moves"] if "start_error" in m][1:]  # after the first
    record = record | {
        "mode": clock.mode,
        "clock": clock.describe(),
        "mission_wall_seconds": clock.mission_wall(real_seconds),
        "late_moves": sum(1 for h in holds if h["seconds"] > 0),
        "late_seconds": sum(h["seconds"] for h in holds),
        "holds": holds,
        "discarded_plans": discarded,
        "discarded_planning_wall_seconds": discarded_wall,
        "prediction": {
            "moves": len(errors),
            "mean_abs_dx": float(np.mean([abs(e["dx"]) for e in errors])) if errors else None,
            "mean_qpos_max_abs": float(np.mean([e["qpos_max_abs"] for e in errors])) if errors else None,
        },
    }
    if watch is not None:
        watch.ended(record)
    return record
