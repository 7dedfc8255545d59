"""Where the mjx imagination's start-up time goes: tracing (Python), lowering to HLO, XLA compiling.

    python benchmarks/startup.py --terrains flat,rectangles --populations 64 --json out.json

Each row builds an imagination, then traces, lowers and compiles mi.imagine_population (the jitted
kernel the imagination calls) for one population, timing each stage apart (jit's trace, lower and
compile, JAX's caches cleared first, so that no row reuses another's work), and reports XLA's own
estimate of the bytes the compiled program accesses (a check that two versions compiled the same
program). A planner or benchmark pays these seconds once per model structure and population size;
tracing and lowering are host work, done by the CPU of a GPU machine too. Prints the versions and
device first, a table last.
"""

from __future__ import annotations

import argparse
import time

from _common import course, csv, emit, header, random_rates, write_json

import mjx_imagine as mi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=csv(str), default=["flat", "rectangles"])
    ap.add_argument("--populations", type=csv(int), default=[64])
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    if not args.populations or min(args.populations) < 1:
        ap.exit(2, "startup: --populations must be integers >= 1\n")

    import jax
    import jax.numpy as jnp

    from mjx_imagine import world

    try:
        courses = [course(name) for name in args.terrains]
    except ValueError as e:
        ap.exit(2, f"startup: {e}\n")
    device = header()
    rows = []
    for t in courses:
        im = mi.Imagination(t, mi.IMAGINED, "mjx")
        state = mi.capture(mi.start(mi.real_world(t), x=1.5, lift=world.drop_lift(t, 1.5)))
        for p in args.populations:
            rates = im.place(jnp.asarray(random_rates(p), jnp.float32))
            d0 = im.start(state)
            jax.clear_caches()  # jit's caches would otherwise hand back an earlier row's trace
            t0 = time.perf_counter()
            traced = mi.imagine_population.trace(im.mx, d0, rates, steps_per_frame=im.steps_per_frame,
                                                 options=im.options, sharding=im.sharding)
            t1 = time.perf_counter()
            lowered = traced.lower()
            t2 = time.perf_counter()
            compiled = lowered.compile()
            t3 = time.perf_counter()
            cost = compiled.cost_analysis()
            cost = cost[0] if isinstance(cost, list) else cost
            emit(rows, {"terrain": t.name, "p": p, "device": device, "trace_s": t1 - t0,
                        "lower_s": t2 - t1, "compile_s": t3 - t2,
                        "bytes_accessed": float(cost.get("bytes accessed", float("nan")))})
    write_json(args.json, rows)
    print(f"{'terrain':14s} {'p':>6s} {'trace s':>8s} {'lower s':>8s} {'compile s':>9s} {'XLA bytes':>10s}")
    for r in rows:
        print(f"{r['terrain']:14s} {r['p']:6d} {r['trace_s']:8.2f} {r['lower_s']:8.2f} {r['compile_s']:9.2f} "
              f"{r['bytes_accessed']:10.4g}")


if __name__ == "__main__":
    main()
