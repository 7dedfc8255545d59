"""MJX's contact functions against planar.py's: which imagines the robot among boxes as C MuJoCo does.

    python benchmarks/box_box.py --terrains rectangles,staircase,alternator --starts 3,5 --candidates 200

For each course and start (the robot set down at chassis x and settled, in the real world), the same
random candidates are imagined by the mjx backend once per variant of IMAGINED (nothing else
differs): "mjx" (MJX's functions), "planar" (planar.box_box for the chassis against boxes, the
default from 2026-12-16 to 2026-12-17) and "allplanar" (all of planar.py's: the limbs against boxes
and the chassis against the floor too, the default); and once by the cpu backend
(float64 C MuJoCo, the same timestep and contacts but for MJX's caps and solver effort). Per variant:
Spearman of the one-second dx against the cpu backend's, the largest and mean |dx| difference, the
robots flagged, and the regret of its pick (the cpu backend's best dx less that of the variant's
best). Their cost is step_profile.py's collision stage, e.g.
--physics default,0.005/3/1/16/8/allplanar/box-box=4+capsule-box=8.
"""

from __future__ import annotations

import argparse
import dataclasses

from _common import csv, emit, header, planar_pairs, random_rates, versus, write_json

import mjx_imagine as mi

VARIANTS = ("mjx", "planar", "allplanar")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=csv(str), default=["rectangles", "staircase", "alternator"])
    ap.add_argument("--starts", type=csv(float), default=[3.0, 5.0], help="chassis x (m) of each start")
    ap.add_argument("--candidates", type=int, default=200)
    ap.add_argument("--variants", type=csv(str), default=list(VARIANTS), help=", ".join(VARIANTS))
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)

    from mjx_imagine import world

    try:
        courses = {name: mi.resolve_terrain(name) for name in args.terrains}
    except mi.TerrainError as e:
        ap.exit(2, f"box_box: {e}\n")
    if args.candidates < 3:
        ap.exit(2, "box_box: --candidates must be 3 or more\n")
    if not args.variants or set(args.variants) - set(VARIANTS):
        ap.exit(2, f"box_box: --variants must be some of {', '.join(VARIANTS)}\n")
    device = header()
    pairs = {v: planar_pairs(v) for v in VARIANTS}
    rates = random_rates(args.candidates, seed=1)
    rows = []
    for name, t in courses.items():
        cpu = mi.Imagination(t, backend="cpu")
        ims = {v: mi.Imagination(t, dataclasses.replace(mi.IMAGINED, planar=pairs[v]), backend="mjx")
               for v in args.variants}
        for x in args.starts:
            state = mi.capture(mi.start(cpu.model, x - cpu.offset[0], world.drop_lift(t, x)))
            ref = cpu.imagine(state, rates).dx
            for variant, im in ims.items():
                emit(rows, {"terrain": name, "start_x": x, "variant": variant, "planar": list(pairs[variant]),
                            "candidates": args.candidates,
                            "device": device} | versus(ref, im.imagine(state, rates)))
        cpu.close()
    print(f"\n{'course':11} {'x':>4} {'variant':9} {'Spearman':>8} {'max err m':>9} {'mean err m':>10} "
          f"{'flagged':>7} {'regret m':>8}")
    for r in rows:
        print(f"{r['terrain']:11} {r['start_x']:>4g} {r['variant']:9} {r['spearman']:>8.4f} "
              f"{r['max_abs_dx_err']:>9.5f} {r['mean_abs_dx_err']:>10.6f} {r['flagged']:>7} {r['best_regret']:>8.4f}")
    write_json(args.json, {"device": device, "rows": rows})


if __name__ == "__main__":
    main()
