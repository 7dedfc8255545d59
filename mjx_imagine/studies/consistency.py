"""Sect. IV, "physics inconsistency", rebuilt: do the same motor rates from the same state move the
robot the same way every time?

    python -m mjx_imagine.consistency --out results/consistency [--trials 20 --repeats 100
        --backends cpu,mjx --modes full,partial,perturbed --seed 0 --terrain rectangles]

The paper's experiment: `trials` rate vectors (uniform in [-6, 6]^4), each repeated `repeats` times
for one second (50 frames) from one start state, recording per frame the chassis pose (x, z, pitch),
the four limb angles and, per limb, the number of contact points. The start state is the robot settled
in front of the terrain's first obstacle and then moved by random one-second moves until a limb
touches an obstacle, so contacts matter.

Reset modes, i.e. what is restored before each repeat:
- full: the complete integration state (mj_setState with mjSTATE_INTEGRATION: time, qpos, qvel, act,
  the solver's warm start, ctrl, applied forces), as the project's imagination does;
- partial: only qpos and qvel, written into a data object that keeps running, so the solver's warm
  start (qacc_warmstart) and every other internal stay as the previous repeat left them: MuJoCo's
  analogue of PyMunk's retained caches;
- perturbed: the full state with every qpos nudged by up to 1e-7 (about float32 round-off of the
  robot's coordinates): how strongly one second of contact dynamics amplifies a tiny difference.
In every mode repeat 0 starts from the exact full state, so repeat 0 is the same simulation in all.

Backends: cpu (float64 C MuJoCo, stepped here one step at a time; with its Newton solver and, for
comparison, PGS, an iterative impulse solver like PyMunk's, --cpu-solvers) and mjx (float32 JAX, the
trials as one vmapped batch per repeat); on an accelerator mjx runs twice to compare run to run. The
same inputs on both backends give the imagination's numerical gap to the C engine. Every physics step
also goes through mjx_imagine.guards, and the trips are counted.

Also measured (--sweep-moves): how the motors' force range changes mobility and stability (see
guards.py, which documents the chosen 30 N m).

Files written to DIR (only these): summary.json, summary.md, fig4_boxplots.png,
fig4_spread_vs_rates.png, fig4_limb_angles.png, fig4_contacts.png, fig_gap.png.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import os
import pathlib
import sys
import time
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_imagine import cli, constants, world
from mjx_imagine import terrain as terrain_mod
from mjx_imagine.config import IMAGINED, REAL, Physics, describe
from mjx_imagine.errors import InputError
from mjx_imagine.imagination import kernel
from mjx_imagine.io import check_out_dir, read_json, write_json
from mjx_imagine.physics import guards, mjx_model
from mjx_imagine.terrain import Terrain, TerrainError

FORMAT = "mjx_imagine.consistency/1"
BACKENDS = ("cpu", "mjx")
MODES = ("full", "partial", "perturbed")
PHYSICS = {"real": REAL, "imagined": IMAGINED}
FRAMES = constants.FRAME_RATE  # frames per one-second repeat (frame 0 is the start, so 51 points)
PERTURBATION = 1e-7  # m or rad: the perturbed mode's nudge of each qpos
WINDOW = 2.0  # m: the first crop of the terrain around the robot (widened if needed, see study_setup)
REACH = 1.2  # m: how far from its chassis centre the robot can touch anything within one second
# (a leg reaches 0.8 m from the centre, and a one-second move travels at most about 0.4 m)
WARMUP_MAX_SECONDS = 10  # random one-second moves tried until a limb touches an obstacle
FORCERANGES = (5.0, 10.0, 20.0, 24.0, 30.0, 60.0, 1000.0)  # N m, the sweep's motor force limits
OUTPUTS = ("summary.json", "summary.md", "fig4_boxplots.png", "fig4_spread_vs_rates.png",
           "fig4_limb_angles.png", "fig4_contacts.png", "fig_gap.png")
PX = constants.PIXELS_PER_METRE
_COMPILED: set = set()  # (batch, steps per frame, nq, ngeom) seen by the mjx batch, for progress notes


def progress(message: str) -> None:
    print(f"consistency: {message}", file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------------------------
# The set-up: terrain, model, start state, rates


def study_terrain(name: str) -> Terrain:
    """A shipped terrain or file, or else a terrain kind generated with seed 0."""
    try:
        return terrain_mod.resolve(name)
    except TerrainError:
        if name in terrain_mod.KINDS:
            return terrain_mod.generate(name, 0)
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


def _mjx_second(mx, d, rates, limbs, steps_per_frame: int):
    """One robot for one second (the rollout kernel) -> (final data, pose qpos (F, nq), contacts
    (F, 4), guard code, deepest contact)."""
    out = kernel.rollout(mx, d, rates, steps_per_frame, record=True, limbs=limbs)
    return out.data, out.frames, out.contacts, out.code, out.deepest


@functools.cache
def _mjx_batch():
    """jit(vmap(_mjx_second)) over a batch of robots, shared by every MjxStudy: it compiles once per
    model structure and batch size (model values, e.g. gains or force ranges, are traced)."""
    import jax

    return jax.jit(jax.vmap(_mjx_second, in_axes=(None, 0, 0, None, None)), static_argnums=(4,))


class MjxStudy:
    """The study's repeats on mjx: one vmapped batch (a robot per trial) per repeat."""

    def __init__(self, model: mujoco.MjModel, start: Start):
        import jax

        mjx = mjx_model.import_mjx()
        self.model = model
        self.mx = mjx_model.put_model(model)
        self.d0 = mjx.put_data(model, start.data)
        self.start = start
        self.limbs = jax.numpy.asarray(limb_ids(model))
        self.spf = round(constants.MOVE_SECONDS / model.opt.timestep) // FRAMES
        self._batch = _mjx_batch()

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
            d, q, c, g, deep = self._batch(self.mx, d, jr, self.limbs, self.spf)
            qpos[:, r], counts[:, r] = np.asarray(q, np.float64), np.asarray(c)
            guard[:, r], deepest[:, r] = np.asarray(g), np.asarray(deep, np.float64)
            key = (T, self.spf, self.mx.nq, self.mx.ngeom)
            note = "" if key in _COMPILED else " (includes compilation)"
            _COMPILED.add(key)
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


