"""Throughput of the batched imagination, per backend, population size and terrain.

    python benchmarks/rollout_throughput.py --backends cpu,mjx --populations 32,1024 --json out.json

For each row: compile seconds (first call minus a steady call), wall seconds per one-second
imagination (median of --repeats), physics steps per second and imagined robot-seconds per wall
second (ISPS). With --raw, the cpu rows are paired with raw `mujoco.rollout` on the same model and
threads, so the backend's overhead is visible. With --cycle G, a whole planning cycle of G
generations (one jitted call on the mjx and warp backends) is timed too. Prints the versions and
device first, a table last.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time

import numpy as np

from mjx_imagine.config import IMAGINED, PLANAR_PAIRS, Physics, parse_pair_caps


def _csv(kind):
    return lambda text: [kind(v) for v in text.split(",") if v]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backends", type=_csv(str), default=["cpu", "mjx"])
    ap.add_argument("--populations", type=_csv(int), default=[32, 128, 1024])
    ap.add_argument("--terrains", type=_csv(str), default=["flat", "rectangles"],
                    help="shipped names, files, or KIND@N: a generated course of N obstacles whose "
                         "length grows with N (0.5 m per obstacle, at least 8 m)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--windows", type=_csv(str), default=["auto"],
                    help="mjx obstacle window: auto (windowed), off (full course), or both: auto,off")
    ap.add_argument("--devices", type=int, default=None, help="mjx: devices to shard over (default all)")
    ap.add_argument("--slots", type=_csv(str), default=["auto"],
                    help="mjx window: obstacle slots per shape, auto (the terrain's) or BOXES/SPHERES, "
                         "e.g. auto,24/16 (the paper grid's stacked axis holds every terrain's slots)")
    ap.add_argument("--threads", type=int, default=None, help="cpu backend threads (default: all)")
    ap.add_argument("--raw", action="store_true", help="pair cpu rows with raw mujoco.rollout")
    ap.add_argument("--cycle", type=int, default=0,
                    help="also time a planning cycle of G generations (mjx and warp backends)")
    ap.add_argument("--physics", type=_csv(str), default=["default"],
                    help="imagination settings to compare: default (IMAGINED) or "
                         "TIMESTEP/ITERATIONS/LS_ITERATIONS/MAX_GEOM_PAIRS/MAX_CONTACT_POINTS[/CHASSIS]"
                         "[/unrolled:KINDS][/PAIR_CAPS] (-1 = no cap; CHASSIS box, capsule or planar (the "
                         "box with planar.box_box), allplanar (all of planar.py's functions); KINDS "
                         "cholesky, dot or cholesky+dot (linalg.py); PAIR_CAPS e.g. "
                         "box-box=4+capsule-box=8), e.g. default,0.005/4/4/16/24/capsule")
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)

    import jax
    import mujoco

    from mjx_imagine import terrain, world
    from mjx_imagine.imagination import imagine

    try:
        physics_of = {setting: imagination_physics(setting) for setting in args.physics}
    except ValueError as e:
        ap.exit(2, f"rollout_throughput: {e}\n")
    device = header(jax, mujoco)
    rows = []
    for tname, setting in [(t, s) for t in args.terrains for s in args.physics]:
        t = course(tname, terrain)
        physics = physics_of[setting]
        for backend, win, slots in [(b, w, k) for b in args.backends
                                    for w in (args.windows if b == "mjx" else ["off"])
                                    for k in (args.slots if b == "mjx" and w == "auto" else ["auto"])]:
            im = imagine.Imagination(t, physics, backend, nthread=args.threads,
                                     devices=args.devices if backend == "mjx" else None,
                                     window="auto" if win == "auto" else None,
                                     slots=None if slots == "auto" else tuple(map(int, slots.split("/"))))
            state = world.capture(world.start(im.model))
            run = physics.on_mjx if backend == "mjx" else physics  # the solver effort it runs at
            for p in args.populations:
                rates = np.random.default_rng(0).uniform(-6, 6, (p, 4))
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
                    "compile_s": max(0.0, first - wall), "wall_s": wall,
                    "steps_per_s": p * im.nstep / wall, "isps": p / wall,
                }
                if backend == "cpu" and args.raw:
                    row["raw_isps"] = raw_rollout_isps(im, state, rates, args.repeats)
                    row["vs_raw"] = row["isps"] / row["raw_isps"]
                if backend in ("mjx", "warp") and args.cycle:
                    row |= time_cycle(im, state, p, args.cycle)
                rows.append(row)
                print(json.dumps(row), flush=True)
            im.close()
    print_table(rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": device, "rows": rows}, f, indent=1)


def timed(fn, repeats: int, slow: float = float("inf")):
    """(first call s, median steady call s, result of the last call); one steady call only where
    the first took over `slow` seconds."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    walls = []
    for _ in range(repeats if first < slow else 1):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return first, statistics.median(walls), out


