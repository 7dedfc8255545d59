"""The cpu backend: imagined robots through mujoco.rollout's thread pool on the float64 C engine,
flagged by the same rule wherever the cpu backend imagines (the imagination and calibration)."""

from __future__ import annotations

import mujoco
import numpy as np

from mjx_imagine import constants, world
from mjx_imagine.physics import guards

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def full_state(model: mujoco.MjModel, data: mujoco.MjData, state: world.State) -> np.ndarray:
    """state as mujoco.rollout's full physics state vector (data is scratch)."""
    world.restore(model, data, state)
    out = np.empty(mujoco.mj_stateSize(model, _FULL))
    mujoco.mj_getState(model, data, out, _FULL)
    return out


def flagged(model: mujoco.MjModel, states, rates, starts) -> np.ndarray:
    """(n,) bool: rollouts that went non-finite, diverged, sped past MAX_SPEED or held a motor at
    its force limit too long.

    states: (n, nstep, full state) from mujoco.rollout; rates: (n, 4) held for the whole rollout;
    starts: the n start States (or one for all). mujoco.rollout returns no contacts, so the cpu
    imagination cannot see a penetration (the mjx guard); C MuJoCo's stiff contacts keep it shallow."""
    n, nstep = states.shape[:2]
    nq, nv = model.nq, model.nv
    qpos = states[:, :, 1:1 + nq]
    qvel = states[:, :, 1 + nq:1 + nq + nv]
    if isinstance(starts, world.State):
        starts = [starts]
    time0 = np.array([s.time for s in starts])
    qvel0 = np.broadcast_to(np.stack([s.qvel for s in starts]), (n, nv))
    # C MuJoCo resets a diverging simulation (time jumps back); count that as an explosion too.
    times = states[:, :, 0]
    reset = np.any(np.diff(times, axis=1) <= 0, axis=1) | (times[:, 0] <= time0)
    with np.errstate(invalid="ignore"):
        peak = np.max(np.abs(qvel), axis=(1, 2))
    # A motor pinned at its force limit too long (from the states: rollout has no forces).
    ctrl = np.broadcast_to(np.asarray(rates)[:, None, :], (n, nstep, model.nu))
    qvel_before = np.concatenate([qvel0[:, None], qvel[:, :-1]], axis=1)
    with np.errstate(invalid="ignore"):
        pinned = guards.saturated_too_long(
            guards.servo_saturation(model, ctrl, qvel_before), model.opt.timestep)
    return reset | ~np.isfinite(peak) | (peak > constants.MAX_SPEED) | \
        ~np.all(np.isfinite(qpos[:, -1]), axis=1) | pinned