# ------------------------------------------------------------------------------------------------
# Analysis


def trial_stats(rec: Recording, rates) -> dict:
    """Spread of one trial's repeats, in pixels, with what might explain it. Spreads are taken of the
    deviations from repeat 0, so that identical repeats give exactly 0 (no rounding in the mean)."""
    dx, dy = rec.dx * PX, rec.dy * PX
    ddx, ddy = dx - dx[0], dy - dy[0]
    traj = np.concatenate([rec.pose, rec.angles], axis=2)  # (R, F + 1, 7)
    differs = np.any(traj != traj[:1], axis=(0, 2))  # (F + 1,) frames where some repeat differs
    first = int(np.argmax(differs)) if differs.any() else None
    finals = {traj[r, -1].tobytes() for r in range(len(traj))}
    total = rec.contacts.sum(axis=2)  # (R, F + 1)
    travel = np.abs(np.diff(rec.angles, axis=1)).sum(axis=(1, 2))  # (R,) rad swept by all limbs
    return {
        "rate_norm": float(np.linalg.norm(rates)),
        "repeats": int(len(dx)),
        "dx_mean_px": float(np.mean(dx)),
        "dx_std_px": float(np.std(ddx)),
        "dx_range_px": float(np.ptp(ddx)),
        "dy_mean_px": float(np.mean(dy)),
        "dy_std_px": float(np.std(ddy)),
        "dy_range_px": float(np.ptp(ddy)),
        "identical": not differs.any(),
        "distinct_outcomes": len(finals),
        "first_divergence_frame": first,
        "contacts_at_divergence": None if first is None else float(np.mean(total[:, first])),
        "mean_limb_contacts": float(np.mean(total[:, 1:])),
        "angle_travel_rad": float(np.mean(travel)),
        "final_angle_std_rad": float(np.max(np.std(rec.angles[:, -1], axis=0))),
        "guard_trips": int(np.count_nonzero(rec.guard)),
        "guard_reasons": {guards.REASONS[k]: int(np.sum(rec.guard == k))
                          for k in np.unique(rec.guard) if k},
        "deepest_contact_m": float(np.min(rec.deepest)),
    }


def correlate(y, x) -> dict:
    """Spearman and Pearson correlation of y with x across trials; None where undefined."""
    from scipy import stats

    y, x = np.asarray(y, float), np.asarray(x, float)
    if len(y) < 3:
        return {"note": "fewer than 3 trials"}
    if np.ptp(y) == 0:
        return {"note": "no spread in any trial" if not np.any(y) else "the same spread in every trial"}
    if np.ptp(x) == 0:
        return {"note": "the variable is the same in every trial"}
    s, p = stats.spearmanr(y, x)
    r, q = stats.pearsonr(y, x)
    return {"spearman_r": float(s), "spearman_p": float(p), "pearson_r": float(r), "pearson_p": float(q)}


def run_stats(recs: list[Recording], rates) -> dict:
    trials = [trial_stats(rec, r) | {"trial": i} for i, (rec, r) in enumerate(zip(recs, rates))]
    std = [t["dx_std_px"] for t in trials]
    return {
        "simulations": int(sum(t["repeats"] for t in trials)),
        "trials_identical": int(sum(t["identical"] for t in trials)),
        "max_dx_std_px": float(max(std)),
        "median_dx_std_px": float(np.median(std)),
        "max_dx_range_px": float(max(t["dx_range_px"] for t in trials)),
        "max_dy_std_px": float(max(t["dy_std_px"] for t in trials)),
        "max_dy_range_px": float(max(t["dy_range_px"] for t in trials)),
        "guard_trips": int(sum(t["guard_trips"] for t in trials)),
        "deepest_contact_m": float(min(t["deepest_contact_m"] for t in trials)),
        "correlations": {
            "rate_norm": correlate(std, [t["rate_norm"] for t in trials]),
            "limb_contacts": correlate(std, [t["mean_limb_contacts"] for t in trials]),
            "angle_travel": correlate(std, [t["angle_travel_rad"] for t in trials]),
        },
        "trials": trials,
    }


def gap_stats(cpu: list[Recording], mjx: list[Recording]) -> dict:
    """The imagination's numerical gap: float32 MJX against float64 C, identical inputs (repeat 0)."""
    rows, per_frame = [], []
    for i, (a, b) in enumerate(zip(cpu, mjx)):
        pos = np.linalg.norm(a.pose[0, :, :2] - b.pose[0, :, :2], axis=1) * PX  # (F + 1,)
        per_frame.append(pos)
        rows.append({
            "trial": i,
            "dx_cpu_px": float(a.dx[0] * PX),
            "dx_mjx_px": float(b.dx[0] * PX),
            "dx_diff_px": float((b.dx[0] - a.dx[0]) * PX),
            "dy_diff_px": float((b.dy[0] - a.dy[0]) * PX),
            "max_position_diff_px": float(np.max(pos)),
            "max_angle_diff_rad": float(np.max(np.abs(a.angles[0] - b.angles[0]))),
            "frame_over_1px": int(np.argmax(pos > 1.0)) if np.any(pos > 1.0) else None,
        })
    diff = np.abs([r["dx_diff_px"] for r in rows])
    return {
        "median_abs_dx_diff_px": float(np.median(diff)),
        "mean_abs_dx_diff_px": float(np.mean(diff)),
        "max_abs_dx_diff_px": float(np.max(diff)),
        "median_position_diff_px_per_frame": np.median(per_frame, axis=0).round(6).tolist(),
        "trials": rows,
    }


