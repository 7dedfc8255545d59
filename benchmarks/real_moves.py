"""What a real move costs the host: one second of the real world, stepped and guarded.

    python benchmarks/real_moves.py                       # rectangles, 40 moves, threads 1,2,4,...
    python benchmarks/real_moves.py --terrains flat,rectangles --moves 80 --threads 1,16

Each move starts from the same settled state with fresh random rates, so every variant runs the same
moves. Two ways of running one move (planner.py), compared within one run:
- stepwise: mj_step from Python, guards.check after every physics step;
- rollout: one mujoco.rollout call with the guards' sensors, judged afterwards (guards.first_trip).
Then the stacked runner's way of running many (episodes.py): the rollout moves of that many episodes
at once on a thread pool of each --threads size (rollout releases the GIL). Reported: milliseconds per
move (median over the moves) and moves per wall second; the rows go to --json.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import statistics
import sys
import time

from _common import csv, emit, header, random_rates, write_json

import mjx_imagine as mi


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=csv(str), default=["rectangles"])
    ap.add_argument("--moves", type=int, default=40)
    ap.add_argument("--threads", type=csv(int), default=None,
                    help="thread pool sizes for many episodes' moves at once (default 1, 2, 4, ... cores)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.moves < 1 or (args.threads and min(args.threads) < 1):
        print("error: --moves and --threads must be >= 1", file=sys.stderr)
        return 2

    from mjx_imagine.planning.real import execute_stepwise

    device = header()
    cores = os.cpu_count() or 1
    pools = args.threads or sorted({min(2 ** k, cores) for k in range(cores.bit_length() + 1)})
    rows = []
    for name in args.terrains:
        course = mi.resolve_terrain(name)
        rates = random_rates(args.moves)
        for way, sensors, run in (("stepwise", False, execute_stepwise),
                                  ("rollout", True, mi.execute)):
            model = mi.real_world(course, guard_sensors=sensors)
            data = mi.start(model)
            start = mi.capture(data)
            times = []
            for r in rates:
                mi.restore(model, data, start)
                t0 = time.perf_counter()
                run(model, data, r)
                times.append(time.perf_counter() - t0)
            ms = 1000 * statistics.median(times)
            emit(rows, {"terrain": name, "way": way, "threads": 1, "ms_per_move": ms,
                        "moves_per_s": 1000 / ms, "device": device})
        # Many episodes at once: one model and data per episode, as the stacked runner has.
        models = [mi.real_world(course, guard_sensors=True) for _ in rates]
        datas = [mi.start(m) for m in models]
        for n in pools:
            for m, d in zip(models, datas):
                mi.restore(m, d, start)

            def one(i):
                mi.execute(models[i], datas[i], rates[i])

            with concurrent.futures.ThreadPoolExecutor(n) as pool:
                t0 = time.perf_counter()
                list(pool.map(one, range(len(rates))))
                wall = time.perf_counter() - t0
            emit(rows, {"terrain": name, "way": "rollout, many episodes", "threads": n,
                        "ms_per_move": 1000 * wall / len(rates), "moves_per_s": len(rates) / wall,
                        "device": device})
    print(f"\n{'terrain':12s} {'way':24s} {'threads':>7s} {'ms/move':>8s} {'moves/s':>8s}")
    for r in rows:
        print(f"{r['terrain']:12s} {r['way']:24s} {r['threads']:7d} {r['ms_per_move']:8.2f} "
              f"{r['moves_per_s']:8.0f}")
    write_json(args.json, {"device": device, "cores": cores, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
