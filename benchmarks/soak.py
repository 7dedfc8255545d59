"""A soak: the planner run for a long time, many short episodes over several terrains, to show it does
not crash, leak or slow down.

    python benchmarks/soak.py                                  # cpu: 5,000 planning cycles (~5 min)
    python benchmarks/soak.py --backend mjx                    # on a GPU

Episode i plans on terrain kind i mod K (a fresh course of that kind, seed i, --length long) with
search i mod S, p imagined robots and g generations a cycle, until --cycles planning cycles are done.
An exception in an episode is caught and counted as a crash (0 expected), and the soak goes on.
Reported: episodes, planning cycles, crashes, guard trips (the run records' guard_events: real moves
the physics guards stopped), resident memory (VmRSS) at the start, after the --warmup episodes and
at the end, whether it stayed flat (the end within --margin of the warm-up figure), and ISPS
(imagined robot-seconds per second of planning wall time). The last line is the result as a
markdown table row; --json writes it with the versions.

The cpu backend builds each episode's imagination afresh (C MuJoCo has no obstacle window): model
building and the rollout pool are soaked too. The mjx backend builds one windowed imagination with
slots for every course and retargets it, so it compiles once.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
import traceback

from _common import csv, header, write_json

import mjx_imagine as mi


def rss_mb() -> float:
    """This process's resident memory (VmRSS) in MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def device_mb(backend: str) -> float | None:
    """Bytes the accelerator's allocator holds, in MB (None on the cpu backend or a CPU)."""
    if backend == "cpu":
        return None
    import jax

    stats = jax.devices()[0].memory_stats() or {}
    return stats["bytes_in_use"] / 2**20 if "bytes_in_use" in stats else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--backend", default="cpu", choices=("cpu", "mjx", "warp"))
    ap.add_argument("--cycles", type=int, default=5000, help="planning cycles to run (default 5000)")
    ap.add_argument("-p", "--population", type=int, default=8)
    ap.add_argument("-g", "--generations", type=int, default=2)
    ap.add_argument("--terrains", type=csv(str), default=["flat", "rectangles", "spheres", "staircase",
                                                          "alternator"])
    ap.add_argument("--algos", type=csv(str), default=["random", "de", "pso"])
    ap.add_argument("--length", type=float, default=4.0, help="course length in m (default 4)")
    ap.add_argument("--max-seconds", type=float, default=20.0, help="time cap of an episode (default 20)")
    ap.add_argument("--warmup", type=int, default=5, help="episodes before the memory baseline (default 5)")
    ap.add_argument("--margin", type=float, default=0.10,
                    help="the end's RSS may exceed the warm-up's by this fraction (default 0.10)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if min(args.cycles, args.population, args.generations) < 1 or args.warmup < 0:
        print("error: --cycles, -p and -g must be >= 1, --warmup >= 0", file=sys.stderr)
        return 2
    device = header(backend=args.backend)
    command = "python benchmarks/soak.py " + " ".join(sys.argv[1:] if argv is None else argv)

    def course(i: int):
        kind = args.terrains[i % len(args.terrains)]
        return mi.generate_terrain(kind, i, length=args.length) if kind != "staircase" \
            else mi.generate_terrain(kind, i)  # the staircase sets its own length

    shared, rebuilds = None, 0
    if args.backend == "mjx":  # one windowed imagination for every course: one compilation
        from mjx_imagine.imagination import window

        plan = [course(i) for i in range(len(args.terrains) * 10)]
        slots = tuple(max(window.slots_for(t)[k] for t in plan) + 2 for k in (0, 1))
        shared = mi.Imagination(plan[0], mi.IMAGINED, "mjx", slots=slots)

    start, device_start = rss_mb(), device_mb(args.backend)
    warm = device_warm = None
    episodes = cycles = crashes = guard_trips = 0
    planning_wall = 0.0
    errors = []
    t0 = time.perf_counter()
    while cycles < args.cycles:
        i = episodes
        t = course(i)
        config = mi.PlanConfig(algo=args.algos[i % len(args.algos)], generations=args.generations,
                               population=args.population, seed=i, backend=args.backend,
                               max_seconds=args.max_seconds)
        im = None
        try:
            if shared is not None:
                need = window.slots_for(t)
                if need[0] > len(shared.window.box_ids) or need[1] > len(shared.window.sphere_ids):
                    slots = tuple(max(a, b) + 2 for a, b in zip(slots, need))  # a course that needs more
                    shared, rebuilds = mi.Imagination(t, mi.IMAGINED, "mjx", slots=slots), rebuilds + 1
                shared.retarget(t)
                im = shared
            else:
                im = mi.Imagination(t, config.imagined_physics, args.backend)
            record = mi.run_episode(t, config, imagination=im)
            planned = sum(m["kind"] == "plan" for m in record["moves"])
            cycles += planned
            guard_trips += record["guard_events"]
            planning_wall += record["planning_wall_seconds"]
        except Exception:  # noqa: BLE001 - a crash is what the soak counts
            crashes += 1
            errors.append(traceback.format_exc().strip().splitlines()[-1])
            print(f"episode {i}: crashed: {errors[-1]}", file=sys.stderr, flush=True)
        finally:
            if im is not None and im is not shared:
                im.close()
        episodes += 1
        if episodes == args.warmup:
            warm, device_warm = rss_mb(), device_mb(args.backend)
        if episodes % 10 == 0:
            print(f"episode {episodes}: {cycles} cycles, {crashes} crashes, {guard_trips} guard trips, "
                  f"RSS {rss_mb():.0f} MB, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    end, device_end = rss_mb(), device_mb(args.backend)
    base = warm if warm is not None else start
    growth = (end - base) / base
    isps = cycles * args.generations * args.population / planning_wall if planning_wall else float("nan")
    row = {"date": datetime.date.today().isoformat(), "device": device, "backend": args.backend,
           "population": args.population, "generations": args.generations, "episodes": episodes,
           "cycles": cycles, "crashes": crashes, "guard_trips": guard_trips,
           "rss_start_mb": round(start, 1), "rss_warm_mb": round(base, 1), "rss_end_mb": round(end, 1),
           "rss_growth": round(growth, 4), "margin": args.margin, "flat": growth <= args.margin,
           "device_mb": [device_start, device_warm, device_end], "rebuilds": rebuilds,
           "isps": round(isps, 1), "wall_seconds": round(wall, 1), "errors": errors[:10],
           "command": command}
    write_json(args.json, {"rows": [row]})
    print("| date | device | backend | g x p | episodes | planning cycles | crashes | guard trips | "
          "RSS start / after warm-up / end (MB) | flat within | ISPS | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print(f"| {row['date']} | {device} | {args.backend} | {args.generations} x {args.population} | "
          f"{episodes} | {cycles} | {crashes} | {guard_trips} | {start:.0f} / {base:.0f} / {end:.0f} "
          f"({growth:+.1%}) | {args.margin:.0%}: {'yes' if row['flat'] else 'NO'} | {isps:,.0f} | "
          f"{wall:.0f} |")
    if device_end is not None:
        print(f"device memory in use (MB): {device_start:.0f} at the start, "
              f"{device_warm if device_warm is None else round(device_warm)} after warm-up, "
              f"{device_end:.0f} at the end; {rebuilds} rebuild(s) of the imagination for more slots")
    return 1 if crashes or not row["flat"] else 0


if __name__ == "__main__":
    sys.exit(main())