def run_to_run(a: list[Recording], b: list[Recording]) -> dict:
    same = [bool(np.array_equal(x.pose, y.pose) and np.array_equal(x.angles, y.angles))
            for x, y in zip(a, b)]
    diff = np.concatenate([np.abs(x.dx - y.dx) * PX for x, y in zip(a, b)])
    return {"trials_identical": int(sum(same)), "trials": len(same), "max_abs_dx_diff_px": float(diff.max())}


# ------------------------------------------------------------------------------------------------
# The force range sweep (documents guards.py's choice of 30 N m)


def forcerange_sweep(model: mujoco.MjModel, start: Start, moves: int, seed: int,
                     values=FORCERANGES) -> list[dict]:
    """For each motor force limit: `moves` uniform random one-second moves from the start state."""

    rates = np.random.default_rng([seed, 4]).uniform(
        -constants.RATE_LIMIT, constants.RATE_LIMIT, (moves, constants.N_MOTORS))
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, start.data, state, spec)
    steps = round(constants.MOVE_SECONDS / model.opt.timestep)
    x0 = start.data.qpos[0]
    rows = []
    for f in values:
        m = copy.copy(model)
        m.actuator_forcerange[:] = [-f, f]
        d = mujoco.MjData(m)
        dx, peak, trips, sat_steps, deep, lift = [], [], 0, 0, 0.0, []
        for r in rates:
            mujoco.mj_resetData(m, d)
            mujoco.mj_setState(m, d, state, spec)
            d.ctrl[:] = r
            saturated = guards.fresh(m)
            tripped, top, high = False, 0.0, -np.inf
            for _ in range(steps):
                mujoco.mj_step(m, d)
                ok, _, saturated = guards.check(m, d, saturated)
                tripped |= not ok
                sat_steps += int(np.count_nonzero(guards.saturated(m, d)))
                top = max(top, float(np.max(np.abs(d.qvel))))
                deep = min(deep, guards.deepest(d))
                high = max(high, d.qpos[1])
            trips += tripped
            dx.append((d.qpos[0] - x0) * PX)
            peak.append(top)
            lift.append((high - start.data.qpos[1]) * PX)
        dx = np.asarray(dx)
        rows.append({
            "forcerange_Nm": f,
            "mean_dx_px": float(np.mean(dx)),
            "mean_abs_dx_px": float(np.mean(np.abs(dx))),
            "best_dx_px": float(np.max(dx)),
            "moves_over_20px": int(np.sum(dx > constants.STUCK_PIXELS)),
            "mean_lift_px": float(np.mean(lift)),
            "saturated_fraction": sat_steps / (moves * steps * m.nu),
            "peak_speed_p99": float(np.percentile(peak, 99)),
            "peak_speed_max": float(np.max(peak)),
            "deepest_contact_m": deep,
            "guard_trips": int(trips),
        })
        progress(f"force range {f:g} N m: mean |dx| {rows[-1]['mean_abs_dx_px']:.1f} px, "
                 f"{rows[-1]['guard_trips']} guard trips")
    return rows


# ------------------------------------------------------------------------------------------------
# Figures (atomic PNG writes)


def _save(fig, path: pathlib.Path) -> None:
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    os.replace(tmp, path)


def _runs_in_order(runs) -> list[str]:
    """cpu, cpu-pgs, mjx; full, partial, perturbed; a second run after the first."""
    def key(n):
        e, m = _engine(n), _mode(n)
        return (BACKENDS.index(e.split("-")[0]) if e.split("-")[0] in BACKENDS else 9, e,
                "#" in n, MODES.index(m) if m in MODES else 9)
    return sorted(runs, key=key)


