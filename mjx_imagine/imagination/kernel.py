"""The imagination's one rollout kernel, and the population built on it.

`rollout` is one imagined robot for one second on MJX (or MJX's Warp implementation), with the guards
checked at every physics step. Every jitted program of the package calls it: `imagine_population`
here, the planning cycle (planning/cycle.py), batched episodes (planning/batched.py), calibration's
hypotheses (planning/calibrate.py) and the repeatability study (studies/consistency/runs.py).
Fitness and the guard code come from it alone; frames, limb contacts and the deepest contact are
optional records, so a program that does not ask for one pays nothing for it.

Per-row models (one per episode, per hypothesis) are built inside the caller's vmap (mx.replace with
that row's fields), so the kernel sees one model and one robot.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_imagine import constants
from mjx_imagine.config import StepOptions
from mjx_imagine.physics import guards, mjx_model
from mjx_imagine.task import FORWARD, Task

STEPS_PER_SECOND = constants.FRAME_RATE  # frames recorded per imagined second
# mjx.Data's integration state: all a step reads of the step before (besides its inputs, which a
# rollout holds fixed).
STATE = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "plastic")
START_FIELDS = ("time", "qpos", "qvel", "act", "qacc_warmstart")  # what the real state sets


class Rollout(NamedTuple):
    """One imagined second (under vmap, every field gains the population axis)."""

    qpos: jax.Array  # (nq,) final generalised positions
    fitness: jax.Array  # () the task's score (forward: chassis dx); WORST_FITNESS where flagged
    code: jax.Array  # () int32: the first guard tripped (guards.REASONS), 0 = none
    data: Any  # the final mjx.Data (its STATE fields are the last step's)
    frames: jax.Array | None = None  # (50, nq) qpos at each frame, with record=True
    contacts: jax.Array | None = None  # (50, len(limbs)) contacts of each limb at each frame, with limbs
    deepest: jax.Array | None = None  # () the deepest contact distance over the second (<= 0), with limbs

    @property
    def flagged(self):
        return self.code != guards.OK


def fitness_of(dx, flagged):
    """The paper's fitness: chassis dx in +x; a flagged or non-finite robot gets the worst."""
    return jnp.where(flagged | ~jnp.isfinite(dx), constants.WORST_FITNESS, dx)


def _state(d) -> dict:
    """d's STATE fields (those this MJX version has)."""
    return {k: getattr(d, k) for k in STATE if hasattr(d, k)}


def _zeros_batched_as(x, dtype):
    """Zeros shaped as x and, under vmap, batched as x is (jnp.zeros_like's are shared: a scan
    carrying them would find them batched only after batching its body once, and batch it again)."""
    return jnp.where(False, x, 0).astype(dtype)  # XLA folds the select away


def _warp_overflow(d):
    """bool: this step filled MuJoCo Warp's pooled contact buffer or the robot's constraint rows."""
    impl = mjx_model.impl(d)
    return jnp.any(impl.nacon >= impl.naconmax) | jnp.any(impl.nefc >= impl.njmax)


def _limb_contacts(d, limbs):
    """(len(limbs),) how many active contacts each limb geom has in d."""
    c = mjx_model.contact(d)
    hit = (c.dist < 0)[None, :] & jnp.any(c.geom[None, :, :] == limbs[:, None, None], axis=-1)
    return jnp.sum(hit, axis=1)


