"""The study's runs: one trial's repeats on float64 C MuJoCo (run_cpu), and every trial's repeats on
MJX as one vmapped batch per repeat (MjxStudy, over the rollout kernel), reset by a mode between
repeats. A run is named engine/mode, with "#2" for the second run on an accelerator (cpu-pgs/partial,
mjx/full#2)."""

from __future__ import annotations

import copy
import functools
import time
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_imagine import constants
from mjx_imagine.config import Physics, StepOptions
from mjx_imagine.imagination import kernel
from mjx_imagine.physics import guards, mjx_model
from mjx_imagine.studies.consistency.options import BACKENDS, MODES, SOLVER_NAMES  # noqa: F401 (re-exported)
from mjx_imagine.studies.consistency.scene import Start, limb_contacts, limb_ids, limb_qpos, progress

FRAMES = constants.FRAME_RATE  # frames per one-second repeat (frame 0 is the start, so 51 points)
PERTURBATION = 1e-7  # m or rad: the perturbed mode's nudge of each qpos
SOLVERS = {name: getattr(mujoco.mjtSolver, f"mjSOL_{name.upper()}") for name in SOLVER_NAMES}


def engine_of(name: str) -> str:
    """cpu-pgs/partial#2 -> cpu-pgs"""
    return name.split("/")[0]


def mode_of(name: str) -> str:
    """cpu-pgs/partial#2 -> partial"""
    return name.split("/")[1].split("#")[0]


def runs_in_order(runs) -> list[str]:
    """cpu, cpu-pgs, mjx; full, partial, perturbed; a second run after the first."""
    def key(n):
        e, m = engine_of(n), mode_of(n)
        return (BACKENDS.index(e.split("-")[0]) if e.split("-")[0] in BACKENDS else 9, e,
                "#" in n, MODES.index(m) if m in MODES else 9)
    return sorted(runs, key=key)


# ------------------------------------------------------------------------------------------------
# Recordings


class Recording(NamedTuple):
    """One trial's repeats (R repeats, F = 50 frames; index 0 of the frame axis is the start)."""

    pose: np.ndarray  # (R, F + 1, 3) chassis x, z, pitch (m, m, rad), world coordinates
    angles: np.ndarray  # (R, F + 1, 4) limb hinge angles (rad), world.LIMBS order
    contacts: np.ndarray  # (R, F + 1, 4) contact points per limb
    guard: np.ndarray  # (R,) int: guards.REASONS index of the first failed check, 0 = none
    deepest: np.ndarray  # (R,) deepest contact distance in the repeat (m, <= 0)

    @property
    def dx(self) -> np.ndarray:
        return self.pose[:, -1, 0] - self.pose[:, 0, 0]

    @property
    def dy(self) -> np.ndarray:
        return self.pose[:, -1, 1] - self.pose[:, 0, 1]


def _frame0(model, start: Start, offset, qadr, repeats):
    d = start.data
    pose = np.broadcast_to(d.qpos[:3] + offset, (repeats, 3))
    angles = np.broadcast_to(d.qpos[qadr], (repeats, 4))
    contacts = np.broadcast_to(limb_contacts(model, d), (repeats, 4))
    return pose, angles, contacts


def _nudge(rng, nq) -> np.ndarray:
    return rng.uniform(-PERTURBATION, PERTURBATION, nq)


def run_cpu(model: mujoco.MjModel, start: Start, rates, repeats: int, mode: str,
            seed: int = 0) -> Recording:
    """`repeats` one-second moves with `rates` (4,) on float64 C MuJoCo, reset by `mode` between
    repeats. One data object runs all repeats, as a real engine instance would."""
    from mjx_imagine.imagination.imagine import chassis_offset

    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}")
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, start.data, state, spec)
    qpos0, qvel0 = start.data.qpos.copy(), start.data.qvel.copy()
    offset, qadr, limbs = chassis_offset(model), limb_qpos(model), limb_ids(model)
    spf = round(constants.MOVE_SECONDS / model.opt.timestep) // FRAMES
    rng = np.random.default_rng([seed, 3])

    pose = np.empty((repeats, FRAMES + 1, 3))
    angles = np.empty((repeats, FRAMES + 1, 4))
    contacts = np.empty((repeats, FRAMES + 1, 4), np.int64)
    pose[:, 0], angles[:, 0], contacts[:, 0] = _frame0(model, start, offset, qadr, repeats)
    guard = np.zeros(repeats, np.int64)
    deepest = np.zeros(repeats)

    d = copy.copy(start.data)
    for r in range(repeats):
        if r == 0 or mode in ("full", "perturbed"):
            mujoco.mj_setState(model, d, state, spec)
            if mode == "perturbed" and r > 0:
                d.qpos[:] += _nudge(rng, model.nq)
        else:  # partial: positions and velocities only; everything else is left from repeat r - 1
            d.qpos[:] = qpos0
            d.qvel[:] = qvel0
        d.ctrl[:] = rates
        for w in range(mujoco.mjtWarning.mjNWARNING):
            d.warning[w].number = 0
        saturated = guards.fresh(model)
        for f in range(1, FRAMES + 1):
            for _ in range(spf):
                mujoco.mj_step(model, d)
                ok, reason, saturated = guards.check(model, d, saturated)
                if not ok and not guard[r]:
                    guard[r] = guards.REASONS.index(reason.split(":")[0])
                deepest[r] = min(deepest[r], guards.deepest(d))
            pose[r, f] = d.qpos[:3] + offset
            angles[r, f] = d.qpos[qadr]
            g = d.contact.geom[:d.ncon]
            contacts[r, f] = [np.sum(np.any(g == i, axis=1)) for i in limbs]
    return Recording(pose, angles, contacts, guard, deepest)


