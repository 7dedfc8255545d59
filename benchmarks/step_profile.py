"""Where an imagined physics step's time goes: MJX's step cut into its stages, each timed alone.

    python benchmarks/step_profile.py --terrains rectangles,flat --populations 30,4096,16384 --json out.json

The population is first rolled out for --settle seconds with random rates (by C MuJoCo on the same
model), so that the profiled state is a robot mid-move among the obstacles, not one standing still. Then each stage of one
`pairs.step` (MJX's step as the imagination runs it, plus the guards it checks at every step) is vmapped over the population, run
--inner times in one jitted loop on its own input (so host dispatch is not what is timed), and timed
(median of --repeats loops, compile excluded):

    smooth       kinematics, com, composite inertia, mass matrix factor
    collision    every allowed geom pair's collision function, then the contact caps
    constraint   the contact rows (pyramidal friction cones) and their Jacobians
    dynamics     transmission, velocity terms (com velocity, passive, RNE), actuation, smooth qacc
    solver       the Newton solver (opt.iterations, line search opt.ls_iterations)
    integrate    semi-implicit Euler
    guards       the rollout's per-step checks (guards.step_flags)

Each row gives device ms per call, its share of the stages' sum, and the number of kernels XLA
compiled the timing loop to (fusions, library calls and unfused copies in the optimised HLO; the
solver's own loop counts once, so its count is one iteration plus its set-up; "floor" gives the
loop's own), and the bytes and flops per world that XLA's cost analysis gives one call of the
stage (inputs donated; the solver's loop again counted once): on a GPU at large p, where a step is
bound by memory traffic rather than launches, bytes per world over the card's bandwidth bounds
the steps per second. "step" is the whole step plus
guards in one jit, as the rollout's scan body runs it; "floor" is the timing loop with nothing in it
but its nudges; "rollout" is one real one-second imagination divided by its steps.
Also reported: what the solver is handed (contact slots per world after the caps, contacts actually
touching, constraint rows). Prints the versions and device first, a table last.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time

import numpy as np
from _common import (
    SETTING_HELP,
    course,
    cpus,
    csv,
    emit,
    header,
    imagination_physics,
    random_rates,
    timed,
    write_json,
)

import mjx_imagine as mi

# One kernel launch per fusion, library call (cuBLAS, cuSolver, ...) or unfused copy in the
# optimised HLO; instructions inside fused computations are part of their fusion's kernel.
_KERNEL = re.compile(r"=\s*\S+\s+(fusion|custom-call|copy|sort|scatter|gather|dynamic-update-slice)\(")


def kernel_count(hlo_text: str) -> int:
    """Kernel launches in an optimised HLO module's text (a loop body counted once)."""
    count, fused = 0, False
    for line in hlo_text.splitlines():
        head = line.lstrip()
        if head.startswith(("%", "ENTRY")) and head.rstrip().endswith("{"):
            fused = head.startswith("%fused") or "fused_computation" in head.split(" ")[0]
            continue
        if not fused and _KERNEL.search(line):
            count += 1
    return count


def stages(guards, options):
    """(name, fn(m, d, saturated) -> (d, saturated)): one pairs.step with `options` (the
    imagination's StepOptions) plus guards, in order. MJX's stages are its public functions (the
    ones pairs.step calls); the collision stage is pairs.py's."""
    from mjx_imagine.physics import mjx_model, pairs

    mjx = mjx_model.import_mjx()

    def keep(f):
        return lambda m, d, s: (pairs.unrolled(m, f, options)(d), s)

    def smooth_stage(m, d):
        for f in (mjx.kinematics, mjx.com_pos, mjx.camlight, mjx.tendon, mjx.crb, mjx.tendon_armature,
                  mjx.factor_m):
            d = f(m, d)
        return d

    def dynamics(m, d):
        d = mjx.transmission(m, d)
        for f in (mjx.fwd_velocity, mjx.fwd_actuation, mjx.fwd_acceleration):
            d = f(m, d)
        return d

    def guard(m, d, s):
        _, s = guards.step_flags(m, d, s)
        return d, s

    return [
        ("smooth", keep(smooth_stage)),
        ("collision", keep(lambda m, d: pairs.collision(m, d, options))),
        ("constraint", keep(mjx.make_constraint)),
        ("dynamics", keep(dynamics)),
        ("solver", keep(mjx.solve)),
        ("integrate", keep(mjx.euler)),
        ("guards", guard),
    ]