def rollout(mx, d0, rates, steps_per_frame: int, options: StepOptions, record: bool = False,
            limbs=None, task: Task = FORWARD) -> Rollout:
    """One imagined robot holding rates (nu,) for one second from d0: (50 frames x steps_per_frame)
    steps, the guards (physics/guards.py) checked at every step; a robot that trips one is flagged.

    options: the mjx backend's step (Physics.step_options; static under jit; MuJoCo Warp ignores it).
    task: what the fitness scores (task.py; static under jit).

    limbs: geom ids whose contacts are counted at every frame (and the deepest contact kept).
    On the mjx backend the scans carry d0 with each step's state written into it, the rest of d0
    left as it came, so under vmap whatever is shared there stays shared. With d0's STATE batched
    (population() broadcasts a shared start), the carry is batched from the first step, and vmap
    batches the scans' bodies, the whole physics step, in one pass rather than two. MuJoCo Warp's
    step keeps its buffers in place: on the warp backend the scans carry its whole Data."""
    from mjx_imagine.physics import pairs  # imports MJX: only where the mjx backend runs

    d = d0.replace(ctrl=rates.astype(d0.ctrl.dtype))
    warp = mjx_model.is_warp(mx)
    physics_step = mjx_model.import_mjx().step if warp else lambda m, d: pairs.step(m, d, options)
    counting = limbs is not None

    def step(carry, _):
        d, code, saturated = carry[:3]
        d_next = physics_step(mx, d)
        new, saturated = guards.step_flags(mx, d_next, saturated)
        extra = ()
        if counting:  # the contacts of this step's data, before its state goes back into the carry
            extra = (_limb_contacts(d_next, limbs), jnp.minimum(carry[4], guards.penetration(d_next)))
        if warp:
            # Contacts or constraint rows left out: this step's physics is incomplete, as bad as NaN.
            new = jnp.where((new == guards.OK) & _warp_overflow(d_next), guards.NONFINITE, new)
        else:
            d_next = d.replace(**_state(d_next))
        return (d_next, guards.first_flag(code, new), saturated) + extra, None

    def frame(carry, _):
        carry, _ = jax.lax.scan(step, carry, None, length=steps_per_frame)
        return carry, (carry[0].qpos if record else None, carry[3] if counting else None)

    init = (d, _zeros_batched_as(d.time, jnp.int32), _zeros_batched_as(d.ctrl, jnp.int32))
    if counting:
        init += (jnp.zeros(limbs.shape, jnp.int32), _zeros_batched_as(d.time, d.qpos.dtype))
    carry, (frames, contacts) = jax.lax.scan(frame, init, None, length=STEPS_PER_SECOND)
    d, code = carry[0], carry[1]
    fitness = fitness_of(task.score(d0.qpos, d.qpos - d0.qpos, rates), code != guards.OK)
    return Rollout(d.qpos, fitness, code, d, frames, contacts, carry[4] if counting else None)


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


def population(mx, d0, rates, steps_per_frame: int, options: StepOptions, record: bool = False,
               sharding=None, task: Task = FORWARD) -> Rollout:
    """rollout() vmapped over rates (p, nu), every robot from the shared start d0. With a sharding,
    the population is padded to a multiple of the device count (copies of the first robot) and
    split across the devices; the padding is dropped again, so exactly p results come back."""
    p = rates.shape[0]
    if sharding is not None:
        pad = -p % sharding.mesh.size
        if pad:
            rates = jnp.concatenate([rates, jnp.broadcast_to(rates[:1], (pad, rates.shape[1]))])
        rates = jax.lax.with_sharding_constraint(rates, sharding)
    # Each robot its own start state (see rollout); the rest of d0 shared.
    n = rates.shape[0]
    starts = {k: jnp.broadcast_to(v, (n, *v.shape)) for k, v in _state(d0).items()}
    out = jax.vmap(lambda s, r: rollout(mx, d0.replace(**s), r, steps_per_frame, options, record,
                                        task=task))(starts, rates)
    return jax.tree.map(lambda a: a[:p], out._replace(data=None))


@functools.partial(jax.jit, static_argnames=("steps_per_frame", "options", "record", "sharding", "task"))
def imagine_population(mx, d0, rates, steps_per_frame: int, options: StepOptions, record: bool = False,
                       sharding=None, task: Task = FORWARD) -> Rollout:
    """population() as one program: compiled once per model structure, population size, options,
    record and task."""
    return population(mx, d0, rates, steps_per_frame, options, record, sharding, task)


@functools.partial(jax.jit, static_argnames=("steps_per_frame", "options"))
def end_states(mx, d0, rates, steps_per_frame: int, options: StepOptions):
    """The final START_FIELDS (each (p, ...)) and guard codes (p,) of p robots holding rates (p, 4)
    for one second from the shared start d0: what a rollout ends in, whole, so that a caller can
    start from it again (realtime.py's predicted start). One program per model structure and p."""
    n = rates.shape[0]
    starts = {k: jnp.broadcast_to(v, (n, *v.shape)) for k, v in _state(d0).items()}

    def one(s, r):
        out = rollout(mx, d0.replace(**s), r, steps_per_frame, options)
        return {k: getattr(out.data, k) for k in START_FIELDS}, out.code

    return jax.vmap(one)(starts, rates)


def start_data(template, state):
    """The real state (world.State) copied into an mjx.Data (the template fixes shapes and dtypes)."""
    dtype = template.qpos.dtype
    return template.replace(**{k: jnp.asarray(getattr(state, k), dtype) for k in START_FIELDS})
