"""Where the mjx imagination's start-up time goes: tracing (Python), lowering to HLO, XLA compiling.

    python benchmarks/startup.py --terrains flat,rectangles --populations 64 --json out.json

Each row builds an imagination, then traces, lowers and compiles kernel.imagine_population for one
population, timing each stage apart (jit's trace, lower and compile), and reports XLA's own
estimate of the bytes the compiled program accesses (a check that two versions compiled the same
program). A planner or benchmark pays these seconds once per model structure and population size;
tracing and lowering are host work, done by the CPU of a GPU machine too. Prints the versions and
device first, a table last.
"""

from __future__ import annotations

import argparse
import json
import time

from rollout_throughput import _csv, course, header

from mjx_imagine.config import IMAGINED


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=_csv(str), default=["flat", "rectangles"])
    ap.add_argument("--populations", type=_csv(int), default=[64])
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    if not args.populations or min(args.populations) < 1:
        ap.exit(2, "startup: --populations must be integers >= 1\n")

    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    from mjx_imagine import terrain, world
    from mjx_imagine.imagination import imagine, kernel

    try:
        courses = [course(name, terrain) for name in args.terrains]
    except ValueError as e:
        ap.exit(2, f"startup: {e}\n")
    device = header(jax, mujoco)
    rows = []
    for t in courses:
        im = imagine.Imagination(t, IMAGINED, "mjx")
        state = world.capture(world.start(world.real_world(t), x=1.5, lift=world.drop_lift(t, 1.5)))
        for p in args.populations:
            rates = im.place(jnp.asarray(np.random.default_rng(0).uniform(-6, 6, (p, 4)), jnp.float32))
            # A fresh wrapper each row: jit's own cache would otherwise hand back an earlier trace.
            fn = jax.jit(kernel.imagine_population.__wrapped__, static_argnames=("steps_per_frame", "options",
                                                                           "record", "sharding"))
            t0 = time.perf_counter()
            traced = fn.trace(im.mx, im.start(state), rates, steps_per_frame=im.steps_per_frame,
                              options=im.options)
            t1 = time.perf_counter()
            lowered = traced.lower()
            t2 = time.perf_counter()
            compiled = lowered.compile()
            t3 = time.perf_counter()
            cost = compiled.cost_analysis()
            cost = cost[0] if isinstance(cost, list) else cost
            rows.append({"terrain": t.name, "p": p, "device": device, "trace_s": t1 - t0,
                         "lower_s": t2 - t1, "compile_s": t3 - t2,
                         "bytes_accessed": float(cost.get("bytes accessed", float("nan")))})
            print(json.dumps(rows[-1]), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    print(f"{'terrain':14s} {'p':>6s} {'trace s':>8s} {'lower s':>8s} {'compile s':>9s} {'XLA bytes':>10s}")
    for r in rows:
        print(f"{r['terrain']:14s} {r['p']:6d} {r['trace_s']:8.2f} {r['lower_s']:8.2f} {r['compile_s']:9.2f} "
              f"{r['bytes_accessed']:10.4g}")


if __name__ == "__main__":
    main()