def figures(out: pathlib.Path, recordings: dict, summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = _runs_in_order(recordings)
    T = len(summary["rates"])

    # Box plots of dx and dy per trial, as in the paper, and of dx's deviation from repeat 0 on a
    # symlog axis, so that spreads far smaller than a pixel stay visible (a flat line = identical).
    fig, axes = plt.subplots(len(names), 3, figsize=(16, 2.3 * len(names)), squeeze=False)
    ticks = (range(1, T + 1), [str(i) for i in range(T)])
    for row, name in zip(axes, names):
        recs = recordings[name]
        for ax, key in zip(row[:2], ("dx", "dy")):
            ax.boxplot([getattr(rec, key) * PX for rec in recs], whis=(0, 100), widths=0.6)
            ax.set_title(f"{name}: {key} (px), {len(recs[0].dx)} repeats per trial", fontsize=9)
            ax.set_xticks(*ticks, fontsize=7)
        dev = [(rec.dx - rec.dx[0]) * PX for rec in recs]
        ax = row[2]
        ax.boxplot(dev, whis=(0, 100), widths=0.6)
        ax.set_yscale("symlog", linthresh=1e-8)
        ax.axhline(0, color="0.7", lw=0.5)
        if not np.any(np.concatenate(dev)):
            ax.set_ylim(-1e-7, 1e-7)
            ax.text(0.5, 0.75, "every repeat identical", transform=ax.transAxes, ha="center", fontsize=8)
        ax.set_title(f"{name}: dx - dx[repeat 0] (px, symlog)", fontsize=9)
        ax.set_xticks(*ticks, fontsize=7)
        row[0].set_ylabel("px")
    for ax in axes[-1]:
        ax.set_xlabel("trial")
    fig.suptitle("Fig. 4 analogue: one-second moves repeated from one state", fontsize=11)
    _save(fig, out / "fig4_boxplots.png")
    plt.close(fig)

    # dx spread against rate magnitude.
    fig, ax = plt.subplots(figsize=(8, 5))
    floor = 1e-10
    markers = {"cpu": "o", "cpu-pgs": "s", "mjx": "^"}
    engines = list(dict.fromkeys(_engine(n) for n in names))
    top = floor
    for name in names:
        trials = summary["runs"][name]["trials"]
        x = np.array([t["rate_norm"] for t in trials])
        y = np.array([t["dx_std_px"] for t in trials])
        e = _engine(name)
        jitter = 0.04 * (engines.index(e) - 1)  # keeps the identical runs' points apart
        colour = f"C{MODES.index(_mode(name))}"
        style = {"facecolors": "none", "edgecolors": colour} if "#" in name else {"color": colour}
        ax.scatter(x + jitter, np.maximum(y, floor), s=22, marker=markers.get(e, "x"), alpha=0.8,
                   label=name, **style)
        top = max(top, float(np.max(y, initial=0.0)))
    ax.axhline(floor, color="0.6", lw=0.5)
    ax.text(ax.get_xlim()[0], floor * 1.6, " identical repeats (std 0) drawn here", fontsize=8,
            color="0.4")
    ax.set_ylim(floor / 3, max(top * 3, floor * 1e3))  # all-identical runs would give an empty range
    ax.set_yscale("log")
    ax.set_xlabel("rate magnitude |rates| (rad/s)")
    ax.set_ylabel("std of dx over the repeats (px)")
    ax.legend(fontsize=7, ncol=3, loc="upper left")
    ax.set_title("dx spread against the rates' magnitude")
    _save(fig, out / "fig4_spread_vs_rates.png")
    plt.close(fig)

    # Limb angles and contact counts per frame, for the trial with the largest spread.
    # Shown: the runs of the reset mode with the largest spread (partial, unless none spreads) and
    # the full resets, for the trial where that spread is largest.
    spread = {n: max(t["dx_std_px"] for t in summary["runs"][n]["trials"]) for n in names}
    candidates = [n for n in names if _mode(n) != "full"] or names
    worst = max(candidates, key=lambda n: (spread[n], _mode(n) == "partial"))
    trial = max(summary["runs"][worst]["trials"], key=lambda t: t["dx_std_px"])["trial"]
    frames = np.arange(FRAMES + 1)
    shown = [n for n in names if "#" not in n and (n == worst or _mode(n) == "full")]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), squeeze=False)
    for k, ax in enumerate(axes.flat):
        for j, name in enumerate(shown):
            rec = recordings[name][trial]
            for r in range(len(rec.angles)):
                ax.plot(frames, np.degrees(rec.angles[r, :, k]), color=f"C{j}", lw=0.6, alpha=0.4,
                        label=name if r == 0 else None)
        ax.set_title(f"{world.LIMBS[k]}", fontsize=9)
        ax.set_xlabel("frame (1/50 s)")
        ax.set_ylabel("hinge angle (deg)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Limb angles per frame, trial {trial} (largest spread: {worst}), every repeat",
                 fontsize=11)
    _save(fig, out / "fig4_limb_angles.png")
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(12, 7), squeeze=False)
    for k, ax in enumerate(axes.flat):
        for j, name in enumerate(shown):
            c = recordings[name][trial].contacts[:, :, k]
            ax.fill_between(frames, c.min(0), c.max(0), color=f"C{j}", alpha=0.2, step="mid")
            ax.step(frames, c.mean(0), where="mid", color=f"C{j}", label=f"{name} (mean, min-max)")
        ax.set_title(f"{world.LIMBS[k]}", fontsize=9)
        ax.set_xlabel("frame (1/50 s)")
        ax.set_ylabel("contact points")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Contact points per limb per frame, trial {trial}", fontsize=11)
    _save(fig, out / "fig4_contacts.png")
    plt.close(fig)

    # The gap between float32 MJX and float64 C for identical inputs.
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if "cpu/full" in recordings and "mjx/full" in recordings:
        for a, b in zip(recordings["cpu/full"], recordings["mjx/full"]):
            d = np.linalg.norm(a.pose[0, :, :2] - b.pose[0, :, :2], axis=1) * PX
            ax.plot(frames, np.maximum(d, 1e-9), color="C0", lw=0.6, alpha=0.5)
        med = summary["gap"]["median_position_diff_px_per_frame"]
        ax.plot(frames, np.maximum(med, 1e-9), color="k", lw=2, label="median over trials")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.set_title("mjx (float32) - cpu (float64): chassis position difference, same inputs")
    else:
        ax.text(0.5, 0.5, "needs both backends (cpu and mjx)", ha="center", va="center")
        ax.set_axis_off()
    ax.set_xlabel("frame (1/50 s)")
    ax.set_ylabel("|chassis position difference| (px)")
    _save(fig, out / "fig_gap.png")
    plt.close(fig)


# ------------------------------------------------------------------------------------------------
# Plain-words answers and summary.md


def _px(v: float) -> str:
    if v == 0:
        return "0 px"
    if abs(v) < 1e-3:
        return f"{v:.1e} px"
    return f"{v:.3g} px"


def _engine(name: str) -> str:
    return name.split("/")[0]


def _mode(name: str) -> str:
    return name.split("/")[1].split("#")[0]


CORRELATES = {"rate_norm": "larger rates", "limb_contacts": "more limb contacts",
              "angle_travel": "more limb turning"}


def _correlation_words(runs: dict, names: list[str], alpha: float = 0.05) -> str:
    """A sentence naming the significant (Spearman p < alpha) correlates of the dx spread."""
    found, tests = [], 0
    for n in names:
        for k, words in CORRELATES.items():
            c = runs[n]["correlations"][k]
            tests += "spearman_p" in c
            if "spearman_p" in c and c["spearman_p"] < alpha:
                found.append(f"{n}: {'more' if c['spearman_r'] > 0 else 'less'} spread with {words} "
                             f"(Spearman {c['spearman_r']:+.2f}, p {c['spearman_p']:.2g})")
    if not found:
        return (" Across trials, no correlation of the dx spread with the rate magnitude, the limb "
                f"contacts or the limb angles reached p < {alpha:g}.")
    return (" Across trials, the correlations of the dx spread with p < " + f"{alpha:g}: " +
            "; ".join(found) + f" (the others are not; {tests} tests, so about one in twenty "
            "would pass by chance).")


