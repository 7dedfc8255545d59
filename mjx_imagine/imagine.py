"""The batched imagination: p copies of the robot, started from the real world's state, each holding
its own motor rates for one second.

    imagination = Imagination(terrain, backend="cpu")
    result = imagination.imagine(world.capture(data), rates)   # rates: (p, 4) -> result.fitness: (p,)

Three backends share that signature:
- mjx: jit(vmap(scan(pairs.step))) (MJX's step with a cap per pair of geom types) with the mjx.Model
  passed as an argument, so one compilation serves every call with the same model structure and
  population size;
- warp: the same jitted program on MJX's Warp implementation (MuJoCo Warp, the `warp` extra; a CUDA
  GPU for speed): the full course and every contact, no window and no caps, since Warp has a real
  broadphase; it ranks candidates nearest to C MuJoCo (benchmarks/RESULTS.md);
- cpu: the same population through mujoco.rollout's thread pool on the float64 C engine.
"""

from __future__ import annotations

import functools
import os
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_imagine import cli, constants, guards, world
from mjx_imagine import window as windowing
from mjx_imagine.terrain import Terrain

BACKENDS = ("auto", "mjx", "warp", "cpu")
STEPS_PER_SECOND = constants.FRAME_RATE  # frames recorded per imagined second
# MuJoCo Warp's preallocated buffers: contacts pooled over the population, and constraint rows per
# robot. 200 robots set down among obstacles used at most 4.3 contacts each and 48 rows for any one
# (results/benchmarks/cpu_warp_backend.log). A robot whose step fills either is flagged, never
# imagined with contacts missing.
WARP_CONTACTS = 32
WARP_NJMAX = 160


class Imagined(NamedTuple):
    """What one imagination call returns (numpy arrays; p = population)."""

    fitness: np.ndarray  # (p,) chassis dx; WORST_FITNESS where flagged
    dx: np.ndarray  # (p,) raw chassis dx (m), NaN where non-finite
    final: np.ndarray  # (p, 3) final chassis (x, z, pitch) in world coordinates
    flagged: np.ndarray  # (p,) bool: non-finite or exploded
    frames: np.ndarray | None = None  # (p, 50, nq) qpos at each 50 Hz frame, when record=True


def resolve_backend(backend: str) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
    if backend == "auto":
        return "mjx" if jax.default_backend() != "cpu" else "cpu"
    if backend == "warp" and not world.import_mjx().warp.WARP_INSTALLED:
        raise cli.BadInput("the warp backend needs warp-lang: pip install -e '.[warp]' in the project")
    return backend


def check_rates(rates) -> np.ndarray:
    """(p, 4) rates within [-6, 6]; raises ValueError otherwise."""
    rates = np.asarray(rates, dtype=np.float64)
    if rates.ndim != 2 or rates.shape[1] != constants.N_MOTORS or rates.shape[0] < 1:
        raise ValueError(f"rates must have shape (p, {constants.N_MOTORS}) with p >= 1, got {rates.shape}")
    if not np.all(np.isfinite(rates)) or np.any(np.abs(rates) > constants.RATE_LIMIT):
        raise ValueError(f"rates must lie in [-{constants.RATE_LIMIT}, {constants.RATE_LIMIT}]")
    return rates


def chassis_offset(model: mujoco.MjModel) -> np.ndarray:
    """Adds to qpos[:3] to give the chassis (x, z, pitch) in world coordinates."""
    b = model.body("chassis").pos
    return np.array([b[0], b[2], 0.0])


def fitness_of(dx, flagged):
    """The paper's fitness: chassis dx in +x; a flagged robot gets the worst."""
    return jnp.where(flagged | ~jnp.isfinite(dx), constants.WORST_FITNESS, dx)


# ------------------------------------------------------------------------------------------------
# mjx backend


def _warp_overflow(d):
    """bool: this step filled MuJoCo Warp's pooled contact buffer or the robot's constraint rows."""
    impl = d._impl
    return jnp.any(impl.nacon >= impl.naconmax) | jnp.any(impl.nefc >= impl.njmax)


# mjx.Data's integration state: all a step reads of the step before (besides its inputs, which a
# rollout holds fixed).
STATE = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "plastic")


