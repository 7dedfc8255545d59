"""Imagination settings timed in turn, round after round, for a machine too noisy to time them apart.

    python benchmarks/interleaved.py --backend mjx --terrain rectangles --population 256 --rounds 15 \
        --physics default,0.005/4/4/16/8/allplanar/box-box=4+capsule-box=8

Every setting gets its own compiled imagination first; then each round calls each of them once on
the same candidates from the same state (the robot set down at chassis --x among the obstacles and
settled). A shared machine's drift then lands on every setting of a round alike, and the per-round
ratio of the first setting's wall time to another's is that one's speed relative to the first
(above 1: faster), whatever the drift. Reports each setting's median wall seconds, ISPS and physics
steps per second, the median (and range) of its per-round ratio, and its compile seconds (the
first call less the median one); and how its candidates' fitness agrees with the first setting's
(Spearman rank correlation, largest difference), for settings that should compute the same.
Prints the versions and device first, a table last.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import (
    compile_seconds,
    course,
    csv,
    header,
    imagination_physics,
    isps,
    random_rates,
    steps_per_s,
    write_json,
)

import mjx_imagine as mi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--physics", type=csv(str), required=True,
                    help="settings as rollout_throughput.py takes them; the first is the baseline")
    ap.add_argument("--backend", default="mjx", choices=("mjx", "cpu", "warp"))
    ap.add_argument("--terrain", default="rectangles")
    ap.add_argument("--population", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--x", type=float, default=1.5, help="chassis x (m) of the start state")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    if len(args.physics) < 2 or args.rounds < 1 or args.population < 1:
        ap.exit(2, "interleaved: give two or more --physics settings, --rounds >= 1 and --population >= 1\n")

    from scipy import stats

    from mjx_imagine import world

    try:
        physics = [imagination_physics(s) for s in args.physics]
        t = course(args.terrain)
    except ValueError as e:
        ap.exit(2, f"interleaved: {e}\n")
    device = header()
    real = mi.real_world(t)
    state = mi.capture(mi.start(real, x=args.x, lift=world.drop_lift(t, args.x)))
    rates = random_rates(args.population)
    ims, first, fitness = [], [], []
    for p in physics:
        im = mi.Imagination(t, p, args.backend)
        t0 = time.perf_counter()
        fitness.append(np.asarray(im.imagine(state, rates).fitness, np.float64))
        first.append(time.perf_counter() - t0)
        ims.append(im)
    walls = np.zeros((args.rounds, len(ims)))
    for r in range(args.rounds):
        for i, im in enumerate(ims):
            t0 = time.perf_counter()
            im.imagine(state, rates)
            walls[r, i] = time.perf_counter() - t0
        print(f"round {r + 1}/{args.rounds}: " + "  ".join(f"{w:.3f}" for w in walls[r]), flush=True)
    ratio = walls[:, :1] / walls
    rows = []
    for i, (setting, im) in enumerate(zip(args.physics, ims)):
        wall = float(np.median(walls[:, i]))
        run = im.physics.on_mjx if args.backend == "mjx" else im.physics  # the solver effort it runs at
        rows.append({"setting": setting, "solver": f"{run.iterations}/{run.ls_iterations}",
                     "compile_s": compile_seconds(first[i], wall), "first_call_s": first[i], "wall_s": wall,
                     "isps": isps(args.population, wall),
                     "steps_per_s": steps_per_s(args.population, im.nstep, wall),
                     "ratio_median": float(np.median(ratio[:, i])), "ratio_min": float(ratio[:, i].min()),
                     "ratio_max": float(ratio[:, i].max()),
                     "spearman_vs_first": float(stats.spearmanr(fitness[0], fitness[i])[0]),
                     "max_dfitness_vs_first": float(np.abs(fitness[i] - fitness[0]).max())})
        im.close()
    print(f"\n{args.terrain}  {args.backend}  p={args.population}  {args.rounds} rounds  {device}")
    print(f"  {'setting':52s} {'solver':6s} {'compile s':>9s} {'wall s':>7s} {'ISPS':>8s} {'steps/s':>9s} "
          f"{'speed vs first (min-max)':>24s} {'Spearman':>8s} {'max dfit m':>10s}")
    for r in rows:
        print(f"  {r['setting'][:52]:52s} {r['solver']:6s} {r['compile_s']:9.1f} {r['wall_s']:7.3f} "
              f"{r['isps']:8.1f} {r['steps_per_s']:9.3g} {r['ratio_median']:11.3f} "
              f"({r['ratio_min']:.2f}-{r['ratio_max']:.2f})  {r['spearman_vs_first']:8.5f} "
              f"{r['max_dfitness_vs_first']:10.2g}")
    write_json(args.json, {"device": device, "terrain": args.terrain, "backend": args.backend,
                           "population": args.population, "rounds": args.rounds, "walls": walls.tolist(),
                           "rows": rows})


if __name__ == "__main__":
    main()
