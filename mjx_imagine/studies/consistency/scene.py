"""The study's scene: the terrain cropped around the robot, the real world's model, the start state
(a limb on an obstacle, so that contacts matter) and the trials' rates."""

from __future__ import annotations

import dataclasses
import sys
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_imagine import constants, terrain, world
from mjx_imagine.config import Physics
from mjx_imagine.terrain import Terrain, TerrainError

PX = constants.PIXELS_PER_METRE  # the paper's unit: motion and spreads are reported in pixels
WINDOW = 2.0  # m: the first crop of the terrain around the robot (widened if needed, see study_setup)
REACH = 1.2  # m: how far from its chassis centre the robot can touch anything within one second
# (a leg reaches 0.8 m from the centre, and a one-second move travels at most about 0.4 m)
WARMUP_MAX_SECONDS = 10  # random one-second moves tried until a limb touches an obstacle


def progress(message: str) -> None:
    """A progress line on stderr (the study's runs take minutes)."""
    print(f"consistency: {message}", file=sys.stderr, flush=True)


def study_terrain(name: str) -> Terrain:
    """A shipped terrain or file, or else a terrain kind generated with seed 0."""
    try:
        return terrain.resolve(name)
    except TerrainError:
        if name in terrain.KINDS:
            return terrain.generate(name, 0)
        raise


def start_x(terrain: Terrain) -> float:
    """Where the robot stands: its front leg (0.2 m ahead of the chassis) just short of the first
    obstacle, or the start line on a terrain without obstacles."""
    if not terrain.obstacles:
        return 0.0
    first = min(terrain.obstacles, key=lambda o: o.x_extent[0])
    return round(first.x_extent[0] - 0.3, 4)


def crop(terrain: Terrain, x0: float, window: float = WINDOW) -> Terrain:
    """Only the obstacles within `window` of x0: the robot cannot reach the others in a few seconds,
    and MJX computes every robot-obstacle pair every step."""
    keep = tuple(o for o in terrain.obstacles
                 if o.x_extent[1] > x0 - window and o.x_extent[0] < x0 + window)
    return dataclasses.replace(terrain, obstacles=keep)


def limb_ids(model) -> np.ndarray:
    return np.array([model.geom(n).id for n in world.LIMBS])


def limb_qpos(model) -> np.ndarray:
    """qpos addresses of the limbs' hinges, in world.LIMBS order."""
    return np.array([model.jnt_qposadr[model.joint(n).id] for n in world.MOTORS])


def obstacle_ids(model) -> np.ndarray:
    return np.array([i for i in range(model.ngeom) if model.geom(i).name.startswith("obstacle")], int)


def limb_contacts(model, data) -> np.ndarray:
    """(4,) number of contact points of each limb (any partner)."""
    g = data.contact.geom[:data.ncon]
    return np.array([int(np.sum(np.any(g == i, axis=1))) for i in limb_ids(model)])


def touches_obstacle(model, data) -> bool:
    g = data.contact.geom[:data.ncon]
    return bool(np.any(np.isin(g, limb_ids(model)).any(1) & np.isin(g, obstacle_ids(model)).any(1)))


class Start(NamedTuple):
    data: mujoco.MjData  # the start state (mj_forward done)
    x0: float  # where the robot was set down (m)
    warmup_seconds: int  # random seconds moved before the start state
    touches_obstacle: bool  # a limb touches an obstacle in the start state
    x_range: tuple[float, float] = (0.0, 0.0)  # chassis x visited while settling and warming up


def start_state(model: mujoco.MjModel, x0: float, seed: int) -> Start:
    """Settles the robot at x0, then moves it by random one-second moves until a limb touches an
    obstacle (at most WARMUP_MAX_SECONDS; one move on a terrain without obstacles)."""
    rng = np.random.default_rng([seed, 1])
    data = mujoco.MjData(model)
    data.qpos[0] = x0
    lo = hi = x0
    for _ in range(round(world.SETTLE_SECONDS / model.opt.timestep)):
        mujoco.mj_step(model, data)
        lo, hi = min(lo, data.qpos[0]), max(hi, data.qpos[0])
    steps = round(constants.MOVE_SECONDS / model.opt.timestep)
    seconds, touching = 0, False
    while seconds < (WARMUP_MAX_SECONDS if len(obstacle_ids(model)) else 1):
        data.ctrl[:] = rng.uniform(-constants.RATE_LIMIT, constants.RATE_LIMIT, model.nu)
        for _ in range(steps):
            mujoco.mj_step(model, data)
            lo, hi = min(lo, data.qpos[0]), max(hi, data.qpos[0])
        seconds += 1
        mujoco.mj_forward(model, data)
        touching = touches_obstacle(model, data)
        if touching:
            break
    data.time = 0.0
    mujoco.mj_forward(model, data)
    return Start(data, x0, seconds, touching, (float(lo), float(hi)))


def study_setup(whole: Terrain, physics: Physics, seed: int):
    """-> (cropped terrain, model, start): the crop widened until no obstacle left out lies within
    REACH of where the robot went while warming up or of where the study's moves begin."""
    x0, window = start_x(whole), WINDOW
    while True:
        terrain = crop(whole, x0, window)
        model = world.real_world(terrain, physics)
        start = start_state(model, x0, seed)
        lo, hi = start.x_range
        lo, hi = min(lo, start.data.qpos[0]) - REACH, max(hi, start.data.qpos[0]) + REACH
        left_out = [o for o in whole.obstacles if o not in terrain.obstacles
                    and o.x_extent[1] > lo and o.x_extent[0] < hi]
        if not left_out:
            return terrain, model, start
        window += 1.0


def trial_rates(seed: int, trials: int) -> np.ndarray:
    """(trials, 4) uniform rates in [-6, 6]."""
    rng = np.random.default_rng([seed, 2])
    return rng.uniform(-constants.RATE_LIMIT, constants.RATE_LIMIT, (trials, constants.N_MOTORS))