def looped(fn, k, jax, jnp):
    """fn applied k times in one jitted loop, so that the time per call is the device's, not the
    host's dispatch. Every float input is nudged by i * 1e-30 in iteration i (below float32
    resolution for any nonzero value a step holds; zeros become ~1e-29): without a real dependence on the loop counter, XLA hoists
    the loop-invariant work out of the loop (an optimization barrier does not stop it)."""
    def run(m, d, s):
        def body(i, carry):
            eps = i.astype(jnp.float32) * 1e-30
            nudged = jax.tree.map(
                lambda a: a + eps.astype(a.dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a, d)
            return fn(m, nudged, s)
        return jax.lax.fori_loop(0, k, body, (d, s))
    return jax.jit(run)


def timed_loop(fn, args, inner, repeats, jax, jnp):
    """(compile s, device ms per call, kernels in the loop, the last call's output) of fn, from one
    compiled loop of `inner` calls: the median over `repeats` runs of it."""
    t0 = time.perf_counter()
    f = looped(fn, inner, jax, jnp).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(f(*args))
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        walls.append(time.perf_counter() - t0)
    return compile_s, 1e3 * statistics.median(walls) / inner, kernel_count(f.as_text()), out


def traffic(fn, args, p, jax):
    """(bytes, flops) per world of one call of fn as XLA compiles it for this device, by XLA's own
    cost analysis: inputs donated, so that state passed through unchanged is not counted as a copy.
    A while loop's body counts once (the solver's iterations, like its kernels)."""
    cost = jax.jit(fn, donate_argnums=(1, 2)).lower(*args).compile().cost_analysis()
    cost = (cost[0] if isinstance(cost, list) else cost) or {}
    return cost.get("bytes accessed", 0.0) / p, cost.get("flops", 0.0) / p


def settled(im, state, rates, seconds, jax, jnp, mujoco):
    """The population after `seconds` of its rates, simulated by C MuJoCo on the imagination's own
    model (no compile), as a batched mjx.Data: robots mid-move, touching what they touch."""
    from mujoco import rollout

    from mjx_imagine.imagination import cpu  # the cpu backend's state vector, as it hands it to rollout

    d0 = im.start(state)  # centres the obstacle window first: the C rollout must meet the obstacles
    init = cpu.full_state(im.model, mujoco.MjData(im.model), state)[None]
    nthread = cpus()
    with rollout.Rollout(nthread=nthread) as pool:
        states, _ = pool.rollout(im.model, [mujoco.MjData(im.model) for _ in range(nthread)],
                                 init, np.ascontiguousarray(rates[:, None, :]),
                                 nstep=round(seconds / im.model.opt.timestep))
    last = states[:, -1]
    nq, nv, na = im.model.nq, im.model.nv, im.model.na
    dtype = im.template.qpos.dtype

    def one(x, r):
        return d0.replace(qpos=x[1:1 + nq], qvel=x[1 + nq:1 + nq + nv], act=x[1 + nq + nv:1 + nq + nv + na],
                          ctrl=r)

    return jax.vmap(one)(jnp.asarray(last, dtype), jnp.asarray(rates, dtype))


def profile(im, p, settle_s, inner, repeats, jax, jnp, mujoco, guards):
    from mjx_imagine.physics import mjx_model, pairs

    state = mi.capture(mi.start(im.model))
    rates = random_rates(p)
    d = settled(im, state, rates, settle_s, jax, jnp, mujoco)
    sat = jnp.zeros((p, im.mx.nu), jnp.int32)

    def whole(m, d, s):
        d = pairs.step(m, d, im.options)
        _, s = guards.step_flags(m, d, s)
        return d, s

    # Each stage runs on the previous stage's output; the whole step (and the empty loop) on the start.
    start, rows = d, []
    for name, fn in stages(guards, im.options) + [("step", whole), ("floor", lambda m, d, s: (d, s))]:
        whole_step = name in ("step", "floor")
        batched, args = jax.vmap(fn, in_axes=(None, 0, 0)), (im.mx, start if whole_step else d, sat)
        compile_s, ms, kernels, (out, _) = timed_loop(batched, args, inner, repeats, jax, jnp)
        nbytes, flops = traffic(batched, jax.tree.map(jnp.copy, args), p, jax)
        rows.append({"stage": name, "ms": ms, "compile_s": compile_s, "kernels": kernels,
                     "bytes_per_world": nbytes, "flops_per_world": flops})
        if name == "collision":
            after_collision = mjx_model.impl(out)  # where MJX keeps contacts and constraint rows
        if not whole_step:
            d = out

    _, wall, _ = timed(lambda: im.imagine(state, rates), repeats)
    rows.append({"stage": "rollout", "ms": 1e3 * wall / im.nstep,
                 "compile_s": None, "kernels": None})

    dist = np.asarray(after_collision.contact.dist).reshape(p, -1)
    touching = (dist < 0).sum(axis=1)
    solved = {
        "contact_slots": int(dist.shape[1]),
        "touching_mean": float(touching.mean()), "touching_max": int(touching.max()),
        "efc_rows": int(after_collision.efc_J.shape[-2]),
        # Under vmap the solver's while loop runs until every world has converged or hit the cap.
        "solver_iterations_cap": int(im.mx.opt.iterations),
    }
    return rows, solved


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--populations", type=csv(int), default=[30, 4096, 16384])
    ap.add_argument("--terrains", type=csv(str), default=["rectangles", "flat"])
    ap.add_argument("--physics", type=csv(str), default=["default"], help=SETTING_HELP)
    ap.add_argument("--settle", type=float, default=0.5, help="seconds of random motion before profiling")
    ap.add_argument("--inner", type=int, default=20, help="stage calls per timed loop")
    ap.add_argument("--repeats", type=int, default=5, help="timed loops per stage (median)")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import mujoco

    from mjx_imagine.physics import guards

    try:
        physics_of = {setting: imagination_physics(setting) for setting in args.physics}
    except ValueError as e:
        ap.exit(2, f"step_profile: {e}\n")
    device = header()
    results = []
    for tname, setting in [(t, s) for t in args.terrains for s in args.physics]:
        physics = physics_of[setting]
        im = mi.Imagination(course(tname), physics, "mjx")
        for p in args.populations:
            rows, solved = profile(im, p, args.settle, args.inner, args.repeats, jax, jnp, mujoco, guards)
            result = {"terrain": tname, "physics": setting, "population": p, "device": device,
                      "solver": f"{physics.on_mjx.iterations}/{physics.on_mjx.ls_iterations}",
                      "caps": f"{physics.max_geom_pairs}/{physics.max_contact_points}",
                      "chassis": physics.chassis, "stages": rows, **solved}
            emit(results, result)
    print_table(results)
    write_json(args.json, {"device": device, "results": results})


def print_table(results):
    for r in results:
        stages = {s["stage"]: s for s in r["stages"]}
        parts = [s for s in r["stages"] if s["stage"] not in ("step", "floor", "rollout")]
        total = sum(s["ms"] for s in parts)
        p = r["population"]
        print(f"\n{r['terrain']}  p={p}  solver {r['solver']}  caps {r['caps']}  {r['chassis']} chassis  slots "
              f"{r['contact_slots']}  touching {r['touching_mean']:.1f} (max {r['touching_max']})  "
              f"rows {r['efc_rows']}  solver iterations <= {r['solver_iterations_cap']}")
        print(f"  {'stage':11s} {'ms':>8s} {'share':>6s} {'kernels':>7s} {'steps/s':>10s} {'compile s':>9s} "
              f"{'KB/world':>8s} {'kflop/world':>11s}")

        def line(name, s, share=""):
            k = "" if s.get("kernels") is None else s["kernels"]
            c = "" if s.get("compile_s") is None else f"{s['compile_s']:.1f}"
            kb = "" if s.get("bytes_per_world") is None else f"{s['bytes_per_world'] / 1e3:.1f}"
            kf = "" if s.get("flops_per_world") is None else f"{s['flops_per_world'] / 1e3:.1f}"
            print(f"  {name:11s} {s['ms']:8.3f} {share:>6s} {k:>7} {p / s['ms'] * 1e3:10.3g} {c:>9s} {kb:>8s} {kf:>11s}")

        for s in parts:
            line(s["stage"], s, f"{s['ms'] / total:.1%}")
        line("sum", {"ms": total, "kernels": sum(s["kernels"] for s in parts),
                     "bytes_per_world": sum(s["bytes_per_world"] for s in parts),
                     "flops_per_world": sum(s["flops_per_world"] for s in parts)})
        for name in ("step", "floor", "rollout"):
            line(name, stages[name])
    sys.stdout.flush()


if __name__ == "__main__":
    main()
