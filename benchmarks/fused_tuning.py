"""The fused kernel's launch shape, code options and solver effort: wall seconds of a one-second
imagination for threads per block, kernel variant and (iterations, line-search iterations), at each
population, on one course; with --check N, each variant's ranking of N candidates against the cpu
backend's (Spearman, the largest |dx| difference, the regret of its pick).

    python benchmarks/fused_tuning.py --populations 32,4096 --blocks 32,256 --variants default,plain,regs=128

A variant joins kernel.build's options with '+': default (the backend's: fast_math on a GPU, and
its threads a robot by population), plain (no fast_math), fast_math, regs=N (a register cap),
lanes=N (N threads a robot at every population), shared or global (the constraint rows in a
block's shared memory, for blocks whose rows fit it, or in global memory as by default), tol=X
(the Newton solver's tolerance; the backend floors the model's 1e-8 to imagination/fused.py's
FLOAT32_TOLERANCE). Prints the versions and device first, one JSON row per setting as it goes, a
table last.
"""

from __future__ import annotations

import argparse

import numpy as np
from _common import course, csv, emit, header, random_rates, timed, versus, write_json

import mjx_imagine as mi
from mjx_imagine.world import drop_lift


def variant_options(text: str) -> dict:
    options = {}
    for part in filter(None, text.split("+")):
        if part == "default":
            continue
        if part == "plain":
            options["fast_math"] = False
        elif part == "fast_math":
            options["fast_math"] = True
        elif part in ("shared", "global"):
            options["shared"] = part == "shared"
        elif part.startswith("regs=") and part[5:].isdigit() and int(part[5:]) >= 16:
            options["max_registers"] = int(part[5:])
        elif part.startswith("lanes=") and part[6:] in ("1", "2", "4", "8", "16", "32"):
            options["lanes"] = int(part[6:])
        elif part.startswith("tol="):
            options["tolerance"] = float(part[4:])  # ValueError for a bad number
        else:
            raise ValueError(f"unknown variant part {part!r} (default, plain, fast_math, shared, global, "
                             "regs=N with N >= 16, lanes=N with N a power of two up to 32, tol=X)")
    return options


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrain", default="rectangles")
    ap.add_argument("--populations", type=csv(int), default=[32, 4096, 16384])
    ap.add_argument("--blocks", type=csv(int), default=[32, 64, 256])
    ap.add_argument("--variants", type=csv(str), default=["default"])
    ap.add_argument("--efforts", type=csv(str), default=["4/4", "3/1"])
    ap.add_argument("--check", type=int, default=0, help="rank this many candidates against the cpu backend")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    try:
        efforts = [tuple(int(v) for v in e.split("/")) for e in args.efforts]
        if not all(len(e) == 2 and min(e) >= 1 for e in efforts):
            raise ValueError("an effort is ITERATIONS/LS_ITERATIONS, e.g. 4/4")
        variants = {v: variant_options(v) for v in args.variants}
    except ValueError as e:
        ap.exit(2, f"fused_tuning: {e}\n")
    device = header()
    t = course(args.terrain)
    im = mi.Imagination(t, backend="fused")
    state = mi.capture(mi.start(im.model, x=2.5, lift=drop_lift(t, 2.5)))
    ref = None
    if args.check:
        cpu = mi.Imagination(t, backend="cpu")
        check_rates = random_rates(args.check, seed=1)
        ref = cpu.imagine(state, check_rates)
        cpu.close()
    rows = []
    from mjx_imagine.imagination.fused import Fused
    from mjx_imagine.imagination.imagine import Imagined
    from mjx_imagine.physics.fused import kernel as fkernel

    for name, options in variants.items():
        options = dict(options)
        tolerance = options.pop("tolerance", None)
        fused = Fused(im.model, **options)
        if tolerance is not None:  # the solver's tolerance is run-time data: no compile
            import warp as wp

            opt = fkernel.options(fused.planar)
            opt[fkernel.TOLERANCE] = tolerance
            fused.opt = wp.array(opt, device=fused.device)
        for it, ls in efforts:
            quality = {}
            if ref is not None:
                qpos, flagged, _ = fused.imagine(state, check_rates, False, im.steps_per_frame, it, ls)
                dx = qpos[:, 0] - state.qpos[0]
                quality = versus(ref.dx, Imagined(np.where(flagged, -1e6, dx), dx, qpos[:, :3], flagged))
            for p in args.populations:
                rates = random_rates(p)
                for block in args.blocks:
                    fused.block_dim = block
                    first, wall, _ = timed(lambda: fused.imagine(state, rates, False, im.steps_per_frame, it, ls),
                                           args.repeats)
                    emit(rows, {"terrain": args.terrain, "device": im.device, "variant": name, "population": p,
                                "block": block, "lanes": fused.lanes_for(p), "effort": f"{it}/{ls}", "wall_s": wall, "isps": p / wall,
                                "us_per_step": 1e6 * wall / im.nstep, "first_s": first, **quality})
    print(f"\n{'variant':24} {'p':>6} {'block':>5} {'lanes':>5} {'effort':>6} {'wall ms':>8} {'ISPS':>10} {'us/step':>8} "
          f"{'spearman':>9} {'max|ddx|':>9}")
    for r in rows:
        print(f"{r['variant']:24} {r['population']:6d} {r['block']:5d} {r['lanes']:5d} {r['effort']:>6} {1e3 * r['wall_s']:8.2f} "
              f"{r['isps']:10.0f} {r['us_per_step']:8.1f} {r.get('spearman', float('nan')):9.6f} "
              f"{r.get('max_abs_dx_err', float('nan')):9.4f}")
    write_json(args.json, {"device": device, "rows": rows})


if __name__ == "__main__":
    main()
