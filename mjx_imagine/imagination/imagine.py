"""The batched imagination: p copies of the robot, started from the real world's state, each holding
its own motor rates for one second.

    imagination = Imagination(terrain, backend="cpu")
    result = imagination.imagine(world.capture(data), rates)   # rates: (p, nu) -> result.fitness: (p,)

The robot (robot.py) defaults to the tumblebot (nu = 4 motors) and the task (task.py) to forward:
fitness is the chassis's dx.

Three backends share that signature:
- mjx: the rollout kernel (kernel.py: jit(vmap(scan(pairs.step)))) with the mjx.Model passed as an
  argument, so one compilation serves every call with the same model structure and population size;
- warp: the same kernel on MJX's Warp implementation (MuJoCo Warp, the `warp` extra; a CUDA GPU for
  speed): the full course and every contact, no window and no caps, since Warp has a real
  broadphase; it ranks candidates nearest to C MuJoCo (benchmarks/RESULTS.md);
- cpu: the same population through mujoco.rollout's thread pool on the float64 C engine (cpu.py);
- fused: the whole population's second as one Warp kernel, a few threads a robot at small p,
  MuJoCo's physics for planar models written out (fused.py, physics/fused/): a CUDA GPU where Warp
  finds one, else Warp's CPU device. The full course, every contact.
"""

from __future__ import annotations

import importlib.util
import math
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_imagine import constants, world
from mjx_imagine import robot as robots
from mjx_imagine import task as tasks
from mjx_imagine.config import BACKENDS, IMAGINED, Physics
from mjx_imagine.errors import InputError
from mjx_imagine.imagination import cost, cpu, kernel, knobs
from mjx_imagine.imagination import window as windowing
from mjx_imagine.physics import mjx_model
from mjx_imagine.terrain import Terrain

# MuJoCo Warp's preallocated buffers: contacts pooled over the population, and constraint rows per
# robot. 200 robots set down among obstacles used at most 4.3 contacts each and 48 rows for any one
# (results/benchmarks/cpu_warp_backend.log). A robot whose step fills either is flagged, never
# imagined with contacts missing.
WARP_CONTACTS = 32


WARP_NJMAX = 160


class Imagined(NamedTuple):
    """What one imagination call returns (numpy arrays; p = population)."""

    fitness: np.ndarray  # (p,) the task's score (forward: chassis dx); WORST_FITNESS where flagged
    dx: np.ndarray  # (p,) raw chassis dx (m), NaN where non-finite
    final: np.ndarray  # (p, 3) final chassis (x, z, pitch) in world coordinates
    flagged: np.ndarray  # (p,) bool: non-finite or exploded
    frames: np.ndarray | None = None  # (p, 50, nq) qpos at each 50 Hz frame, when record=True