# ------------------------------------------------------------------------------------------------
# mjx: one vmapped batch of robots (one per trial) per repeat


def _mjx_second(mx, d, rates, limbs, steps_per_frame: int, options: StepOptions):
    """One robot for one second (the rollout kernel) -> (final data, pose qpos (F, nq), contacts
    (F, 4), guard code, deepest contact)."""
    out = kernel.rollout(mx, d, rates, steps_per_frame, options, record=True, limbs=limbs)
    return out.data, out.frames, out.contacts, out.code, out.deepest


@functools.cache
def _mjx_batch():
    """jit(vmap(_mjx_second)) over a batch of robots, shared by every MjxStudy: it compiles once per
    model structure and batch size (model values, e.g. gains or force ranges, are traced)."""
    import jax

    return jax.jit(jax.vmap(_mjx_second, in_axes=(None, 0, 0, None, None, None)), static_argnums=(4, 5))


class MjxStudy:
    """The study's repeats on mjx: one vmapped batch (a robot per trial) per repeat."""

    def __init__(self, model: mujoco.MjModel, start: Start, physics: Physics | None = None):
        """physics: the knobs `model` was built from, for the mjx step's options and solver effort
        (None: MJX's own step, as for the real world's knobs)."""
        import jax

        mjx = mjx_model.import_mjx()
        self.model = model
        self.mx = mjx_model.put_model(model, physics)
        self.options = StepOptions() if physics is None else physics.step_options
        self.d0 = mjx.put_data(model, start.data)
        self.start = start
        self.limbs = jax.numpy.asarray(limb_ids(model))
        self.spf = round(constants.MOVE_SECONDS / model.opt.timestep) // FRAMES
        self._batch = _mjx_batch()
        # Batch shapes this study has run, so that a progress line can say which repeat compiled.
        self._compiled: set = set()

    def run(self, rates, repeats: int, mode: str, seed: int = 0, label: str = "mjx") -> list[Recording]:
        """rates: (T, 4) -> T recordings of `repeats` repeats each."""
        import jax
        import jax.numpy as jnp

        from mjx_imagine.imagination.imagine import chassis_offset

        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}")
        model, start = self.model, self.start
        T = len(rates)
        offset, qadr = chassis_offset(model), limb_qpos(model)
        rng = np.random.default_rng([seed, 3])
        fresh = jax.vmap(lambda _: self.d0)(jnp.arange(T))  # T copies of the full start state
        q0 = jnp.broadcast_to(self.d0.qpos, (T, model.nq))
        v0 = jnp.broadcast_to(self.d0.qvel, (T, model.nv))
        jr = jnp.asarray(rates, self.d0.qpos.dtype)
        qpos = np.empty((T, repeats, FRAMES, model.nq))
        counts = np.empty((T, repeats, FRAMES, 4), np.int64)
        guard = np.zeros((T, repeats), np.int64)
        deepest = np.zeros((T, repeats))
        d = fresh
        for r in range(repeats):
            t0 = time.perf_counter()
            if r == 0 or mode == "full":
                d = fresh
            elif mode == "perturbed":
                nudge = np.stack([_nudge(rng, model.nq) for _ in range(T)])
                d = fresh.replace(qpos=q0 + jnp.asarray(nudge, q0.dtype))
            else:  # partial: the previous repeat's data, positions and velocities put back
                d = d.replace(qpos=q0, qvel=v0)
            d, q, c, g, deep = self._batch(self.mx, d, jr, self.limbs, self.spf, self.options)
            qpos[:, r], counts[:, r] = np.asarray(q, np.float64), np.asarray(c)
            guard[:, r], deepest[:, r] = np.asarray(g), np.asarray(deep, np.float64)
            key = (T, self.spf, self.mx.nq, self.mx.ngeom)
            note = "" if key in self._compiled else " (includes compilation)"
            self._compiled.add(key)
            if note or (r + 1) % max(1, repeats // 5) == 0 or r + 1 == repeats:
                progress(f"{label} {mode}: repeat {r + 1}/{repeats}, {T} robots, "
                         f"{time.perf_counter() - t0:.1f} s{note}")
        out = []
        p0, a0, c0 = _frame0(model, start, offset, qadr, repeats)
        for t in range(T):
            pose = np.concatenate([p0[:, None], qpos[t, :, :, :3] + offset], axis=1)
            angles = np.concatenate([a0[:, None], qpos[t][:, :, qadr]], axis=1)
            contacts = np.concatenate([c0[:, None], counts[t]], axis=1)
            out.append(Recording(pose, angles, contacts, guard[t], deepest[t]))
        return out
