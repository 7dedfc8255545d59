"""Online calibration: the imagination estimates the world's gravity, traction and viscosity from the
moves it has just watched, and adopts the estimate before the next planning cycle.

    calibrator = Calibrator(terrain, imagined_physics)
    ...after each real move, from its start state `before`, the executed `rates` (4,) and the real
    qpos at each 50 Hz frame `frames` (50, nq):
    estimate = calibrator.update(imagination, before, rates, frames)   # the imagination now uses it

The method is a search over batches of hypotheses that follows the estimate:
1. The last `window` real moves are kept (start state, rates, real frames).
2. The hypotheses are a local cube, the estimate times {1/s, 1, s} for every calibrated knob (27 for
   three knobs), plus one line per knob across its whole range (LINE_LEVELS values about 30% apart,
   the other knobs at the estimate), all in log space (viscosity in log(viscosity +
   VISCOSITY_SCALE), so that 0 is reachable); 76 hypotheses for all three knobs.
3. Every hypothesis re-imagines every kept move with the executed rates, all in ONE batched call:
   on the cpu backend mujoco.rollout gets one MjModel per batch row; on the mjx backend one jitted
   vmap over (hypothesis, move) rows replaces the mjx.Model's traced leaves opt.gravity,
   geom_friction and opt.viscosity per row (the model itself is an argument, never a constant).
4. Loss of a hypothesis: mean squared error of the chassis (x, z, 0.25 m x pitch) between imagined
   and real frames over the 50 frames of each kept move (pitch is scaled by the chassis half-length,
   so a radian counts as the metres its nose moves); over the kept moves, the geometric mean of
   (that error + LOSS_FLOOR**2), so that each move has one vote and a move no hypothesis explains
   cannot decide alone (with the arithmetic mean, one chaotic move made the estimate chase noise
   and doubled the prediction error of an imagination that was right to begin with).
5. The estimate moves only to a hypothesis that beats it by more than `tolerance` (relative): a knob
   whose effect is unobservable (traction above the no-slip threshold, viscosity in a thin medium)
   keeps its value. A line winner is a far jump (the slip basin of traction is only a factor ~1.4
   wide, too narrow for a local search to find from afar); it is refined by a parabola through its
   line neighbours and restarts the local search there. A cube winner moves each knob whose own
   move pays; a knob that stays is refined by a parabola through its cube neighbours and its
   spacing s halves: a shrinking search window, down to 2% for gravity.
6. The imagination is updated in place: cpu backend: imagination.model's opt.gravity,
   geom_friction[:, 0] and opt.viscosity; mjx backend: the same MjModel fields and
   imagination.mx.tree_replace of the traced leaves (same shapes and dtypes, so the planner's jitted
   cycle is not recompiled); imagination.physics is replaced to match.

MJX viscosity: mjx decides at put_model time whether fluid forces exist at all
(its option's has_fluid_params is static: density > 0 or viscosity > 0). An imagination built with
viscosity 0 would ignore every later viscosity leaf. So when viscosity is calibrated on the mjx
backend and the imagination has no fluid, the first update re-puts the model with a negligible
VISCOSITY_FLOOR (1e-6 Pa s) once (one recompilation of the planner's cycle), and from then on the
MjModel/mjx leaf keeps max(estimate, VISCOSITY_FLOOR) while imagination.physics reports the
estimate. The cpu backend carries the exact value.

Gradients: `gradient_steps` > 0 (mjx backend only) refines the search's winner with a few optax Adam
steps on the same loss, differentiated through the MJX rollout. It is off by default because it does
not help here. Measured on one real move (real gravity 4, viscosity 3; MJX float32, forward mode):
- Reverse mode is impossible: MJX's constraint solver is a lax.while_loop (unless opt.iterations is
  1), so the gradient is taken in forward mode (jax.jacfwd, one tangent pass per knob).
- The loss is not smooth where it matters: it jumps 400-fold between gravity 4.0 and 4.2 (a foot
  touches down a step earlier or later and the whole trajectory changes), and the gradient does not
  see the cliff; at gravity 3.5 it points away from 4, and around viscosity 3 (2.5 and 3.5) its sign
  is wrong on both sides. Traction has next to no gradient in the no-slip regime.
- It is expensive: compiling the forward-mode rollout took minutes on a CPU (about 6 minutes for
  one update on a busy 2-core machine, then about a minute per 3 steps), while the batched search
  (76 hypotheses x the kept moves, forward only) puts gravity within 5% after the first move in most
  runs (results/adaptation).
Reach for it, if at all, on an accelerator for a last polish of viscosity alone.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import itertools
import math
import os
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from mjx_imagine import constants, world
from mjx_imagine.config import IMAGINED, Physics, StepOptions
from mjx_imagine.imagination import cpu, kernel
from mjx_imagine.imagination import knobs as knobs_of
from mjx_imagine.imagination.imagine import Imagination
from mjx_imagine.terrain import Terrain

KNOBS = ("gravity", "friction", "viscosity")
VISCOSITY_SCALE = 0.1  # Pa s: below this the medium hardly touches this robot (log(v + scale) axis)
PITCH_METRES = 0.25  # a radian of chassis pitch counts as the chassis half-length in the loss
LOSS_FLOOR = 0.005  # m: RMS error below which moves are "explained" (the cheaper imagination's own)

# Search bounds (coordinates are log-space, see _to_coord) and grid spacings per knob.
BOUNDS = {"gravity": (0.5, 40.0), "friction": (0.08, 10.0), "viscosity": (0.0, 60.0)}
STEP0 = {"gravity": math.log(1.5), "friction": math.log(2.0), "viscosity": 1.5}
STEP_MIN = {"gravity": math.log(1.02), "friction": math.log(1.05), "viscosity": 0.05}
LINE_LEVELS = {"gravity": 17, "friction": 21, "viscosity": 11}  # ~30% apart; viscosity 0.64


def _to_coord(knob: str, value: float) -> float:
    if knob == "viscosity":
        return math.log(max(value, 0.0) + VISCOSITY_SCALE)
    return math.log(value)


def _from_coord(knob: str, u: float) -> float:
    lo, hi = BOUNDS[knob]
    v = math.exp(u) - VISCOSITY_SCALE if knob == "viscosity" else math.exp(u)
    return float(min(max(v, lo), hi))


def chassis_loss(imagined, real) -> np.ndarray:
    """imagined (..., 50, 3+) and real (50, 3+) chassis (x, z, pitch) -> mean squared error (...)."""
    d = np.asarray(imagined)[..., :3] - np.asarray(real)[..., :3]
    d = d * np.array([1.0, 1.0, PITCH_METRES])
    return np.mean(np.sum(d * d, axis=-1), axis=-1)


# ------------------------------------------------------------------------------------------------
# The batched hypothesis rollouts


@functools.partial(jax.jit, static_argnames=("steps_per_frame", "options"))
def hypotheses_mjx(mx, d0, rates, knobs, steps_per_frame: int, options: StepOptions):
    """n rows, each its own start state, rates and knobs, in one vmapped MJX rollout.

    d0: mjx.Data with a leading batch axis (n, ...); rates: (n, 4); knobs: (n, 3) gravity, friction,
    viscosity -> chassis frames (n, 50, 3) and flagged (n,)."""

    def one(d, r, k):
        out = kernel.rollout(knobs_of.with_knobs(mx, k), d, r, steps_per_frame, options, record=True)
        return out.frames[:, :3], out.flagged

    return jax.vmap(one)(d0, rates, knobs)


def _rows_cpu(imagination, moves, h, knobs):
    """cpu backend: h hypotheses x the moves in one mujoco.rollout call, one MjModel per row
    -> (frames (h*k, 50, 3), flagged (h*k,))."""
    model = imagination.model
    k = len(moves)
    models = []
    for i in range(h):
        m = copy.copy(model)
        knobs_of.set_knobs(m, *knobs[i * k])
        models.extend([m] * k)
    scratch = mujoco.MjData(model)
    init = np.tile(np.stack([cpu.full_state(model, scratch, m[0]) for m in moves]), (h, 1))
    warm = np.tile(np.stack([m[0].qacc_warmstart for m in moves]), (h, 1))
    control = np.tile(np.stack([m[1] for m in moves])[:, None, :], (h, 1, 1))
    nthread = min(os.cpu_count() or 1, h * k)
    datas = [mujoco.MjData(model) for _ in range(nthread)]
    spf = imagination.steps_per_frame
    states, _ = mj_rollout.rollout(models, datas, init, np.ascontiguousarray(control),
                                   nstep=spf * constants.FRAME_RATE, initial_warmstart=warm)
    qpos = states[:, spf - 1::spf, 1:1 + model.nq]
    starts = [m[0] for _ in range(h) for m in moves]
    return qpos[:, :, :3], cpu.flagged(model, states, control[:, 0], starts)


def _rows_mjx(imagination, moves, h, knobs):
    """mjx backend: h hypotheses x the moves, one jitted vmap -> (frames (h*k, 50, 3), flagged)."""
    d0s = [kernel.start_data(imagination.template, m[0]) for m in moves]
    d0 = jax.tree.map(lambda *xs: jnp.tile(jnp.stack(xs), (h,) + (1,) * xs[0].ndim), *d0s)
    dtype = imagination.template.qpos.dtype
    rates = np.tile(np.array([m[1] for m in moves]), (h, 1))
    frames, flagged = hypotheses_mjx(imagination.mx, d0, jnp.asarray(rates, dtype),
                                     jnp.asarray(knobs, dtype), imagination.steps_per_frame,
                                     imagination.options)
    return np.asarray(frames, np.float64), np.asarray(flagged)


def imagine_hypotheses(imagination: Imagination, moves, knobs) -> np.ndarray:
    """Loss of every hypothesis on every move, in one batched call.

    moves: list of (before State, rates (4,), real frames (50, nq)); knobs: (h, 3) gravity, friction,
    viscosity -> (h, len(moves)) mean squared chassis error (m^2), inf where the imagined robot
    exploded. Rows are hypothesis-major: row i * len(moves) + j is hypothesis i on move j."""
    knobs = np.asarray(knobs, np.float64)
    h, k = len(knobs), len(moves)
    rows = np.repeat(knobs, k, axis=0)
    if imagination.backend == "mjx":
        frames, flagged = _rows_mjx(imagination, moves, h, rows)
    else:
        frames, flagged = _rows_cpu(imagination, moves, h, rows)
    real = np.array([m[2][:, :3] for _ in range(h) for m in moves])
    loss = chassis_loss(frames, real)
    loss = np.where(flagged | ~np.isfinite(loss), np.inf, loss)
    return loss.reshape(h, k)


# ------------------------------------------------------------------------------------------------
# Optional gradient refinement (mjx backend)


def gradient_refine(imagination, moves, knobs, names, steps: int, learning_rate: float = 0.05):
    """A few optax Adam steps on the log-space knobs in `names`, through the MJX rollout.

    Returns the refined (3,) knobs and their loss; off by default (see the module docstring)."""
    import optax

    k = len(moves)
    d0s = [kernel.start_data(imagination.template, m[0]) for m in moves]
    d0 = jax.tree.map(lambda *xs: jnp.stack(xs), *d0s)
    dtype = imagination.template.qpos.dtype
    rates = jnp.asarray(np.array([m[1] for m in moves]), dtype)
    real = jnp.asarray(np.array([m[2][:, :3] for m in moves]), dtype)
    mask = jnp.asarray([n in names for n in KNOBS])
    coords0 = jnp.asarray([_to_coord(n, v) for n, v in zip(KNOBS, knobs)], dtype)
    spf = imagination.steps_per_frame
    scale = jnp.asarray([1.0, 1.0, PITCH_METRES], dtype)

    def values(u):
        v = jnp.exp(u)
        return v.at[2].add(-VISCOSITY_SCALE).clip(min=0.0)

    def loss_fn(u):  # the search's loss: geometric mean over moves of (MSE + LOSS_FLOOR**2)
        u = jnp.where(mask, u, coords0)
        frames, _ = hypotheses_mjx(imagination.mx, d0, rates, jnp.tile(values(u), (k, 1)), spf,
                                   imagination.options)
        d = (frames - real) * scale
        mse = jnp.mean(jnp.sum(d * d, axis=-1), axis=-1)
        return jnp.exp(jnp.mean(jnp.log(mse + LOSS_FLOOR ** 2)))

    def with_value(u):
        value = loss_fn(u)
        return value, value

    # Forward mode: MJX's constraint solver is a while_loop, which reverse mode cannot go through
    # (unless opt.iterations == 1); with at most three knobs, jacfwd costs three tangent passes.
    jac = jax.jit(jax.jacfwd(with_value, has_aux=True))

    def grad(u):
        g, value = jac(u)
        return value, g

    opt = optax.adam(learning_rate)
    u, state = coords0, opt.init(coords0)
    best_u, best_loss = u, float(loss_fn(u))
    for _ in range(steps):
        value, g = grad(u)
        if float(value) < best_loss:
            best_u, best_loss = u, float(value)
        g = jnp.where(mask & jnp.isfinite(g), g, 0.0)
        updates, state = opt.update(g, state)
        u = optax.apply_updates(u, updates)
    final = float(loss_fn(u))
    if final < best_loss:
        best_u, best_loss = u, final
    refined = [_from_coord(n, float(c)) for n, c in zip(KNOBS, np.asarray(best_u))]
    return refined, best_loss


# ------------------------------------------------------------------------------------------------


def settings(calibrator: "Calibrator | None" = None) -> dict:
    """The calibration's settings, for records (a study reuses runs only with identical ones)."""
    out = {"loss": "geometric mean over kept moves of (chassis MSE + floor^2)",
           "loss_floor": LOSS_FLOOR, "pitch_metres": PITCH_METRES, "bounds": BOUNDS,
           "line_levels": LINE_LEVELS, "viscosity_scale": VISCOSITY_SCALE}
    calibrator = calibrator or Calibrator(None)  # the defaults
    return out | {"knobs": list(calibrator.knobs), "window": calibrator.window,
                  "tolerance": calibrator.tolerance, "gradient_steps": calibrator.gradient_steps}