def resolve_backend(backend: str, population: int | None = None, generations: int = 4,
                    moves: int = cost.RUN_MOVES, cached: bool = False, platform: str | None = None,
                    cores: int | None = None) -> str:
    """The backend to run: `backend`, or for "auto" the cheapest of cpu, mjx (on an accelerator) and
    fused (with warp-lang: on a GPU, or on Warp's CPU device without an accelerator) for a run of
    `moves` planned moves of g = generations and p = population on this machine (cost.py: its
    rule and the figures it rests on); cached: the persistent compilation cache holds programs.
    Without a population (the library's Imagination(backend="auto")), an accelerator means mjx.
    platform and cores default to JAX's default backend and this machine's cores."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
    if backend == "auto":
        platform = jax.default_backend() if platform is None else platform
        if population is None:
            return "mjx" if platform != "cpu" else "cpu"
        return cost.choose(population, generations, moves, platform, cores or os.cpu_count() or 1, cached,
                           fused=importlib.util.find_spec("warp") is not None)
    if backend == "warp" and not mjx_model.import_mjx().warp.WARP_INSTALLED:
        raise InputError("the warp backend needs warp-lang: pip install -e '.[warp]' in the project")
    if backend == "fused" and importlib.util.find_spec("warp") is None:
        raise InputError("the fused backend needs warp-lang: pip install -e '.[warp]' in the project")
    return backend


def backend_for_run(backend: str, population: int, generations: int, max_seconds: float,
                    cached: bool = False) -> str:
    """resolve_backend for one run of up to max_seconds moves (at most cost.RUN_MOVES counted)."""
    moves = max(1, min(cost.RUN_MOVES, math.ceil(max_seconds)))
    return resolve_backend(backend, population, generations, moves, cached)


def check_rates(rates, robot: robots.Robot | None = None) -> np.ndarray:
    """(p, nu) rates within the robot's bounds (the tumblebot's: (p, 4) in [-6, 6]); raises
    ValueError otherwise."""
    rates = np.asarray(rates, dtype=np.float64)
    n = constants.N_MOTORS if robot is None else robot.motor_count
    if rates.ndim != 2 or rates.shape[1] != n or rates.shape[0] < 1:
        raise ValueError(f"rates must have shape (p, {n}) with p >= 1, got {rates.shape}")
    if robot is None:
        if not np.all(np.isfinite(rates)) or np.any(np.abs(rates) > constants.RATE_LIMIT):
            raise ValueError(f"rates must lie in [-{constants.RATE_LIMIT}, {constants.RATE_LIMIT}]")
    elif not np.all(np.isfinite(rates)) or np.any(rates < robot.low) or np.any(rates > robot.high):
        raise ValueError(f"rates must lie within the motors' ctrlrange, low {list(robot.low)}, "
                         f"high {list(robot.high)}")
    return rates


def clip_rates(rates, robot: robots.Robot) -> np.ndarray:
    """rates (..., nu) clipped to the robot's bounds, in float64 (float32 rates from JAX can round
    a hair past a bound when widened)."""
    return np.clip(np.asarray(rates, np.float64), robot.low, robot.high)


def chassis_offset(model: mujoco.MjModel) -> np.ndarray:
    """Adds to qpos[:3] to give the chassis (x, z, pitch) in world coordinates: the root body's
    position (the robot's first body, robot.py)."""
    b = model.body_pos[1]
    return np.array([b[0], b[2], 0.0])


class Imagination:
    """The robot's imagination of one terrain: a model per backend and a batched `imagine`."""

    def __init__(self, terrain: Terrain, physics: Physics = IMAGINED,
                 backend: str = "auto", nthread: int | None = None, devices: int | None = None,
                 window: float | str | None = "auto", slots: tuple[int, ...] | None = None,
                 warp_contacts: int | None = None, warp_njmax: int | None = None,
                 robot: robots.Robot | str | None = None, task: tasks.Task | str | None = None):
        """robot: a robot.Robot, a shipped robot's name or a robot file (default the tumblebot);
        task: a task.Task or its spec (default forward); devices: how many JAX devices the mjx
        backend spreads the population over (default all); nthread: the cpu backend's threads (default all cores); window: half-width (m) of
        the obstacle window, None for the full course, "auto" for a window on the mjx backend only
        (C MuJoCo and MuJoCo Warp have a real broadphase and gain nothing from it); slots: (box,
        sphere[, capsule]) slot counts, to give several terrains one compiled program (default:
        the kind's);
        warp_contacts, warp_njmax: the warp backend's buffers, contacts per robot (pooled over the
        population) and constraint rows per robot (default WARP_CONTACTS and WARP_NJMAX)."""
        for name, size in (("warp_contacts", warp_contacts), ("warp_njmax", warp_njmax)):
            if size is not None and size < 1:
                raise ValueError(f"{name} must be >= 1, got {size}")
        self.warp_contacts, self.warp_njmax = warp_contacts, warp_njmax
        self.terrain = terrain
        self.robot = robots.resolve(robot)
        physics = robots.fit_caps(physics, self.robot)  # the mjx backend's caps: the robot's own
        self.physics = physics
        self.backend = resolve_backend(backend)
        if window == "auto":
            window = windowing.half_width_for(self.robot.reach) if self.backend == "mjx" else None
        self.window = None
        self.window_centre = None  # where the window's obstacles were last placed (follow)
        if window and self.backend != "mjx":
            # C MuJoCo's broad and mid phase cache the static geoms' bounds at compile time (and
            # already skip distant pairs), so slots moved at run time would be culled wrongly.
            raise ValueError(f"obstacle windowing is for the mjx backend; the {self.backend} backend "
                             "has a broadphase")
        if self.backend in ("warp", "fused"):
            if devices not in (None, 1):
                raise ValueError(f"the {self.backend} backend runs on one device")
        if self.backend == "fused":
            self.model = world.imagination_model(terrain, physics, self.robot)
        elif self.backend == "warp":
            # With the guards' sensors: the first, a contact sensor, gives each world its deepest
            # contact (guards.penetration).
            self.model = world.compile_world(terrain, physics, guard_sensors=True, robot=self.robot)
        elif window:
            need = windowing.slots_for(terrain, window)
            slots = need if slots is None else windowing.merge_slots(slots, need)
            self.model = world.imagination_model(windowing.slot_terrain(terrain, slots), physics, self.robot)
            self.window = windowing.Window(terrain, self.model, window)
        else:
            self.model = world.imagination_model(terrain, physics, self.robot)
        self.offset = chassis_offset(self.model)
        self.task = tasks.parse(tasks.FORWARD if task is None else task).placed(self.offset[0])
        self.bounds = self.robot.bounds
        self.steps_per_frame = physics.steps_per_frame
        self.options = physics.step_options  # the mjx step's structure: fixed for this imagination
        self.nstep = self.steps_per_frame * kernel.STEPS_PER_SECOND
        if self.backend == "mjx":
            mjx = mjx_model.import_mjx()
            self.mx = mjx_model.put_model(self.model, physics)  # not Warp, whatever MJX_GPU_DEFAULT_WARP says
            self.template = mjx.make_data(self.mx)
            self.sharding = kernel.population_sharding(devices)
            self.devices = 1 if self.sharding is None else self.sharding.mesh.size
            self.mx, self.template = self.place((self.mx, self.template))
        elif self.backend == "fused":
            from mjx_imagine.imagination.fused import Fused

            self.devices = 1
            self.fused = Fused(self.model)
        elif self.backend == "warp":
            import warp

            warp.config.log_level = warp.LOG_WARNING  # no banner on stdout when Warp starts
            self.sharding, self.devices = None, 1
            self._templates = {}  # population -> mjx.Data: Warp sizes its contact pool by it
            self.reput()
        else:
            self.devices = 1
            self.nthread = nthread or os.cpu_count() or 1
            self._pool = mj_rollout.Rollout(nthread=self.nthread)
            self._datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
            self._scratch = mujoco.MjData(self.model)
            # Offsets of qpos and qvel inside a full physics state vector (time comes first).
            self._qpos = slice(1, 1 + self.model.nq)
            self._qvel = slice(1 + self.model.nq, 1 + self.model.nq + self.model.nv)

    @property
    def device(self) -> str:
        if self.backend == "mjx":
            return f"{jax.devices()[0].device_kind} x {self.devices}"
        if self.backend == "warp":
            return f"{jax.devices()[0].device_kind} x 1 (MuJoCo Warp)"
        if self.backend == "fused":
            d = self.fused.device
            return f"{d.name} x 1 (fused Warp kernel)" if d.is_cuda else \
                f"cpu (fused Warp kernel, {self.fused.threads} threads)"
        return f"cpu ({self.nthread} threads)"

    def reput(self) -> None:
        """The warp backend's mjx.Model from self.model again, after its fields were changed."""
        mx = mjx_model.import_mjx().put_model(self.model, impl="warp")
        # Warp prints from its kernels when the 4 solver iterations end short of tolerance (the
        # imagination's chosen effort) or a buffer fills (flagged instead: _warp_overflow).
        self.mx = mx.replace(opt=mjx_model.with_impl(mx.opt, warn_overflow=0))

    def template_for(self, population: int):
        """The mjx.Data a population starts from (the warp backend's depends on its size)."""
        if self.backend != "warp":
            return self.template
        if population not in self._templates:
            contacts = self.warp_contacts or WARP_CONTACTS
            self._templates[population] = mjx_model.import_mjx().make_data(
                self.model, impl="warp", naconmax=population * contacts, njmax=self.warp_njmax or WARP_NJMAX)
        return self._templates[population]

    def place(self, tree):
        """Replicates arrays over the devices the population is sharded on (no-op on one)."""
        if self.backend != "mjx" or self.sharding is None:
            return tree
        replicated = jax.sharding.NamedSharding(self.sharding.mesh, jax.sharding.PartitionSpec())
        return jax.device_put(tree, replicated)

    def start(self, state: world.State, population: int | None = None):
        """The real state as the mjx.Data every imagined robot starts from (the warp backend needs
        the population's size)."""
        self.follow(state)
        return self.place(kernel.start_data(self.template_for(population), state))

    def retarget(self, terrain: Terrain) -> None:
        """Imagines another terrain with the same model and compiled program: windowed only, and
        the terrain must fit the slots."""
        if self.window is None:
            raise ValueError("only a windowed imagination can change terrain without rebuilding")
        if not self.window.fits(terrain):
            w = self.window
            raise ValueError(f"terrain needs {windowing.slots_for(terrain, w.half_width)} obstacle slots, the "
                             f"imagination has {(len(w.box_ids), len(w.sphere_ids), len(w.capsule_ids))}")
        self.terrain = terrain
        self.window = windowing.Window(terrain, self.model, self.window.half_width)
        self.window_centre = None

    def follow(self, state: world.State) -> None:
        """Centres the obstacle window (if any) on the chassis: traced fields only, no recompile."""
        if self.window is None:
            return
        x = float(state.qpos[0] + self.offset[0])
        if self.window_centre == x:
            return
        fields = self.window.fields(x)
        self.window_centre = x
        for name, value in fields.items():
            getattr(self.model, name)[:] = value
        if self.backend == "mjx":
            dtype = self.mx.geom_pos.dtype
            self.mx = self.place(self.mx.replace(
                **{k: jnp.asarray(v, dtype) for k, v in fields.items()}))

    def set_physics(self, physics: Physics) -> None:
        """Imagines with the gravity, friction and viscosity of `physics` from now on (every
        backend; no recompilation unless an mjx imagination without fluid meets a positive
        viscosity for the first time). The warp backend's calibration hypotheses run on C MuJoCo."""
        g, mu, nu = physics.gravity, physics.friction, physics.viscosity
        if self.backend == "mjx":
            needs_fluid = nu > 0 and not knobs.has_fluid(self.mx)
            nu_model = max(nu, knobs.VISCOSITY_FLOOR) if (needs_fluid or knobs.has_fluid(self.mx)) else nu
            knobs.set_knobs(self.model, g, mu, nu_model)
            if needs_fluid:
                self._put()
            else:
                self.mx = knobs.replace_knobs(self.mx, (g, mu, nu_model))
        else:
            knobs.set_knobs(self.model, g, mu, nu)
            if self.backend == "warp":
                self.reput()
            elif self.backend == "fused":
                self.fused.refresh(self.model)
        self.physics = robots.fit_caps(physics, self.robot)

    def ensure_fluid(self) -> None:
        """An mjx imagination that can be given a viscosity later without recompiling again."""
        if self.backend == "mjx" and not knobs.has_fluid(self.mx):
            self.model.opt.viscosity = max(self.model.opt.viscosity, knobs.VISCOSITY_FLOOR)
            self._put()

    def _put(self) -> None:
        """The mjx backend's mjx.Model and start template from self.model again."""
        self.mx = mjx_model.put_model(self.model, self.physics)
        self.template = mjx_model.import_mjx().make_data(self.mx)

    def close(self):
        if self.backend == "cpu" and self._pool is not None:
            self._pool.close()
            self._pool = None

    def imagine(self, state: world.State, rates, record: bool = False) -> Imagined:
        """rates: (p, nu) within the motors' bounds ([-6, 6] for the tumblebot), held for one
        second from `state`."""
        rates = check_rates(rates, self.robot)
        if self.backend in ("mjx", "warp"):
            d0 = self.start(state, len(rates))
            out = kernel.imagine_population(self.mx, d0, self.place(jnp.asarray(rates)),
                                            self.steps_per_frame, self.options, record, self.sharding,
                                            self.task)
            qpos = np.asarray(out.qpos, np.float64)
            flagged = np.asarray(out.flagged)
            frames = None if out.frames is None else np.asarray(out.frames, np.float64)
        elif self.backend == "fused":
            qpos, flagged, frames = self.fused.imagine(state, rates, record, self.steps_per_frame)
        else:
            qpos, flagged, frames = self._imagine_cpu(state, rates, record)
        dx = qpos[:, 0] - state.qpos[0]
        flagged = flagged | ~np.isfinite(dx)
        if self.task.default:
            score = jnp.asarray(dx)  # the float64 dx rounded once
        elif self.backend in ("mjx", "warp"):
            score = out.fitness  # the kernel's own: the task's score
        else:  # the same score as the kernel's, from the last frame
            score = jax.vmap(self.task.score, (None, 0, 0))(
                jnp.asarray(state.qpos), jnp.asarray(qpos - state.qpos), jnp.asarray(rates))
        fitness = np.asarray(kernel.fitness_of(score, jnp.asarray(flagged)), np.float64)
        final = qpos[:, :3] + self.offset
        return Imagined(fitness, dx, final, flagged, frames)

    def end_state(self, state: world.State, rates) -> world.State:
        """The state one imagined robot ends in after holding `rates` (4,) for one second from
        `state`, on this imagination's own engine and model: the cpu backend's rollout (the same
        numbers bit for bit, the solver's warm start included), the mjx and warp backends' kernel,
        the fused backend's.
        Never C MuJoCo on the mjx backend's windowed model: C MuJoCo's midphase keeps the bounding
        volumes it built for the parked slots at compile time, so it misses contacts with the
        obstacles the window moved in (the reason the cpu backend refuses a window)."""
        rates = clip_rates(rates, self.robot)
        check_rates(rates[None], self.robot)
        if self.backend == "cpu":
            data = mujoco.MjData(self.model)
            world.restore(self.model, data, state)
            data.ctrl[:] = rates
            for _ in range(self.nstep):
                mujoco.mj_step(self.model, data)
            return world.capture(data)
        if self.backend == "fused":
            qpos, qvel, warm = self.fused.end_state(state, rates, self.steps_per_frame)
            time = state.time + self.nstep * float(self.model.opt.timestep)
            return world.State(time, qpos, qvel, np.asarray(state.act, np.float64), warm)
        d0 = self.start(state, 1)
        fields, _ = kernel.end_states(self.mx, d0, self.place(jnp.asarray(rates[None], d0.qpos.dtype)),
                                      self.steps_per_frame, self.options)
        out = {k: np.asarray(v[0], np.float64) for k, v in fields.items()}
        # The real world's clock, in float64: float32 time is a few microseconds off after a minute.
        time = state.time + self.nstep * float(self.model.opt.timestep)
        return world.State(time, out["qpos"], out["qvel"], out["act"], out["qacc_warmstart"])

    def _imagine_cpu(self, state, rates, record):
        self.follow(state)
        init = cpu.full_state(self.model, self._scratch, state)
        control = np.ascontiguousarray(rates[:, None, :])
        states, _ = self._pool.rollout(
            self.model, self._datas, init[None], control, nstep=self.nstep,
            initial_warmstart=state.qacc_warmstart[None])
        qpos = states[:, -1, self._qpos]
        flagged = cpu.flagged(self.model, states, rates, state)
        frames = states[:, self.steps_per_frame - 1::self.steps_per_frame, self._qpos] if record else None
        return qpos, flagged, frames

