"""The study's numbers: the spread of each trial's repeats and what goes with it, a run's summary, the
gap between float32 MJX and float64 C for identical inputs, a second accelerator run against the
first, and the motors' force range sweep (which documents physics/guards.py's choice of 30 N m)."""

from __future__ import annotations

import copy

import mujoco
import numpy as np

from mjx_imagine import constants
from mjx_imagine.physics import guards
from mjx_imagine.studies.consistency.runs import Recording
from mjx_imagine.studies.consistency.scene import PX, Start, progress

FORCERANGES = (5.0, 10.0, 20.0, 24.0, 30.0, 60.0, 1000.0)  # N m, the sweep's motor force limits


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
    """One run (every trial's recording): its trials' statistics and their summary."""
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
    """Two runs of the same trials (an accelerator's first and second): trials bitwise identical."""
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
