"""The real world: one second of the real robot in float64 C MuJoCo, the guards judging every step."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_imagine import constants, world
from mjx_imagine.physics import guards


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


def execute(model: mujoco.MjModel, data: mujoco.MjData, rates, seconds: float = constants.MOVE_SECONDS):
    """Runs the real world for one second (or `seconds`, whole 50 Hz frames: a late plan's hold,
    realtime.py) with `rates`, the guards checking every physics step. Returns (qpos at each 50 Hz
    frame (50, nq), None), or (the frames before the first failing step, reason) if a guard trips;
    the caller then rolls the data back.

    A model with the guards' sensors (world.real_world(..., guard_sensors=True)) runs the second as
    one mujoco.rollout call, C from start to end, and the guards are applied to every step
    afterwards (guards.first_trip): the same motion, the same trips and reasons as checking after
    each step from Python, in a third of the time. Other models are stepped one step at a time."""
    if not world.has_sensors(model):
        return execute_stepwise(model, data, rates, seconds)
    spf = round(constants.MOVE_SECONDS / model.opt.timestep) // constants.FRAME_RATE
    nstep = round(seconds * constants.FRAME_RATE) * spf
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
        return execute_stepwise(model, data, rates, seconds)
    step, reason = guards.first_trip(model, states[0], sensordata[0], state[0], reset)
    frames = states[0, spf - 1::spf, 1:1 + model.nq]
    return (frames, None) if reason is None else (frames[:step // spf], reason)


def execute_stepwise(model: mujoco.MjModel, data: mujoco.MjData, rates,
                     seconds: float = constants.MOVE_SECONDS):
    """execute() one physics step at a time, guards.check() after each (stops at the first trip)."""
    steps_per_frame = round(constants.MOVE_SECONDS / model.opt.timestep) // constants.FRAME_RATE
    nframes = round(seconds * constants.FRAME_RATE)
    data.ctrl[:] = rates
    frames = np.empty((nframes, model.nq))
    saturated = guards.fresh(model)
    for f in range(nframes):
        for _ in range(steps_per_frame):
            mujoco.mj_step(model, data)
            ok, reason, saturated = guards.check(model, data, saturated)
            if not ok:
                return frames[:f], reason
        frames[f] = data.qpos
    return frames, None