def _state(d) -> dict:
    """d's STATE fields (those this MJX version has)."""
    return {k: getattr(d, k) for k in STATE if hasattr(d, k)}


def _zeros_batched_as(x, dtype):
    """Zeros shaped as x and, under vmap, batched as x is (jnp.zeros_like's are shared: a scan
    carrying them would find them batched only after batching its body once, and batch it again)."""
    return jnp.where(False, x, 0).astype(dtype)  # XLA folds the select away


def _rollout_one(mx, d0, rates, steps_per_frame: int, record: bool):
    """One imagined robot for one second: (50 frames x steps_per_frame) mjx steps, with the guards
    (guards.py) checked at every step; a robot that trips one is flagged.

    On the mjx backend the scans carry d0 with each step's state written into it, the rest of d0
    left as it came, so under vmap whatever is shared there stays shared. With d0's STATE batched
    (rollout_population broadcasts a shared start), the carry is batched from the first step, and
    vmap batches the scans' bodies, the whole physics step, in one pass rather than two. MuJoCo
    Warp's step keeps its buffers in place: on the warp backend the scans carry its whole Data."""
    from mjx_imagine import pairs  # imports MJX: only where the mjx backend runs

    d = d0.replace(ctrl=rates.astype(d0.ctrl.dtype))
    warp = world.is_warp(mx)
    physics_step = world.import_mjx().step if warp else pairs.step

    def step(carry, _):
        d, code, saturated = carry
        d_next = physics_step(mx, d)
        new, saturated = guards.step_flags(mx, d_next, saturated)
        if warp:
            # Contacts or constraint rows left out: this step's physics is incomplete, as bad as NaN.
            new = jnp.where((new == guards.OK) & _warp_overflow(d_next), guards.NONFINITE, new)
        else:
            d_next = d.replace(**_state(d_next))
        return (d_next, guards.first_flag(code, new), saturated), None

    def frame(carry, _):
        carry, _ = jax.lax.scan(step, carry, None, length=steps_per_frame)
        return carry, (carry[0].qpos if record else None)

    init = (d, _zeros_batched_as(d.time, jnp.int32), _zeros_batched_as(d.ctrl, jnp.int32))
    (d, code, _), frames = jax.lax.scan(frame, init, None, length=STEPS_PER_SECOND)
    return d.qpos, code != guards.OK, frames


