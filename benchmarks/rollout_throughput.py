"""Throughput of the batched imagination, per backend, population size and terrain.

    python benchmarks/rollout_throughput.py --backends cpu,mjx --populations 32,1024 --json out.json

For each row: compile seconds (first call minus a steady call), wall seconds per one-second
imagination (median of --repeats), physics steps per second and imagined robot-seconds per wall
second (ISPS). With --raw, the cpu rows are paired with raw `mujoco.rollout` on the same model and
threads, so the backend's overhead is visible. With --cycle G, a whole planning cycle of G
generations (one jitted call on the mjx, warp and fused backends) is timed too. Prints the versions and
device first, a table last.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from _common import (
    SETTING_HELP,
    compile_seconds,
    course,
    csv,
    emit,
    header,
    imagination_physics,
    isps,
    random_rates,
    throughput,
    timed,
    write_json,
)

import mjx_imagine as mi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", type=csv(str), default=["cpu", "mjx"])
    ap.add_argument("--populations", type=csv(int), default=[32, 128, 1024])
    ap.add_argument("--terrains", type=csv(str), default=["flat", "rectangles"],
                    help="shipped names, files, or KIND@N: a generated course of N obstacles whose "
                         "length grows with N (0.5 m per obstacle, at least 8 m)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--windows", type=csv(str), default=["auto"],
                    help="mjx obstacle window: auto (windowed), off (full course), or both: auto,off")
    ap.add_argument("--devices", type=int, default=None, help="mjx: devices to shard over (default all)")
    ap.add_argument("--slots", type=csv(str), default=["auto"],
                    help="mjx window: obstacle slots per shape, auto (the terrain's) or BOXES/SPHERES, "
                         "e.g. auto,24/16 (the paper grid's stacked axis holds every terrain's slots)")
    ap.add_argument("--threads", type=int, default=None, help="cpu backend threads (default: all)")
    ap.add_argument("--raw", action="store_true", help="pair cpu rows with raw mujoco.rollout")
    ap.add_argument("--cycle", type=int, default=0,
                    help="also time a planning cycle of G generations (mjx, warp and fused backends)")
    ap.add_argument("--physics", type=csv(str), default=["default"],
                    help=f"imagination settings to compare: {SETTING_HELP}, e.g. default,0.005/4/4/16/24/capsule")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)

    try:
        physics_of = {setting: imagination_physics(setting) for setting in args.physics}
    except ValueError as e:
        ap.exit(2, f"rollout_throughput: {e}\n")
    device = header()
    rows = []
    for tname, setting in [(t, s) for t in args.terrains for s in args.physics]:
        t = course(tname)
        physics = physics_of[setting]
        for backend, win, slots in [(b, w, k) for b in args.backends
                                    for w in (args.windows if b == "mjx" else ["off"])
                                    for k in (args.slots if b == "mjx" and w == "auto" else ["auto"])]:
            im = mi.Imagination(t, physics, backend, nthread=args.threads,
                                devices=args.devices if backend == "mjx" else None,
                                window="auto" if win == "auto" else None,
                                slots=None if slots == "auto" else tuple(map(int, slots.split("/"))))
            state = mi.capture(mi.start(im.model))
            run = physics.on_mjx if backend == "mjx" else physics  # the solver effort it runs at
            for p in args.populations:
                rates = random_rates(p)
                first, wall, _ = timed(lambda: im.imagine(state, rates), args.repeats)
                row = {
                    "terrain": tname, "backend": backend, "device": device if backend == "mjx" else im.device,
                    "population": p, "ngeom": int(im.model.ngeom), "timestep": im.model.opt.timestep,
                    "obstacles": len(t.obstacles), "window": im.window is not None,
                    "slots": (len(im.window.box_ids), len(im.window.sphere_ids)) if im.window else None,
                    "devices": im.devices, "physics": setting,
                    "solver": f"{run.iterations}/{run.ls_iterations}",
                    "caps": f"{physics.max_geom_pairs}/{physics.max_contact_points}"
                            + "".join(f" {pair}={cap}" for pair, cap in physics.pair_caps),
                    "chassis": physics.chassis, "planar": list(physics.planar),
                    **throughput(p, im.nstep, wall, first),
                }
                if backend == "cpu" and args.raw:
                    row["raw_isps"] = raw_rollout_isps(im, state, rates, args.repeats)
                    row["vs_raw"] = row["isps"] / row["raw_isps"]
                if backend in ("mjx", "warp", "fused") and args.cycle:
                    row |= time_cycle(im, state, p, args.cycle)
                emit(rows, row)
            im.close()
    print_table(rows)
    write_json(args.json, {"device": device, "rows": rows})


def raw_rollout_isps(im, state, rates, repeats):
    """ISPS of bare mujoco.rollout with the same model, threads, state and controls."""
    import mujoco
    from mujoco import rollout

    from mjx_imagine.imagination import cpu  # the cpu backend's state vector, as it hands it to rollout

    init = cpu.full_state(im.model, mujoco.MjData(im.model), state)[None]
    control = np.ascontiguousarray(rates[:, None, :])
    datas = [mujoco.MjData(im.model) for _ in range(im.nthread)]
    with rollout.Rollout(nthread=im.nthread) as pool:
        _, wall, _ = timed(lambda: pool.rollout(im.model, datas, init, control, nstep=im.nstep), repeats)
    return isps(len(rates), wall)


def time_cycle(im, state, p, generations):
    import jax

    keys = iter([jax.random.key(0), jax.random.key(1)])  # the first call compiles, the second is timed
    first, wall, _ = timed(lambda: mi.plan_cycle(im, state, next(keys), "de", generations, p), 1)
    return {"cycle_generations": generations, "cycle_wall_s": wall,
            "cycle_compile_s": compile_seconds(first, wall), "cycle_isps": isps(p * generations, wall)}


def print_table(rows):
    print()
    w = max([7] + [len(r["caps"]) for r in rows])
    print(f"{'terrain':14s} {'backend':7s} {'solver':6s} {'caps':{w}s} {'win':3s} {'dev':>3s} {'p':>6s} {'ngeom':>5s} {'compile s':>9s} {'wall s':>8s} "
          f"{'steps/s':>10s} {'ISPS':>10s} {'vs raw':>7s} {'cycle s':>8s}")
    for r in rows:
        print(f"{r['terrain']:14s} {r['backend']:7s} {r['solver']:6s} {r['caps']:{w}s} {'yes' if r['window'] else 'no':3s} {r['devices']:3d} "
              f"{r['population']:6d} {r['ngeom']:5d} "
              f"{r['compile_s']:9.2f} {r['wall_s']:8.4f} {r['steps_per_s']:10.3g} {r['isps']:10.4g} "
              f"{r.get('vs_raw', float('nan')):7.2f} {r.get('cycle_wall_s', float('nan')):8.3f}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