def answers(summary: dict) -> dict:
    """Plain-words answers to the issue's four questions, written from the numbers."""
    runs, out = summary["runs"], {}
    first = [n for n in _runs_in_order(runs) if "#" not in n]

    full = [n for n in first if _mode(n) == "full"]
    if full:
        same = all(runs[n]["trials_identical"] == len(runs[n]["trials"]) for n in full)
        parts = []
        for n in full:
            r = runs[n]
            text = (f"{n}: {r['simulations']} simulations, {r['trials_identical']}/{len(r['trials'])} "
                    "trials bitwise identical over every repeat and frame")
            if r["trials_identical"] < len(r["trials"]):
                text += f" (largest dx max-min {_px(r['max_dx_range_px'])})"
            parts.append(text)
        out["repeatable"] = (
            ("Yes, exactly. " if same else "Not entirely. ") + "With the full integration state restored "
            "(mj_setState with mjSTATE_INTEGRATION: positions, velocities, actuator state, warm start, "
            "controls), the same rates from the same state "
            + ("gave the same motion: " if same else "did not always give the same motion: ")
            + "; ".join(parts) + "."
            + ("" if same or summary["config"].get("jax_backend") in (None, "cpu") else
               " On a GPU, XLA's default kernels may sum in a different order from call to call "
               "(atomics); XLA_FLAGS=--xla_gpu_deterministic_ops=true makes them deterministic."))

    partial = [n for n in first if _mode(n) == "partial"]
    if partial:
        parts, unchanged, changed = [], [], []
        for n in partial:
            r = runs[n]
            k = len(r["trials"]) - r["trials_identical"]
            if k == 0:
                unchanged.append(n)
                parts.append(f"{n}: no change, every repeat bitwise identical to repeat 0 (the full "
                             "reset's simulation)")
            else:
                changed.append(n)
                parts.append(f"{n}: {k}/{len(r['trials'])} trials vary between repeats, dx std median "
                             f"{_px(r['median_dx_std_px'])} and largest {_px(r['max_dx_std_px'])}, dx "
                             f"max-min up to {_px(r['max_dx_range_px'])}, dy max-min up to "
                             f"{_px(r['max_dy_range_px'])}")
        text = ("Restoring only qpos and qvel into a data object that keeps running leaves the solver's "
                "warm start (qacc_warmstart) from the end of the previous repeat; for this model (no "
                "actuator activation, no plugins) nothing else in MjData carries over from one step to "
                "the next. " + "; ".join(parts) + ".")
        newton = [n for n in unchanged if _engine(n) in ("cpu", "mjx")]
        if newton:
            text += (" The stale warm start seeds only the first constraint solve of a repeat (each step "
                     "overwrites it), and the Newton solver (" + ", ".join(newton) + ") converges from "
                     "wherever it starts, so that first step, and with it the whole second, came out the "
                     "same to the last bit.")
        float32 = [n for n in changed if _engine(n) == "mjx"]
        for n in float32:
            r = runs[n]
            text += (f" In float32 ({n}) the Newton solver stops at its tolerance short of the last bit, "
                     f"so the stale warm start did change {len(r['trials']) - r['trials_identical']}/"
                     f"{len(r['trials'])} trials, by at most {_px(r['max_dx_range_px'])} in dx and "
                     f"{_px(r['max_dy_range_px'])} in dy (max-min over the repeats).")
        iterative = [n for n in changed if _engine(n).endswith("pgs")]
        if iterative:
            worst = max(runs[n]["max_dx_range_px"] for n in iterative)
            text += (" The projected Gauss-Seidel solver (PGS: iterative impulses, like PyMunk's "
                     "Chipmunk) stops short of convergence, so there the stale warm start does change "
                     f"the motion, by at most {_px(worst)} in a second: the mechanism behind the paper's "
                     "inconsistency, far too small here to see.")
        pert = [n for n in first if _mode(n) == "perturbed" and _engine(n) == "cpu"]
        if pert:
            p = runs[pert[0]]
            nudge = PERTURBATION * PX
            growth = p["max_dx_std_px"] / nudge
            text += (f" For scale ({pert[0]}): nudging every coordinate by up to {PERTURBATION:g} m "
                     f"({nudge:g} px) spread dx by a median {_px(p['median_dx_std_px'])} and at most "
                     f"{_px(p['max_dx_std_px'])} (std) after one second, "
                     + (f"a growth of at most {growth:.2g} times: these one-second moves do not amplify "
                        "tiny differences much." if growth < 100 else
                        f"a growth of up to {growth:.2g} times: contacts amplify tiny differences."))
        text += _correlation_words(runs, [n for n in first if _mode(n) != "full"])
        out["partial_reset"] = text

    gap = summary.get("gap")
    if gap:
        text = (f"For identical inputs (same model, start state and rates; repeat 0 of each of "
                f"{len(gap['trials'])} trials), float32 MJX and float64 C MuJoCo end one second apart by a "
                f"median {_px(gap['median_abs_dx_diff_px'])} in dx (mean {_px(gap['mean_abs_dx_diff_px'])}, "
                f"largest {_px(gap['max_abs_dx_diff_px'])}); the chassis positions differ by a median "
                f"{_px(gap['median_position_diff_px_per_frame'][-1])} at the last frame.")
        pert = [n for n in first if _mode(n) == "perturbed" and _engine(n) == "cpu"]
        if pert and runs[pert[0]]["median_dx_std_px"] > 0:
            ratio = gap["median_abs_dx_diff_px"] / runs[pert[0]]["median_dx_std_px"]
            if ratio > 10:
                text += (f" That is about {ratio:.2g} times the spread a round-off-sized nudge of the start "
                         "produces, so the gap comes from the engines themselves, most likely float32 "
                         "arithmetic with its looser solver convergence and MJX's own collision routines, "
                         "accumulated step by step (the median position difference is already "
                         f"{_px(gap['median_position_diff_px_per_frame'][1])} after the first 20 ms "
                         "frame and grows steadily, see fig_gap.png), rather than from chaotic growth "
                         "of the first rounding.")
        text += (f" Against the {constants.STUCK_PIXELS:g} px that counts as a move, the imagination "
                 "predicts the real engine's outcome closely.") if gap["median_abs_dx_diff_px"] < 0.1 * \
            constants.STUCK_PIXELS else ""
        out["float32_drift"] = text

    rr = summary.get("gpu_run_to_run")
    gpu_runs = summary.get("gpu_runs") or ([{"device": summary["config"]["device"], "results": rr,
                                             "xla_flags": summary["config"].get("xla_flags", "")}]
                                           if rr else [])
    if gpu_runs:
        texts = []
        for g in gpu_runs:
            parts = [f"{k}: {v['trials_identical']}/{v['trials']} trials bitwise identical between two "
                     f"runs, largest dx difference {_px(v['max_abs_dx_diff_px'])}"
                     for k, v in g["results"].items()]
            flags = f"XLA_FLAGS={g['xla_flags']}" if g.get("xla_flags") else "default XLA flags"
            texts.append(f"On {g['device']} ({flags}"
                         + (f", jax {g['jax']}" if g.get("jax") else "")
                         + (f"; `{g['dir']}`" if g.get("dir") else "") + "): " + "; ".join(parts)
                         + "".join(f"; within one run, {n}: {w['trials_identical']}/{w['trials']} trials "
                                   f"identical over {w['simulations']} simulations"
                                   + (f" (largest dx max-min {_px(w['max_dx_range_px'])})"
                                      if w["trials_identical"] < w["trials"] else "")
                                   for n, w in g.get("within_run", {}).items()) + ".")
        out["gpu_run_to_run"] = " ".join(texts)
    else:
        out["gpu_run_to_run"] = (
            "Not measured on this CPU machine (jax.default_backend() = "
            f"{summary['config']['jax_backend']!r}); the same command on a GPU runs mjx twice and fills "
            "this in.")
    return out


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v == 0:
            return "0"
        return f"{v:.{digits}g}" if abs(v) >= 1e-3 else f"{v:.1e}"
    return str(v)


