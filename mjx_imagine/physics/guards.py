"""Checks and balances every physics step: the paper's answer to explosive motion (Sect. IV).

A world is *unstable* at a step when any of these holds:

1. ``nonfinite``: a NaN or infinity in qpos or qvel, or C MuJoCo reset a diverging simulation
   (its BADQACC / BADQPOS / BADQVEL / BADCTRL warnings; the reset state itself looks finite);
2. ``speed``: a generalised velocity beyond constants.MAX_SPEED (50 m/s or rad/s; motors turn at most
   6 rad/s and a tumbling chassis a few rad/s);
3. ``penetration``: a contact deeper than PENETRATION_LIMIT = -0.05 m. Contacts here are stiff
   (solref 0.01 s); over the repeatability study's 12,000 one-second moves among obstacles the deepest
   contact was 1.2 cm, and 2.2 cm in the force range sweep below (weak motors let the robot sag onto
   edges). 5 cm is more than twice that and almost a limb's diameter (capsule radius 0.03 m): a limb
   that deep has gone into the obstacle, which is how an explosive push starts;
4. ``saturation``: a motor pinned at its force limit (within SATURATION_TOLERANCE) for more than
   SATURATION_SECONDS = 0.5 s without a break: half of every one-second move spent pushing against
   something that does not yield, or being back-driven.

The motors' force range (the paper's proposed mitigation)
--------------------------------------------------------
models/tumblebot.xml gives every motor a velocity servo with kv = 4 N m s/rad and forcerange
[-30, 30] N m. With rates of at most 6 rad/s the servo asks for kv * (rate - qvel): 24 N m for a limb
stalled against an obstacle, more only while a limb is back-driven against its command. Measured with
the force range sweep of ``python -m mjx_imagine.consistency`` (200 uniform random one-second moves
from the study's start state among rectangles, real-world physics, float64 C MuJoCo; the full table
is in results/consistency/summary.md):

    force range   mean |dx|  moves > 20 px  mean lift  motor-steps   max speed  deepest   guard
    (N m)         (px)       (of 200)       (px)       at the limit  (m/s,rad/s) contact   trips
    5             10.3       43             1.5        32.4 %        10.0       -1.6 cm   99
    10            14.5       67             6.1        16.2 %         8.3       -1.6 cm   54
    20            17.0       80             8.6         1.9 %        10.1       -2.2 cm    2
    24            17.0       80             8.8         0.4 %        10.2       -1.9 cm    0
    30            17.0       80             8.8         0.06 %        9.4       -2.0 cm    0
    60 / 1000     17.0       80             8.8         0 %           9.1       -2.0 cm    0

Below the stall torque the limit takes mobility away (the robot cannot lift its 5 kg chassis over an
edge, about 13 N m of gravity torque at a 0.3 m limb) and the saturation guard trips; from 24 N m up
the robot moves the same. 30 N m is the chosen value: the smallest round range that leaves the robot's
own push untouched (at its limit 0.06 % of the time, never for long) while still capping the
back-driven spikes of a limb struck by an obstacle. No explosive motion appeared at any range (peak
speeds stay near 10, far below MAX_SPEED): in MuJoCo the limit is a safety net, not a cure.

The same checks in three forms:
- CPU (the real world, C MjData), per physics step:
      ok, reason, saturated_steps = guards.check(model, data, saturated_steps)
  with ``saturated_steps = guards.fresh(model)`` at the start of a move;
- CPU after the fact, on mujoco.rollout's states (the cpu imagination has no MjData per step):
      guards.saturated_too_long(guards.servo_saturation(model, ctrl, qvel_before_each_step), dt)
  (non-finite values and speed come straight from the states; penetration needs contacts, which
  rollout does not return). The real world's moves run the same way, with sensors for the deepest
  contact and the motors' forces (add_sensors), so that every check of check() can be applied to
  every step afterwards, in the same order and with the same reasons:
      step, reason = guards.first_trip(model, states, sensordata, time0, guards.diverged(data))
- JAX (the imagination, inside the mjx scan; pure and jit/vmap friendly):
      code, saturated_steps = guards.step_flags(m, d, saturated_steps)   # code 0 = fine
  or the single checks nonfinite(d), overspeed(d), penetration(d), saturation(m, d).
"""

from __future__ import annotations

import contextlib
import signal
import threading

import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_imagine import constants, world
from mjx_imagine.physics import mjx_model

PENETRATION_LIMIT = -0.05  # m: a contact deeper than this is a limb through an obstacle
SATURATION_SECONDS = 0.5  # s: a motor at its force limit longer than this without a break
SATURATION_TOLERANCE = 1e-4  # relative: |force| within this fraction of the limit counts as at it