def population_sharding(devices: int | None = None):
    """A NamedSharding of the population axis over the first `devices` devices (all local devices
    of every host after jax.distributed.initialize), or None with a single device."""
    available = jax.devices()
    n = len(available) if devices is None else devices
    if not 1 <= n <= len(available):
        raise ValueError(f"devices must be between 1 and {len(available)}, got {n}")
    if n == 1:
        return None
    mesh = jax.sharding.Mesh(np.array(available[:n]), ("population",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("population"))


def rollout_population(mx, d0, rates, steps_per_frame: int, record: bool, sharding=None):
    """vmap of _rollout_one over rates (p, 4). With a sharding, the population is padded to a
    multiple of the device count (copies of the first robot) and split across the devices; the
    padding is dropped again, so exactly p results come back."""
    p = rates.shape[0]
    if sharding is not None:
        pad = -p % sharding.mesh.size
        if pad:
            rates = jnp.concatenate([rates, jnp.broadcast_to(rates[:1], (pad, rates.shape[1]))])
        rates = jax.lax.with_sharding_constraint(rates, sharding)
    # Each robot its own start state (see _rollout_one); the rest of d0 shared.
    n = rates.shape[0]
    starts = {k: jnp.broadcast_to(v, (n, *v.shape)) for k, v in _state(d0).items()}
    out = jax.vmap(lambda s, r: _rollout_one(mx, d0.replace(**s), r, steps_per_frame, record))(starts, rates)
    return jax.tree.map(lambda a: a[:p], out)


@functools.partial(jax.jit, static_argnames=("steps_per_frame", "record", "sharding"))
def imagine_mjx(mx, d0, rates, steps_per_frame: int, record: bool = False, sharding=None):
    """rates: (p, 4) -> (final qpos (p, nq), flagged (p,), frames (p, 50, nq) or None).

    d0 is an mjx.Data holding the start state, shared (not batched) by the whole population."""
    return rollout_population(mx, d0, rates, steps_per_frame, record, sharding)


START_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart")  # what the real state sets


def mjx_start(mx, template, state: world.State):
    """The real state copied into an mjx.Data (the template fixes shapes and dtypes)."""
    dtype = template.qpos.dtype
    return template.replace(**{k: jnp.asarray(getattr(state, k), dtype) for k in START_FIELDS})


# ------------------------------------------------------------------------------------------------
# cpu backend


_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def full_state(model: mujoco.MjModel, data: mujoco.MjData, state: world.State) -> np.ndarray:
    world.restore(model, data, state)
    out = np.empty(mujoco.mj_stateSize(model, _FULL))
    mujoco.mj_getState(model, data, out, _FULL)
    return out


# ------------------------------------------------------------------------------------------------


class Imagination:
    """The robot's imagination of one terrain: a model per backend and a batched `imagine`."""

    def __init__(self, terrain: Terrain, physics: world.Physics = world.IMAGINED,
                 backend: str = "auto", nthread: int | None = None, devices: int | None = None,
                 window: float | str | None = "auto", slots: tuple[int, int] | None = None):
        """devices: how many JAX devices the mjx backend spreads the population over (default
        all); nthread: the cpu backend's threads (default all cores); window: half-width (m) of
        the obstacle window, None for the full course, "auto" for a window on the mjx backend only
        (C MuJoCo and MuJoCo Warp have a real broadphase and gain nothing from it); slots: (box,
        sphere) slot counts, to give several terrains one compiled program (default: the kind's)."""
        self.terrain = terrain
        self.physics = physics
        self.backend = resolve_backend(backend)
        if window == "auto":
            window = windowing.HALF_WIDTH if self.backend == "mjx" else None
        self.window = None
        if window and self.backend != "mjx":
            # C MuJoCo's broad and mid phase cache the static geoms' bounds at compile time (and
            # already skip distant pairs), so slots moved at run time would be culled wrongly.
            raise ValueError(f"obstacle windowing is for the mjx backend; the {self.backend} backend "
                             "has a broadphase")
        if self.backend == "warp":
            if devices not in (None, 1):
                raise ValueError("the warp backend runs on one device")
            # With the guards' sensors: the first, a contact sensor, gives each world its deepest
            # contact (guards.penetration).
            self.model = world.compile_world(terrain, physics, guard_sensors=True)
        elif window:
            need = windowing.slots_for(terrain, window)
            slots = need if slots is None else (max(slots[0], need[0]), max(slots[1], need[1]))
            self.model = world.imagination_model(windowing.slot_terrain(terrain, slots), physics)
            self.window = windowing.Window(terrain, self.model, window)
        else:
            self.model = world.imagination_model(terrain, physics)
        self.offset = chassis_offset(self.model)
        self.steps_per_frame = physics.steps_per_frame
        self.nstep = self.steps_per_frame * STEPS_PER_SECOND
        if self.backend == "mjx":
            mjx = world.import_mjx()
            self.mx = world.put_model(self.model)  # not Warp, whatever MJX_GPU_DEFAULT_WARP says
            self.template = mjx.make_data(self.mx)
            self.sharding = population_sharding(devices)
            self.devices = 1 if self.sharding is None else self.sharding.mesh.size
            self.mx, self.template = self.place((self.mx, self.template))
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
        return f"cpu ({self.nthread} threads)"

    def reput(self) -> None:
        """The warp backend's mjx.Model from self.model again, after its fields were changed."""
        mx = world.import_mjx().put_model(self.model, impl="warp")
        # Warp prints from its kernels when the 4 solver iterations end short of tolerance (the
        # imagination's chosen effort) or a buffer fills (flagged instead: _warp_overflow).
        self.mx = mx.replace(opt=mx.opt.replace(_impl=mx.opt._impl.replace(warn_overflow=0)))

    def template_for(self, population: int):
        """The mjx.Data a population starts from (the warp backend's depends on its size)."""
        if self.backend != "warp":
            return self.template
        if population not in self._templates:
            self._templates[population] = world.import_mjx().make_data(
                self.model, impl="warp", naconmax=population * WARP_CONTACTS, njmax=WARP_NJMAX)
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
        return self.place(mjx_start(self.mx, self.template_for(population), state))

    def retarget(self, terrain: Terrain) -> None:
        """Imagines another terrain with the same model and compiled program: windowed only, and
        the terrain must fit the slots."""
        if self.window is None:
            raise ValueError("only a windowed imagination can change terrain without rebuilding")
        need = windowing.slots_for(terrain, self.window.half_width)
        if need[0] > len(self.window.box_ids) or need[1] > len(self.window.sphere_ids):
            raise ValueError(f"terrain needs {need} obstacle slots, the imagination has "
                             f"{(len(self.window.box_ids), len(self.window.sphere_ids))}")
        self.terrain = terrain
        self.window = windowing.Window(terrain, self.model, self.window.half_width)

    def follow(self, state: world.State) -> None:
        """Centres the obstacle window (if any) on the chassis: traced fields only, no recompile."""
        if self.window is None:
            return
        x = float(state.qpos[0] + self.offset[0])
        if self.window.centre == x:
            return
        fields = self.window.fields(x)
        for name, value in fields.items():
            getattr(self.model, name)[:] = value
        if self.backend == "mjx":
            dtype = self.mx.geom_pos.dtype
            self.mx = self.place(self.mx.replace(
                **{k: jnp.asarray(v, dtype) for k, v in fields.items()}))

    def close(self):
        if self.backend == "cpu" and self._pool is not None:
            self._pool.close()
            self._pool = None

    def imagine(self, state: world.State, rates, record: bool = False) -> Imagined:
        """rates: (p, 4) in [-6, 6], held for one second from `state`."""
        rates = check_rates(rates)
        if self.backend in ("mjx", "warp"):
            d0 = self.start(state, len(rates))
            qpos, flagged, frames = imagine_mjx(self.mx, d0, self.place(jnp.asarray(rates)),
                                                self.steps_per_frame, record, self.sharding)
            qpos = np.asarray(qpos, np.float64)
            flagged = np.asarray(flagged)
            frames = None if frames is None else np.asarray(frames, np.float64)
        else:
            qpos, flagged, frames = self._imagine_cpu(state, rates, record)
        dx = qpos[:, 0] - state.qpos[0]
        flagged = flagged | ~np.isfinite(dx)
        fitness = np.asarray(fitness_of(jnp.asarray(dx), jnp.asarray(flagged)), np.float64)
        final = qpos[:, :3] + self.offset
        return Imagined(fitness, dx, final, flagged, frames)

    def _imagine_cpu(self, state, rates, record):
        self.follow(state)
        init = full_state(self.model, self._scratch, state)
        control = np.ascontiguousarray(rates[:, None, :])
        states, _ = self._pool.rollout(
            self.model, self._datas, init[None], control, nstep=self.nstep,
            initial_warmstart=state.qacc_warmstart[None])
        qpos = states[:, -1, self._qpos]
        qvel = states[:, :, self._qvel]
        # C MuJoCo resets a diverging simulation (time jumps back); count that as an explosion too.
        times = states[:, :, 0]
        reset = np.any(np.diff(times, axis=1) <= 0, axis=1) | (times[:, 0] <= state.time)
        with np.errstate(invalid="ignore"):
            peak = np.max(np.abs(qvel), axis=(1, 2))
        # A motor pinned at its force limit too long (from the states: rollout has no forces).
        p = len(rates)
        ctrl = np.broadcast_to(rates[:, None, :], (p, self.nstep, rates.shape[1]))
        qvel_before = np.concatenate(
            [np.broadcast_to(state.qvel, (p, 1, self.model.nv)), qvel[:, :-1]], axis=1)
        with np.errstate(invalid="ignore"):
            pinned = guards.saturated_too_long(
                guards.servo_saturation(self.model, ctrl, qvel_before), self.model.opt.timestep)
        flagged = reset | ~np.isfinite(peak) | (peak > constants.MAX_SPEED) | \
            ~np.all(np.isfinite(qpos), axis=1) | pinned
        frames = states[:, self.steps_per_frame - 1::self.steps_per_frame, self._qpos] if record else None
        return qpos, flagged, frames
