"""Where a step of the fused kernel spends its time: the clocks build of the kernel (the same
results, with a cycle counter read around each stage: the multiprocessor's on a GPU, the core's
time-stamp counter on Warp's CPU device).

    python benchmarks/fused_profile.py --terrains flat,rectangles --populations 32,4096 --lanes default,8

For each course, population and lanes (default: the backend's rule for p): the wall of one plain
launch (median of --repeats, from the host), then per step and robot the mean cycles of each stage
of kernel.CLOCKS and its share of the step, and the counts (pair visits, narrow phases, contacts,
Newton and line-search iterations). The stages' clock reads cost a little of their own; their sum
is below the step's, the rest being the code between them. Prints the versions first, a table
last.
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import course, csv, emit, header, random_rates, timed, write_json

import mjx_imagine as mi
from mjx_imagine.world import drop_lift

COUNTS = ("pair visits", "narrow phase calls", "contacts", "newton iterations", "line search iterations")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--terrains", type=csv(str), default=["flat", "rectangles"])
    ap.add_argument("--populations", type=csv(int), default=[32, 4096])
    ap.add_argument("--lanes", type=csv(str), default=["default"],
                    help="threads a robot, default (the backend's rule for p) or 1 to 32, e.g. default,8")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    powers = [str(2 ** k) for k in range(6)]
    if not all(n == "default" or n in powers for n in args.lanes):
        ap.exit(2, "fused_profile: --lanes takes default or a power of two from 1 to 32\n")
    if min(args.populations, default=0) < 1 or args.repeats < 1:
        ap.exit(2, "fused_profile: --populations and --repeats must be positive\n")
    lanes_list = [None if n == "default" else int(n) for n in args.lanes]
    try:
        courses = {name: course(name) for name in args.terrains}
    except ValueError as e:
        ap.exit(2, f"fused_profile: {e}\n")
    device = header()
    from mjx_imagine.imagination.fused import Fused
    from mjx_imagine.physics.fused import kernel as fkernel

    stages = fkernel.CLOCKS[:fkernel.CLOCKS.index("step")]
    rows = []
    for name, t in courses.items():
        im = mi.Imagination(t, backend="fused")
        state = mi.capture(mi.start(im.model, x=2.5, lift=drop_lift(t, 2.5)))
        for lanes in lanes_list:
            fused = Fused(im.model, lanes=lanes)
            for p in args.populations:
                rates = random_rates(p)
                _, wall, _ = timed(lambda: fused.imagine(state, rates, False, im.steps_per_frame), args.repeats)
                clocks = fused.profile(state, rates, im.steps_per_frame)[1].astype(np.float64)
                per_step = clocks / np.maximum(clocks[:, [fkernel.CLOCKS.index("steps")]], 1)
                mean = dict(zip(fkernel.CLOCKS, per_step.mean(axis=0)))
                step = mean["step"]
                emit(rows, {"terrain": name, "device": im.device, "population": p, "lanes": fused.lanes_for(p),
                            "wall_s": wall, "us_per_step": 1e6 * wall / im.nstep, "cycles_per_step": step,
                            "cycles": {s: mean[s] for s in stages},
                            "share": {s: mean[s] / step if step else float("nan") for s in stages},
                            "counts": {c: mean[c] for c in COUNTS}})
    print(f"\n{'stage (cycles a step)':24}" + "".join(f"{r['terrain'][:9]:>10}" for r in rows))
    print(f"{'p, lanes':24}" + "".join(f"{str(r['population']) + ',' + str(r['lanes']):>10}" for r in rows))
    print(f"{'us a step (wall)':24}" + "".join(f"{r['us_per_step']:10.1f}" for r in rows))
    print(f"{'step':24}" + "".join(f"{r['cycles_per_step']:10.0f}" for r in rows))
    for s in stages:
        print(f"{s:24}" + "".join(f"{r['cycles'][s]:10.0f}" for r in rows))
    for c in COUNTS:
        print(f"{c + ' a step':24}" + "".join(f"{r['counts'][c]:10.2f}" for r in rows))
    write_json(args.json, {"device": device, "rows": rows})


if __name__ == "__main__":
    main()
