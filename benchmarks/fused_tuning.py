"""The fused kernel's launch shape and solver effort: wall seconds of a one-second imagination for
threads per block and (iterations, line-search iterations), at each population, on one course.

    python benchmarks/fused_tuning.py --populations 32,4096,16384 --blocks 32,64,256 --efforts 4/4,3/1

Prints the versions and device first, one JSON row per setting as it goes, a table last.
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import course, csv, emit, header, random_rates, timed, write_json

import mjx_imagine as mi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrain", default="rectangles")
    ap.add_argument("--populations", type=csv(int), default=[32, 4096, 16384])
    ap.add_argument("--blocks", type=csv(int), default=[32, 64, 256])
    ap.add_argument("--efforts", type=csv(str), default=["4/4", "3/1"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    try:
        efforts = [tuple(int(v) for v in e.split("/")) for e in args.efforts]
        assert all(len(e) == 2 and min(e) >= 1 for e in efforts)
    except (ValueError, AssertionError):
        ap.exit(2, "fused_tuning: an effort is ITERATIONS/LS_ITERATIONS, e.g. 4/4\n")
    device = header()
    im = mi.Imagination(course(args.terrain), backend="fused")
    state = mi.capture(mi.start(im.model))
    rows = []
    for p in args.populations:
        rates = random_rates(p)
        for block in args.blocks:
            im.fused.block_dim = block
            for it, ls in efforts:
                first, wall, _ = timed(lambda: im.fused.imagine(state, rates, False, im.steps_per_frame, it, ls),
                                       args.repeats)
                emit(rows, {"terrain": args.terrain, "device": im.device, "population": p, "block": block,
                            "effort": f"{it}/{ls}", "wall_s": wall, "isps": p / wall,
                            "us_per_step": 1e6 * wall / im.nstep})
    print(f"\n{'p':>6} {'block':>5} {'effort':>6} {'wall ms':>8} {'ISPS':>10} {'us/step':>8}")
    for r in rows:
        print(f"{r['population']:6d} {r['block']:5d} {r['effort']:>6} {1e3 * r['wall_s']:8.2f} {r['isps']:10.0f} "
              f"{r['us_per_step']:8.1f}")
    write_json(args.json, {"device": device, "rows": rows})


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