class Calibrator:
    """A running estimate of the world's knobs from the real moves seen so far (module docstring).

    knobs: which of gravity, friction, viscosity to estimate (the others stay as imagined);
    window: real moves kept and re-imagined at every update; line_levels: hypotheses on each knob's
    line across its whole range (None: LINE_LEVELS, 0: no lines, local search only); tolerance:
    relative loss improvement a knob needs before it moves; gradient_steps: optax refinement of the
    winner through the MJX rollout (mjx backend only; default off, see the module docstring)."""

    def __init__(self, terrain: Terrain | None, imagined_physics: Physics = IMAGINED,
                 knobs=KNOBS, window: int = 4, line_levels: int | None = None,
                 tolerance: float = 0.1, gradient_steps: int = 0):
        knobs = tuple(knobs)
        if not knobs or any(k not in KNOBS for k in knobs):
            raise ValueError(f"knobs must be a non-empty subset of {KNOBS}, got {knobs!r}")
        if window < 1:
            raise ValueError("window must be >= 1")
        if line_levels is not None and line_levels != 0 and line_levels < 3:
            raise ValueError("line_levels must be 0 (no lines) or >= 3")
        self.terrain = terrain
        self.knobs = tuple(k for k in KNOBS if k in knobs)
        self.window = window
        self.tolerance = tolerance
        self.gradient_steps = gradient_steps
        self.estimate = {k: float(getattr(imagined_physics, k)) for k in KNOBS}
        self.step = {k: STEP0[k] for k in self.knobs}
        self.lines = {k: line(k, LINE_LEVELS[k] if line_levels is None else line_levels)
                      for k in self.knobs}
        self.moves: list[tuple] = []

    def hypotheses(self) -> tuple[np.ndarray, list[tuple]]:
        """Knob rows (h, 3) around the current estimate and where each came from: ("cube", offsets
        per calibrated knob in -1, 0, 1) or ("line", knob, level index). Row 0 is the estimate."""
        centre = [_to_coord(k, self.estimate[k]) for k in self.knobs]
        rows, tags = [], []
        cube = sorted(itertools.product((-1, 0, 1), repeat=len(self.knobs)), key=lambda o: any(o))
        for off in cube:
            row = dict(self.estimate)
            for k, u, o in zip(self.knobs, centre, off):
                row[k] = _from_coord(k, u + o * self.step[k])
            rows.append([row[k] for k in KNOBS])
            tags.append(("cube", off))
        for k in self.knobs:
            for i, u in enumerate(self.lines[k]):
                row = dict(self.estimate, **{k: _from_coord(k, u)})
                rows.append([row[n] for n in KNOBS])
                tags.append(("line", k, i))
        return np.array(rows), tags

    def losses(self, imagination, knobs) -> np.ndarray:
        """(h,) loss over the kept moves: the geometric mean of each move's mean squared error plus
        LOSS_FLOOR**2, so that every move has an equal vote and one move that no hypothesis can
        explain (a chaotic tumble) cannot decide alone. On mjx the window is padded to a fixed size
        (weight 0) so that every update has the same batch shape and compiles once."""
        moves, weight = list(self.moves), np.ones(len(self.moves))
        if imagination.backend == "mjx" and len(moves) < self.window:
            pad = self.window - len(moves)
            moves += [moves[-1]] * pad
            weight = np.concatenate([weight, np.zeros(pad)])
        loss = imagine_hypotheses(imagination, moves, knobs)
        exploded = np.isinf(loss[:, weight > 0]).any(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            log = np.log(np.nan_to_num(loss, posinf=1.0) + LOSS_FLOOR ** 2)
        return np.where(exploded, np.inf, np.exp(log @ weight / weight.sum()))

    def update(self, imagination: Imagination, before: world.State, rates,
               frames) -> dict:
        """Learns from the move just observed and updates `imagination` in place (a move that was not
        a simulated second, such as a frozen guard hold, is skipped: "skipped": True).

        before: the real state at the move's start; rates (4,) executed; frames (50, nq) real qpos
        at each 50 Hz frame. Returns the estimate for run.json: gravity, friction, viscosity, loss
        (the new estimate's chassis error over the kept moves, m: the square root of the search's
        loss, so never below LOSS_FLOOR), loss_before (the previous estimate's, same moves),
        hypotheses, moves, wall_seconds."""
        t0 = time.perf_counter()
        frames = np.asarray(frames, np.float64)
        if frames.ndim != 2 or frames.shape[0] != constants.FRAME_RATE or \
                not np.all(np.isfinite(frames)) or \
                np.ptp(frames, axis=0).max() == 0.0:
            # Not a simulated second (cut short, or the planner's guard hold, which freezes the
            # robot without physics): it teaches nothing about the knobs. Keep the estimate.
            return self._record(float("nan"), float("nan"), 0, t0, skipped=True)
        if imagination.backend == "mjx" and "viscosity" in self.knobs:
            imagination.ensure_fluid()
        self.moves.append((before, np.asarray(rates, np.float64).copy(), frames.copy()))
        self.moves = self.moves[-self.window:]
        knobs, tags = self.hypotheses()
        loss = self.losses(imagination, knobs)
        loss_before = float(loss[0])
        new, chosen = self.choose(knobs, tags, loss)

        if self.gradient_steps and imagination.backend == "mjx":
            refined, refined_loss = gradient_refine(
                imagination, self.moves, [new[k] for k in KNOBS], self.knobs, self.gradient_steps)
            if refined_loss < chosen:
                new, chosen = dict(zip(KNOBS, refined)), refined_loss
        self.estimate = new
        imagination.set_physics(dataclasses.replace(imagination.physics, **new))
        return self._record(chosen, loss_before, len(knobs), t0)

    def _record(self, loss, loss_before, hypotheses, t0, skipped=False) -> dict:
        out = {
            "gravity": self.estimate["gravity"],
            "friction": self.estimate["friction"],
            "viscosity": self.estimate["viscosity"],
            "loss": math.sqrt(loss) if math.isfinite(loss) else None,
            "loss_before": math.sqrt(loss_before) if math.isfinite(loss_before) else None,
            "hypotheses": int(hypotheses),
            "moves": len(self.moves),
            "wall_seconds": time.perf_counter() - t0,
        }
        return out | {"skipped": True} if skipped else out

    def choose(self, knobs, tags, loss) -> tuple[dict, float]:
        """The next estimate from the hypotheses' losses; adapts the local search's spacing."""
        here = loss[0]
        best = int(np.argmin(loss))
        significant = lambda a, b: b < a * (1.0 - self.tolerance)  # noqa: E731  (b beats a)
        if not np.isfinite(loss[best]) or not significant(here, loss[best]):
            # The estimate is (as good as) the best here: it is a minimum at this scale; zoom in.
            for k in self.knobs:
                self.step[k] = max(self.step[k] * 0.5, STEP_MIN[k])
            return dict(self.estimate), float(here)
        index = {tag: i for i, tag in enumerate(tags)}
        if tags[best][0] == "line":
            _, k, i = tags[best]
            u = self.lines[k]
            spacing = float(u[1] - u[0])
            profile = [loss[index[("line", k, j)]] for j in range(max(i - 1, 0), min(i + 2, len(u)))]
            coord = u[i] + (_parabola(*profile) * spacing if len(profile) == 3 else 0.0)
            self.step[k] = max(0.75 * spacing, STEP_MIN[k])
            return dict(self.estimate, **{k: _from_coord(k, coord)}), float(loss[best])
        # Best in the local cube: move each knob whose move pays by itself; parabola-refine it.
        off = list(tags[best][1])
        for j, k in enumerate(self.knobs):
            if off[j] and not significant(loss[index[("cube", tuple(off[:j] + [0] + off[j + 1:]))]],
                                          loss[best]):
                off[j] = 0
        new = dict(self.estimate)
        for j, k in enumerate(self.knobs):
            profile = [loss[index[("cube", tuple(off[:j] + [o] + off[j + 1:]))]] for o in (-1, 0, 1)]
            u = _to_coord(k, self.estimate[k]) + off[j] * self.step[k]
            if off[j] == 0:
                u += _parabola(*profile) * self.step[k]
                self.step[k] = max(self.step[k] * 0.5, STEP_MIN[k])
            new[k] = _from_coord(k, u)
        return new, float(loss[index[("cube", tuple(off))]])


def _parabola(lo, mid, hi) -> float:
    """Vertex of the parabola through (-1, lo), (0, mid), (1, hi), clipped to [-0.5, 0.5]; 0 if the
    three points do not bend upwards around the middle."""
    curv = lo - 2.0 * mid + hi
    if not (np.isfinite(curv) and curv > 0 and mid <= min(lo, hi)):
        return 0.0
    return float(np.clip(0.5 * (lo - hi) / curv, -0.5, 0.5))


def line(knob: str, levels: int) -> np.ndarray:
    """Coordinates of `levels` hypotheses spread evenly (in log space) over a knob's whole range."""
    if not levels:
        return np.zeros(0)
    lo, hi = BOUNDS[knob]
    return np.linspace(_to_coord(knob, lo), _to_coord(knob, hi), levels)
