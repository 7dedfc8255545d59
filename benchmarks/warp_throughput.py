"""The warp backend (MJX's Warp implementation, MuJoCo Warp) beside the mjx backend, in one run.

    python benchmarks/warp_throughput.py --terrains flat,rectangles --populations 4096,16384 --json out.json

Needs warp-lang (the `warp` extra) and, for speed, a CUDA GPU; it also runs on a CPU.
For each terrain and population: the same random rates held for one second from the settled start,
imagined by both backends as the planner runs them (imagine.Imagination): warp, jit(vmap(scan(
mjx.step))) on the Warp model of the whole course (MuJoCo Warp has a broadphase: no obstacle window,
no caps), and mjx (JAX, windowed, pair caps), each with the guards at every step. Compile seconds
(first call minus a steady call), wall seconds per one-second imagination (median of --repeats),
physics steps/s, ISPS, and the robots the guards flagged (a Warp robot whose buffers fill is one).

Accuracy, so that speed is not bought with wrong answers: --check N candidates from two start
states (the settled start, and the robot set down among the course's obstacles at --check-x) are
ranked by each backend against the cpu backend (float64 C MuJoCo, the same timestep and solver
effort): Spearman, the largest |dx| difference, and the regret of each one's pick. Warp's buffers
(--contacts per robot, pooled, and --njmax constraint rows per robot) are sized as the warp backend
sizes them; the fullest they got during one second of the N candidates from the second start is
reported against those sizes.
"""

from __future__ import annotations

import argparse

from _common import csv, emit, header, random_rates, throughput, timed, versus, write_json

import mjx_imagine as mi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=csv(str), default=["flat", "rectangles"])
    ap.add_argument("--populations", type=csv(int), default=[1024, 4096, 16384])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--contacts", type=int, default=None, help="Warp contacts allocated per robot "
                    "(default: imagine.WARP_CONTACTS)")
    ap.add_argument("--njmax", type=int, default=None, help="Warp constraint rows allocated per robot "
                    "(default: imagine.WARP_NJMAX)")
    ap.add_argument("--check", type=int, default=1000, help="candidates per start for the accuracy check (0: none)")
    ap.add_argument("--check-x", type=float, default=3.0, help="chassis x (m) of the second start")
    ap.add_argument("--no-jax", action="store_true", help="skip the JAX rows")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    bad = [n for n in ("repeats", "contacts", "njmax") if getattr(args, n) is not None and getattr(args, n) < 1]
    bad += ["populations"] if not args.populations or min(args.populations) < 1 else []
    if bad or args.check < 0:
        ap.exit(2, f"warp_throughput: --{bad[0]} must be positive\n" if bad
                else "warp_throughput: --check must be 0 or more\n")

    from mjx_imagine.imagination import imagine
    from mjx_imagine.physics import mjx_model

    try:
        terrains = {name: mi.resolve_terrain(name) for name in args.terrains}
    except mi.TerrainError as e:
        ap.exit(2, f"warp_throughput: {e}\n")
    mjx = mjx_model.import_mjx()
    if not mjx.warp.WARP_INSTALLED:
        ap.exit(2, "warp_throughput: warp-lang is not installed (pip install -e '.[warp]' in the project)\n")
    import warp

    contacts, njmax = args.contacts or imagine.WARP_CONTACTS, args.njmax or imagine.WARP_NJMAX
    device = header()
    print(f"warp {warp.__version__}; buffers: {contacts} contacts per robot (pooled), "
          f"{njmax} constraint rows per robot", flush=True)
    rows = []
    for name, t in terrains.items():
        ims = {"warp": mi.Imagination(t, backend="warp", warp_contacts=contacts, warp_njmax=njmax)}
        if not args.no_jax:
            ims["jax"] = mi.Imagination(t, backend="mjx")
        state = mi.capture(mi.start(ims["warp"].model))
        for p in args.populations:
            rates = random_rates(p)
            for engine, im in ims.items():
                row = {"terrain": name, "engine": engine, "device": device, "population": p,
                       "ngeom": int(im.model.ngeom), "timestep": im.model.opt.timestep,
                       "window": im.window is not None}
                first, wall, res = timed(lambda: im.imagine(state, rates), args.repeats)
                emit(rows, row | throughput(p, im.nstep, wall, first) | {"flagged": int(res.flagged.sum())})
        if args.check:
            for row in agreement(t, state, ims, args.check, args.check_x, mjx):
                emit(rows, row | {"terrain": name, "device": device})
    print_table(rows)
    write_json(args.json, {"device": device, "warp": warp.__version__, "rows": rows})