def versus(ref_dx, res) -> dict:
    """How an imagination's result `res` agrees with a reference's one-second dx for the same
    candidates (robots the imagination flagged, or the reference did not finish, are left out):
    Spearman, the largest and mean |dx| difference, the robots left out, and the regret of its pick
    (the reference's best dx less the reference's dx of the imagination's best)."""
    from scipy import stats

    ok = np.isfinite(ref_dx) & ~res.flagged
    err = np.abs(res.dx[ok] - ref_dx[ok])
    return {"spearman": float(stats.spearmanr(res.dx[ok], ref_dx[ok]).statistic),
            "max_abs_dx_err": float(err.max()), "mean_abs_dx_err": float(err.mean()),
            "flagged": int(np.sum(~ok)),
            "best_regret": float(np.nanmax(ref_dx) - ref_dx[np.argmax(res.fitness)])}


def header(jax, mujoco) -> str:
    """Prints the versions, device and cores; returns the device as "platform:kind"."""
    device = f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}"
    print(f"python {platform.python_version()}  jax {jax.__version__}  mujoco {mujoco.__version__}  "
          f"device {device}  cpus {os.cpu_count()}", flush=True)
    return device


def planar_pairs(token: str) -> tuple[str, ...]:
    """Physics.planar for a setting's token: "planar" the box-box pair (the tenth session's
    default), "allplanar" every pair of PLANAR_PAIRS, any other token none."""
    return {"planar": ("box-box",), "allplanar": PLANAR_PAIRS}.get(token, ())


def imagination_physics(setting: str):
    if setting == "default":
        return IMAGINED
    if setting.count("/") < 4:
        raise ValueError(f"a setting is default or TIMESTEP/ITERATIONS/LS_ITERATIONS/MAX_GEOM_PAIRS/"
                         f"MAX_CONTACT_POINTS[/...], got {setting!r}")
    dt, it, ls, pairs, points, *rest = setting.split("/")
    caps = [c for r in rest if "=" in r for c in parse_pair_caps(r)]
    # a chassis collider, a planar_pairs token, "unrolled:KIND[+KIND]" (Physics.unrolled)
    flags = [r for r in rest if "=" not in r]
    prefix = "unrolled:"  # a setting's token for Physics.unrolled: unrolled:cholesky
    unrolled = [k for r in flags if r.startswith(prefix) for k in r.removeprefix(prefix).split("+")]
    chassis = [r for r in flags if not planar_pairs(r) and not r.startswith(prefix)]
    planar = next(filter(None, (planar_pairs(r) for r in flags)), ())
    return Physics(timestep=float(dt), iterations=int(it), ls_iterations=int(ls),
                         max_geom_pairs=int(pairs), max_contact_points=int(points),
                         chassis=chassis[0] if chassis else "box", pair_caps=tuple(caps), planar=planar,
                         unrolled=tuple(unrolled))


def course(name, terrain):
    if "@" not in name:
        return terrain.resolve(name)
    kind, n = name.split("@")
    n = int(n)
    return terrain.generate(kind, 0, length=max(8.0, 0.5 * n), count=n)


def raw_rollout_isps(im, state, rates, repeats):
    """ISPS of bare mujoco.rollout with the same model, threads, state and controls."""
    import mujoco
    from mujoco import rollout

    from mjx_imagine.imagination import cpu

    init = cpu.full_state(im.model, mujoco.MjData(im.model), state)[None]
    control = np.ascontiguousarray(rates[:, None, :])
    datas = [mujoco.MjData(im.model) for _ in range(im.nthread)]
    with rollout.Rollout(nthread=im.nthread) as pool:
        pool.rollout(im.model, datas, init, control, nstep=im.nstep)
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            pool.rollout(im.model, datas, init, control, nstep=im.nstep)
            walls.append(time.perf_counter() - t0)
    return len(rates) / statistics.median(walls)


def time_cycle(im, state, p, generations):
    import jax

    from mjx_imagine.planning.cycle import plan_cycle

    key = jax.random.key(0)
    t0 = time.perf_counter()
    plan_cycle(im, state, key, "de", generations, p)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    plan_cycle(im, state, jax.random.key(1), "de", generations, p)
    wall = time.perf_counter() - t0
    return {"cycle_generations": generations, "cycle_wall_s": wall,
            "cycle_compile_s": max(0.0, first - wall), "cycle_isps": p * generations / wall}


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