REASONS = ("ok", "nonfinite", "speed", "penetration", "saturation")  # index = step_flags code
OK, NONFINITE, SPEED, PENETRATION, SATURATION = range(len(REASONS))

_DIVERGENCE = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
               mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADCTRL)
_DIVERGENCE_INDEX = np.array([int(w) for w in _DIVERGENCE])


def fresh(model) -> np.ndarray:
    """(nu,) consecutive-step counters at the start of a move."""
    return np.zeros(model.nu, np.int64)


# ------------------------------------------------------------------------------------------------
# CPU: C MuJoCo MjData


def at_limit(model: mujoco.MjModel, force) -> np.ndarray:
    """(..., nu) bool: actuator forces (..., nu) at the limit of a force-limited range."""
    lo, hi = model.actuator_forcerange[:, 0], model.actuator_forcerange[:, 1]
    eps = SATURATION_TOLERANCE * np.maximum(np.abs(lo), np.abs(hi))
    return model.actuator_forcelimited.astype(bool) & ((force >= hi - eps) | (force <= lo + eps))


def saturated(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """(nu,) bool: motors whose force is at the limit of a force-limited range."""
    return at_limit(model, data.actuator_force)


def deepest(data: mujoco.MjData) -> float:
    """The deepest contact distance (m, <= 0), 0 when nothing touches."""
    if data.ncon == 0:
        return 0.0
    return min(0.0, float(data.contact.dist[:data.ncon].min()))


def servo_saturation(model: mujoco.MjModel, ctrl, qvel) -> np.ndarray:
    """(..., nu) bool from states alone, for mujoco.rollout's output (which has no actuator forces):
    whether each motor's servo force gain * ctrl + bias * velocity reaches its force limit.

    ctrl: (..., nu); qvel: (..., nv). Exact for this robot's motors (velocity servos on hinges, no
    activation, bias on velocity only: biasprm[1] == 0); raises ValueError for other actuators."""
    if model.na or np.any(model.actuator_biasprm[:, 1]) or np.any(
            model.actuator_trntype != mujoco.mjtTrn.mjTRN_JOINT):
        raise ValueError("servo_saturation handles joint velocity servos without activation only")
    ctrl = np.asarray(ctrl, np.float64)
    if np.any(model.actuator_ctrllimited):
        lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
        ctrl = np.where(model.actuator_ctrllimited.astype(bool), np.clip(ctrl, lo, hi), ctrl)
    dof = model.jnt_dofadr[model.actuator_trnid[:, 0]]
    velocity = model.actuator_gear[:, 0] * np.asarray(qvel)[..., dof]
    return at_limit(model, model.actuator_gainprm[:, 0] * ctrl + model.actuator_biasprm[:, 2] * velocity)


def saturated_runs(saturated) -> np.ndarray:
    """(..., nstep, nu) ints from (..., nstep, nu) per-step saturation: at each step, the steps each
    motor has been at its limit without a break (check()'s counters, step by step)."""
    s = np.asarray(saturated, bool)
    n = s.shape[-2]
    idx = np.arange(1, n + 1).reshape((n, 1))
    # steps since the last unsaturated step: index minus the running maximum of unsaturated indices
    last_break = np.maximum.accumulate(np.where(s, 0, idx), axis=-2)
    return np.where(s, idx - last_break, 0)


def saturated_too_long(saturated, timestep: float) -> np.ndarray:
    """(...) bool from (..., nstep, nu) per-step saturation: some motor at its limit for more than
    SATURATION_SECONDS without a break (the same rule as check and step_flags)."""
    return np.any(saturated_runs(saturated) * timestep > SATURATION_SECONDS, axis=(-2, -1))


def diverged(data: mujoco.MjData) -> bool:
    """Whether C MuJoCo has reset a diverging simulation since the data's last reset."""
    return bool(data.warning.number[_DIVERGENCE_INDEX].any())


def step_times(time0: float, timestep: float, nstep: int) -> np.ndarray:
    """(nstep,) the time after each step from time0, summed as MuJoCo sums it (time += timestep)."""
    return np.cumsum(np.concatenate([[time0], np.full(nstep, timestep)]))[1:]


def check(model: mujoco.MjModel, data: mujoco.MjData, saturated_steps):
    """One physics step's checks -> (ok, reason or None, saturated_steps).

    saturated_steps: (nu,) ints, consecutive steps each motor has been at its force limit; pass the
    returned array to the next call (guards.fresh(model) at the start of a move)."""
    steps = np.where(saturated(model, data), np.asarray(saturated_steps) + 1, 0)
    if diverged(data):
        return False, "nonfinite: MuJoCo reset a diverging simulation", steps
    qpos, qvel = data.qpos, data.qvel
    speed = float(np.abs(qvel).max())
    # A cheap screen (it runs every real physics step): NaN fails the comparison and poisons the sum.
    if not (speed <= constants.MAX_SPEED and np.isfinite(qpos.sum())):
        if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
            return False, "nonfinite: NaN or inf in qpos/qvel", steps
        if speed > constants.MAX_SPEED:
            return False, f"speed: |qvel| = {speed:.3g} > {constants.MAX_SPEED:g}", steps
    depth = deepest(data)
    if depth < PENETRATION_LIMIT:
        return False, f"penetration: contact {depth:.3g} m < {PENETRATION_LIMIT:g} m", steps
    if steps.max(initial=0) * model.opt.timestep > SATURATION_SECONDS:
        motor = int(np.argmax(steps))
        name = model.actuator(motor).name or str(motor)
        return False, (f"saturation: motor {name} at its force limit for "
                       f"{steps[motor] * model.opt.timestep:.2f} s > {SATURATION_SECONDS:g} s"), steps
    return True, None, steps


# ------------------------------------------------------------------------------------------------
# CPU after the fact: one mujoco.rollout of the real world, with the guards' sensors

def first_trip(model: mujoco.MjModel, states, sensordata, time0: float, reset: bool):
    """The first step of one rollout at which check() fails -> (step index, reason), or (None, None).

    states: (nstep, nstate) mjSTATE_FULLPHYSICS after each step; sensordata: (nstep, nsensordata)
    with add_sensors'; time0: the time before the first step; reset: whether C MuJoCo reset a
    diverging simulation during the rollout (diverged() of its data afterwards). The saturation
    counters start fresh, as check()'s do at a move's start."""
    nq, nv, dt = model.nq, model.nv, model.opt.timestep
    time, qpos, qvel = states[:, 0], states[:, 1:1 + nq], states[:, 1 + nq:1 + nq + nv]
    n = len(states)
    first = {}  # reason code -> (first failing step, reason text)
    if reset:
        # MuJoCo resets a diverging simulation (its time restarts at 0) and rollout stops there, so
        # the step is where time leaves the sequence time0 + k dt; only a reset at the very first
        # step of a second that starts at time 0 keeps it.
        off = np.nonzero(time != step_times(time0, dt, n))[0]
        first[NONFINITE] = (int(off[0]) if off.size else 0, "nonfinite: MuJoCo reset a diverging simulation")
    finite = np.all(np.isfinite(qpos), axis=1) & np.all(np.isfinite(qvel), axis=1)
    if not finite.all():
        k = int(np.argmin(finite))
        if k < first.get(NONFINITE, (n,))[0]:
            first[NONFINITE] = (k, "nonfinite: NaN or inf in qpos/qvel")
    with np.errstate(invalid="ignore"):
        speed = np.max(np.abs(qvel), axis=1)
    fast = finite & (speed > constants.MAX_SPEED)
    if fast.any():
        k = int(np.argmax(fast))
        first[SPEED] = (k, f"speed: |qvel| = {speed[k]:.3g} > {constants.MAX_SPEED:g}")
    c = model.sensor(world.CONTACT_SENSOR).adr[0]
    found, dist = sensordata[:, c], sensordata[:, c + 1]
    depth = np.where(found > 0, np.minimum(dist, 0.0), 0.0)
    deep = depth < PENETRATION_LIMIT
    if deep.any():
        k = int(np.argmax(deep))
        first[PENETRATION] = (k, f"penetration: contact {depth[k]:.3g} m < {PENETRATION_LIMIT:g} m")
    adr = [model.sensor(f"{world.FORCE_SENSOR}{i}").adr[0] for i in range(model.nu)]
    run = saturated_runs(at_limit(model, sensordata[:, adr]))
    long = run.max(axis=1, initial=0) * dt > SATURATION_SECONDS
    if long.any():
        k = int(np.argmax(long))
        motor = int(np.argmax(run[k]))
        name = model.actuator(motor).name or str(motor)
        first[SATURATION] = (k, f"saturation: motor {name} at its force limit for "
                                f"{run[k, motor] * dt:.2f} s > {SATURATION_SECONDS:g} s")
    if not first:
        return None, None
    # check()'s order within a step: divergence and non-finite values, speed, penetration, saturation.
    return min(((k, code, text) for code, (k, text) in first.items()))[::2]


# ------------------------------------------------------------------------------------------------
# JAX: mjx.Model / mjx.Data, inside jit, vmap and scan


def nonfinite(d):
    """bool: NaN or inf anywhere in qpos or qvel."""
    return ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)))