def summary_md(summary: dict) -> str:
    c = summary["config"]
    a = summary["answers"]
    lines = [
        "# Physics (in)consistency: the paper's Sect. IV in MuJoCo",
        "",
        f"Command: `{c['command']}`",
        "",
        f"Terrain {c['terrain']['name'] or c['terrain']['kind']} ({len(c['terrain']['obstacles'])} "
        f"obstacles kept near the start), {c['physics_name']} physics ({c['physics']['timestep']} s step, "
        f"{c['physics']['iterations']} solver iterations"
        + ("; MJX's {}/{}".format(*c['physics']['mjx_solver']) if c['physics'].get('mjx_solver') else "")
        + f"). Start: the robot settled at x = {c['start']['x0']} m "
        f"and moved by {c['start']['warmup_seconds']} random second(s); a limb touches an obstacle: "
        f"{_fmt(c['start']['limb_touches_obstacle'])}. {len(summary['rates'])} trials of uniform random "
        f"rates; JAX backend {c['jax_backend']} ({c['device']}). Pixels: {PX:g} px = 1 m.",
        "",
        "## Answers",
        "",
    ]
    titles = {"repeatable": "Is MuJoCo's motion repeatable?",
              "partial_reset": "What did the partial reset change?",
              "float32_drift": "How far does float32 MJX drift from float64 C in one second?",
              "gpu_run_to_run": "Is the GPU run-to-run identical?"}
    for k, title in titles.items():
        if k in a:
            lines += [f"**{title}** {a[k]}", ""]
    lines += ["## Runs", "",
              "| run | simulations | trials identical | median dx std | max dx std | max dx max-min | "
              "max dy max-min | guard trips | deepest contact | wall s |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n in _runs_in_order(summary["runs"]):
        r = summary["runs"][n]
        lines.append(f"| {n} | {r['simulations']} | {r['trials_identical']}/{len(r['trials'])} | "
                     f"{_fmt(r['median_dx_std_px'])} px | {_fmt(r['max_dx_std_px'])} px | "
                     f"{_fmt(r['max_dx_range_px'])} px | {_fmt(r['max_dy_range_px'])} px | "
                     f"{r['guard_trips']} | {_fmt(r['deepest_contact_m'])} m | {_fmt(r['wall_seconds'])} |")
    lines += ["", "## What goes with the spread (across trials, Spearman r, p)", "",
              "| run | rate magnitude | limb contacts per frame | limb angle travel |",
              "| --- | --- | --- | --- |"]
    for n in _runs_in_order(summary["runs"]):
        cells = []
        for k in ("rate_norm", "limb_contacts", "angle_travel"):
            v = summary["runs"][n]["correlations"][k]
            cells.append(v["note"] if "note" in v else f"{v['spearman_r']:+.2f} (p {v['spearman_p']:.2g})")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    for n in _runs_in_order(summary["runs"]):
        r = summary["runs"][n]
        lines += ["", f"### {n}", "",
                  "| trial | rates | \\|rates\\| | dx mean | dx std | dx max-min | dy std | dy max-min | "
                  "distinct | first diverging frame | contacts there | limb contacts/frame | angle travel | "
                  "guard |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for t in r["trials"]:
            rates = " ".join(f"{v:+.2f}" for v in summary["rates"][t["trial"]])
            lines.append(
                f"| {t['trial']} | {rates} | {t['rate_norm']:.2f} | {_fmt(t['dx_mean_px'])} | "
                f"{_fmt(t['dx_std_px'])} | {_fmt(t['dx_range_px'])} | {_fmt(t['dy_std_px'])} | "
                f"{_fmt(t['dy_range_px'])} | {t['distinct_outcomes']} | {_fmt(t['first_divergence_frame'])} | "
                f"{_fmt(t['contacts_at_divergence'])} | {_fmt(t['mean_limb_contacts'])} | "
                f"{_fmt(t['angle_travel_rad'])} | {t['guard_trips']} |")
    gap = summary.get("gap")
    if gap:
        lines += ["", "## float32 MJX against float64 C, identical inputs (repeat 0 of each trial)", "",
                  "| trial | dx cpu | dx mjx | dx diff | dy diff | max position diff | max angle diff | "
                  "first frame > 1 px |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for t in gap["trials"]:
            lines.append(f"| {t['trial']} | {_fmt(t['dx_cpu_px'])} | {_fmt(t['dx_mjx_px'])} | "
                         f"{_fmt(t['dx_diff_px'])} | {_fmt(t['dy_diff_px'])} | "
                         f"{_fmt(t['max_position_diff_px'])} | {_fmt(t['max_angle_diff_rad'])} rad | "
                         f"{_fmt(t['frame_over_1px'])} |")
    sweep = summary.get("forcerange_sweep")
    if sweep:
        lines += ["", "## The motors' force range (the paper's mitigation)", "",
                  forcerange_table(sweep), "",
                  "The servo (kv = 4) asks for at most 24 N m at a stall with rates up to 6 rad/s; "
                  "the model's 30 N m leaves that push untouched and clips only back-driven spikes "
                  "(see mjx_imagine/guards.py)."]
    lines += ["", "## Figures", "",
              "- `fig4_boxplots.png`: dx and dy of every repeat, per trial and run (deviation from repeat 0)",
              "- `fig4_spread_vs_rates.png`: dx spread against the rate magnitude",
              "- `fig4_limb_angles.png`: limb angles per frame, every repeat, of the trial with the largest "
              "spread",
              "- `fig4_contacts.png`: contact points per limb per frame, same trial",
              "- `fig_gap.png`: float32 MJX against float64 C, chassis position difference per frame", ""]
    return "\n".join(lines)


def forcerange_table(rows: list[dict]) -> str:
    head = ("| force range (N m) | mean dx (px) | mean \\|dx\\| (px) | best dx (px) | moves > 20 px | "
            "mean lift (px) | motor-steps saturated | p99 peak speed | max peak speed | deepest contact (m) "
            "| guard trips |")
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(
            f"| {r['forcerange_Nm']:g} | {r['mean_dx_px']:.1f} | {r['mean_abs_dx_px']:.1f} | "
            f"{r['best_dx_px']:.1f} | {r['moves_over_20px']} | {r['mean_lift_px']:.1f} | "
            f"{100 * r['saturated_fraction']:.2f}% | {r['peak_speed_p99']:.1f} | "
            f"{r['peak_speed_max']:.1f} | {r['deepest_contact_m']:.4f} | {r['guard_trips']} |")
    return "\n".join(lines)


def _write_text(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------------
# Command line


def _choices(text: str, allowed: tuple, what: str) -> tuple:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in items if s not in allowed]
    if bad or not items:
        raise InputError(f"unknown {what} {', '.join(bad) or repr(text)} "
                           f"(choose from {', '.join(allowed)}, comma-separated)")
    return tuple(dict.fromkeys(items))


SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG,
           "pgs": mujoco.mjtSolver.mjSOL_PGS}


def parse(argv=None):
    p = cli.Parser(prog="python -m mjx_imagine.consistency", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, help="directory for summary.json, summary.md and the figures")
    p.add_argument("--trials", type=cli.positive_int, default=20, help="rate vectors (default 20)")
    p.add_argument("--repeats", type=cli.positive_int, default=100,
                   help="repeats of each trial (default 100, at least 2)")
    p.add_argument("--mjx-repeats", type=cli.positive_int, default=None,
                   help="repeats on the mjx backend (default: --repeats)")
    p.add_argument("--backends", default="cpu,mjx", help="comma-separated: cpu, mjx (default both)")
    p.add_argument("--modes", default=",".join(MODES),
                   help="comma-separated reset modes: " + ", ".join(MODES) + " (default all)")
    p.add_argument("--mjx-modes", default=None, help="reset modes on the mjx backend (default: --modes)")
    p.add_argument("--cpu-solvers", default="newton,pgs",
                   help="constraint solvers run on the cpu backend: newton (the model's), cg, pgs "
                        "(an iterative impulse solver like PyMunk's); default newton,pgs")
    p.add_argument("--physics", default="real", choices=tuple(PHYSICS),
                   help="the real world's or the imagination's settings (default real)")
    p.add_argument("--seed", type=int, default=0, help="seeds the rates and the start state")
    p.add_argument("--terrain", default="rectangles", help="shipped terrain, terrain file or kind")
    p.add_argument("--sweep-moves", type=int, default=200,
                   help="random moves per force range in the force range sweep (0: no sweep)")
    p.add_argument("--gpu-runs", default=None, metavar="DIR[,DIR...]",
                   help="run nothing: add the GPU run-to-run results of these earlier GPU studies "
                        "(their summary.json) to --out's summary and rewrite its summary.md")
    return p.parse_args(argv)


def merge_gpu_runs(out: pathlib.Path, dirs: list[str]) -> dict:
    """--out's summary with the GPU run-to-run sections of other studies' summaries."""
    summary = read_json(out / "summary.json", "study summary")
    runs = []
    for d in dirs:
        other = read_json(pathlib.Path(d) / "summary.json", "GPU study summary")
        rr = other.get("gpu_run_to_run") if isinstance(other, dict) else None
        if not rr:
            raise InputError(f"{d}/summary.json has no GPU run-to-run results (run the study on a GPU)")
        c = other["config"]
        within = {n: {k: r[k] for k in ("simulations", "trials_identical", "max_dx_range_px")}
                  | {"trials": len(r["trials"])}
                  for n, r in other.get("runs", {}).items() if n.startswith("mjx/") and "#" not in n}
        runs.append({"dir": str(d), "device": c["device"], "jax": c.get("jax"),
                     "xla_flags": c.get("xla_flags", ""), "command": c.get("command"), "results": rr,
                     "within_run": within})
    summary["gpu_runs"] = runs
    summary["answers"] = answers(summary)
    write_json(out / "summary.json", summary)
    _write_text(out / "summary.md", summary_md(summary))
    return summary


def main(argv=None) -> int:
    args = parse(argv)
    with cli.bad_input():
        out = check_out_dir(args.out)
        backends = _choices(args.backends, BACKENDS, "backend")
        modes = _choices(args.modes, MODES, "mode")
        mjx_modes = modes if args.mjx_modes is None else _choices(args.mjx_modes, MODES, "mode")
        solvers = _choices(args.cpu_solvers, tuple(SOLVERS), "solver")
        if "newton" not in solvers:
            raise InputError("--cpu-solvers must include newton (the model's own solver)")
        if args.repeats < 2 or (args.mjx_repeats is not None and args.mjx_repeats < 2):
            raise InputError("--repeats must be at least 2: a spread needs repeats")
        if args.trials > 1000 or args.repeats > 100_000 or (args.mjx_repeats or 0) > 100_000:
            raise InputError("--trials must be <= 1000 and --repeats <= 100000")
        if not 0 <= args.sweep_moves <= 100_000:
            raise InputError("--sweep-moves must lie in [0, 100000]")
        if not 0 <= args.seed < 2**63:
            raise InputError("--seed must lie in [0, 2**63)")
        if args.gpu_runs is not None:
            summary = merge_gpu_runs(out, [d for d in args.gpu_runs.split(",") if d])
            print(out / "summary.md")
            print(f"gpu_run_to_run: {summary['answers']['gpu_run_to_run']}")
            return 0
        whole = study_terrain(args.terrain)
        command = " ".join(["python -m mjx_imagine.consistency"] + list(sys.argv[1:] if argv is None
                                                                         else argv))
        config = StudyConfig(args.trials, args.repeats, args.mjx_repeats or args.repeats, backends,
                             modes, mjx_modes, solvers, args.physics, args.seed, args.sweep_moves)
        out.mkdir(parents=True, exist_ok=True)
        summary = study(whole, config, out, command)
    print(out / "summary.md")
    for k, v in summary["answers"].items():
        print(f"{k}: {v}")
    return 0


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    trials: int = 20
    repeats: int = 100
    mjx_repeats: int = 100
    backends: tuple = BACKENDS
    modes: tuple = MODES
    mjx_modes: tuple = MODES
    cpu_solvers: tuple = ("newton", "pgs")
    physics: str = "real"
    seed: int = 0
    sweep_moves: int = 200


def study(whole: Terrain, config: StudyConfig, out: pathlib.Path, command: str = "") -> dict:
    """Runs every (engine, mode), writes OUTPUTS into `out`, returns the summary."""
    import jax

    c = config
    physics = PHYSICS[c.physics]
    terrain, model, start = study_setup(whole, physics, c.seed)
    x0 = start.x0
    rates = trial_rates(c.seed, c.trials)
    progress(f"terrain {whole.name or whole.kind}: {len(terrain.obstacles)} obstacles near x = {x0} m; "
             f"start after {start.warmup_seconds} random s, limb on an obstacle: {start.touches_obstacle}")
    recordings, timing = {}, {}
    if "cpu" in c.backends:
        for solver in c.cpu_solvers:
            m = copy.copy(model)
            m.opt.solver = SOLVERS[solver]
            engine = "cpu" if solver == "newton" else f"cpu-{solver}"
            for mode in c.modes:
                t0 = time.perf_counter()
                recs = []
                for i, r in enumerate(rates):
                    recs.append(run_cpu(m, start, r, c.repeats, mode, c.seed))
                    if (i + 1) % max(1, c.trials // 4) == 0 or i + 1 == c.trials:
                        progress(f"{engine} {mode}: trial {i + 1}/{c.trials}, {c.repeats} repeats, "
                                 f"{time.perf_counter() - t0:.1f} s")
                name = f"{engine}/{mode}"
                recordings[name], timing[name] = recs, time.perf_counter() - t0
    gpu = jax.default_backend() != "cpu"
    device = str(jax.devices()[0].device_kind)
    if "mjx" in c.backends:
        mjx_study = MjxStudy(model, start)
        for run in (1, 2) if gpu else (1,):
            for mode in c.mjx_modes:
                name = f"mjx/{mode}" + ("" if run == 1 else "#2")
                t0 = time.perf_counter()
                recordings[name] = mjx_study.run(rates, c.mjx_repeats, mode, c.seed,
                                                 label="mjx" if run == 1 else "mjx (second run)")
                timing[name] = time.perf_counter() - t0
    summary = {
        "format": FORMAT,
        "config": dataclasses.asdict(c) | {
            "command": command,
            "physics_name": c.physics, "physics": describe(physics),
            "terrain": terrain.to_dict(),
            "reach_m": REACH,
            "start": {"x0": start.x0, "warmup_seconds": start.warmup_seconds,
                      "warmup_x_range": list(start.x_range),
                      "limb_touches_obstacle": start.touches_obstacle,
                      "chassis_qpos": start.data.qpos[:3].tolist(),
                      "limb_contacts": limb_contacts(model, start.data).tolist()},
            "frames": FRAMES, "perturbation": PERTURBATION, "pixels_per_metre": PX,
            "jax_backend": jax.default_backend(), "device": device,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "mujoco": mujoco.__version__, "jax": jax.__version__,
        },
        "rates": rates.tolist(),
        "runs": {n: run_stats(recordings[n], rates) | {"wall_seconds": timing[n]}
                 for n in _runs_in_order(recordings)},
    }
    if "cpu/full" in recordings and "mjx/full" in recordings:
        summary["gap"] = gap_stats(recordings["cpu/full"], recordings["mjx/full"])
    if gpu and "mjx" in c.backends:
        summary["gpu_run_to_run"] = {f"mjx/{m}": run_to_run(recordings[f"mjx/{m}"],
                                                             recordings[f"mjx/{m}#2"])
                                     for m in c.mjx_modes}
    if c.sweep_moves:
        summary["forcerange_sweep"] = forcerange_sweep(model, start, c.sweep_moves, c.seed)
    summary["answers"] = answers(summary)
    figures(out, recordings, summary)
    write_json(out / "summary.json", summary)
    _write_text(out / "summary.md", summary_md(summary))
    return summary


if __name__ == "__main__":
    sys.exit(main())