def buffer_use(mjx, im, state, rates) -> dict:
    """The fullest Warp's pooled contacts and each robot's constraint rows got over one second of
    `rates` from `state`, against the warp backend's sizes (jit(vmap(scan)) of bare steps)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_imagine.physics.mjx_model import impl

    d0 = im.start(state, len(rates))
    size = impl(d0)  # MuJoCo Warp's buffer sizes and counts

    def one(rates):
        def body(carry, _):
            d, nacon, nefc = carry
            d = mjx.step(im.mx, d)
            return (d, jnp.maximum(nacon, impl(d).nacon[0]), jnp.maximum(nefc, impl(d).nefc)), None

        zero = jnp.zeros((), jnp.int32)
        (_, nacon, nefc), _ = jax.lax.scan(body, (d0.replace(ctrl=rates), zero, zero), None,
                                           length=im.nstep)
        return nacon, nefc

    nacon, nefc = (int(np.max(a)) for a in jax.jit(jax.vmap(one))(jnp.asarray(rates, d0.qpos.dtype)))
    return {"contacts_max": nacon, "contacts_alloc": size.naconmax, "nefc_max": nefc, "njmax": size.njmax,
            "full": nacon >= size.naconmax or nefc >= size.njmax}


def agreement(t, settled, ims, n, x, mjx):
    """Rank agreement with the cpu backend from the settled start and from a start at chassis x,
    then Warp's buffer use from the second start."""
    from mjx_imagine import world

    cpu = mi.Imagination(t, backend="cpu")
    warp_im = ims["warp"]
    dropped = mi.capture(mi.start(warp_im.model, x - warp_im.offset[0], world.drop_lift(t, x)))
    rates = random_rates(n, seed=1)
    for label, state in {"start": settled, f"x={x:g}": dropped}.items():
        ref = cpu.imagine(state, rates).dx
        for engine, im in ims.items():
            yield {"check": label, "engine": engine, "candidates": n} | versus(ref, im.imagine(state, rates))
    cpu.close()
    yield {"buffers": f"x={x:g}", "candidates": n} | buffer_use(mjx, warp_im, dropped, rates)


def print_table(rows):
    print()
    print(f"{'terrain':11} {'engine':6} {'p':>6} {'compile s':>9} {'wall s':>8} {'steps/s':>9} {'ISPS':>9} "
          f"{'flagged':>7}")
    for r in rows:
        if "isps" in r:
            print(f"{r['terrain']:11} {r['engine']:6} {r['population']:>6} {r['compile_s']:>9.1f} "
                  f"{r['wall_s']:>8.3f} {r['steps_per_s']:>9.3g} {r['isps']:>9.0f} {r['flagged']:>7}")
    print()
    print(f"{'terrain':11} {'start':8} {'engine':6} {'n':>5} {'Spearman':>8} {'max|dx err| m':>13} "
          f"{'regret m':>8} {'flagged':>7}")
    for r in rows:
        if "spearman" in r:
            print(f"{r['terrain']:11} {r['check']:8} {r['engine']:6} {r['candidates']:>5} {r['spearman']:>8.4f} "
                  f"{r['max_abs_dx_err']:>13.4f} {r['best_regret']:>8.4f} {r['flagged']:>7}")
    for r in rows:
        if "buffers" in r:
            print(f"{r['terrain']:11} Warp buffers over one second of {r['candidates']} robots from "
                  f"{r['buffers']}: contacts {r['contacts_max']}/{r['contacts_alloc']} (pooled), "
                  f"constraint rows {r['nefc_max']}/{r['njmax']} (per robot){' FULL' if r['full'] else ''}")


if __name__ == "__main__":
    main()