def overspeed(d, limit: float = constants.MAX_SPEED):
    """bool: a generalised velocity beyond `limit` (non-finite counts as beyond)."""
    return ~(jnp.max(jnp.abs(d.qvel)) <= limit)


def penetration(d):
    """The deepest contact distance (<= 0, m); mjx keeps inactive candidates at dist > 0. MuJoCo
    Warp keeps the contacts of every world of a batch in one buffer, so on Warp data each world
    reads its own from the contact sensor of add_sensors, which must come first (sensordata[:2])."""
    if mjx_model.is_warp(d):
        found, dist = d.sensordata[0], d.sensordata[1]
        return jnp.where(found > 0, jnp.minimum(dist, 0.0), 0.0)
    dist = mjx_model.contact(d).dist
    return jnp.min(jnp.where(dist < 0, dist, 0.0), initial=0.0)


def saturation(m, d):
    """(nu,) bool: motors at the limit of a force-limited range."""
    lo, hi = m.actuator_forcerange[:, 0], m.actuator_forcerange[:, 1]
    eps = SATURATION_TOLERANCE * jnp.maximum(jnp.abs(lo), jnp.abs(hi))
    f = d.actuator_force
    return jnp.asarray(m.actuator_forcelimited, bool) & ((f >= hi - eps) | (f <= lo + eps))


def step_flags(m, d, saturated_steps):
    """One mjx step's checks -> (code, saturated_steps): code is an index into REASONS, 0 = fine.

    saturated_steps: (nu,) int32 consecutive steps at the force limit, zeros at the start of a move.
    The first failing check in REASONS order gives the code."""
    steps = jnp.where(saturation(m, d), saturated_steps + 1, 0)
    too_long = jnp.any(steps * m.opt.timestep > SATURATION_SECONDS)
    code = jnp.select(
        [nonfinite(d), overspeed(d), penetration(d) < PENETRATION_LIMIT, too_long],
        [NONFINITE, SPEED, PENETRATION, SATURATION], OK)
    return code.astype(jnp.int32), steps.astype(saturated_steps.dtype)


def first_flag(code, new_code):
    """Keeps the first non-zero code seen during a rollout (use in the scan carry)."""
    return jnp.where(code != OK, code, new_code)


class Warnings:
    """C MuJoCo's warnings while `counted()` holds, by kind ("Nan, Inf or huge value in QACC"),
    counted instead of printed."""

    def __init__(self):
        self.kinds: dict[str, int] = {}

    def __call__(self, message: str) -> None:
        kind = message.split(" at ")[0].split(". ")[0].strip()
        self.kinds[kind] = self.kinds.get(kind, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.kinds.values())

    def explain(self) -> str:
        """One line for a command's end: what the warnings were and why they are no error."""
        shown = "; ".join(f"{n} x {k}" for k, n in sorted(self.kinds.items(), key=lambda kv: -kv[1]))
        return (f"C MuJoCo warned of an unstable simulation {self.total} time"
                f"{'s' * (self.total != 1)} ({shown}): each such step was caught (an imagined robot or "
                f"a calibration hypothesis is flagged and scores the worst, a real move is rolled "
                f"back by the guards): guard events, not errors")


@contextlib.contextmanager
def counted():
    """Yields a Warnings that counts C MuJoCo's warnings until the block ends. MuJoCo prints each
    one as a raw "WARNING: Nan, Inf or huge value in QACC ..." line among a command's progress
    lines, from whichever thread stepped (mujoco.rollout's too); the guards already act on the
    divergence these announce (diverged(), the nonfinite check)."""
    seen = Warnings()
    previous = mujoco.get_mju_user_warning()
    _set_warning(seen)
    try:
        yield seen
    finally:
        _set_warning(previous)


def _set_warning(callback) -> None:
    """mujoco.set_mju_user_warning with the command's SIGINT and SIGTERM handlers held off until it
    returns: a Ctrl-C's KeyboardInterrupt raised while pybind11 converts the callable comes out as
    mujoco.UnexpectedError ("cannot find `callable`"), a traceback. A signal meanwhile is noted and
    sent again once the handlers are back (whichever thread the system gave it to)."""
    if threading.current_thread() is not threading.main_thread():
        mujoco.set_mju_user_warning(callback)
        return
    noted = []
    handlers = {s: signal.signal(s, lambda signum, frame: noted.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        mujoco.set_mju_user_warning(callback)
    finally:
        for s, handler in handlers.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        for signum in noted[:1]:
            signal.raise_signal(signum)
