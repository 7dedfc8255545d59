"""What the live view costs the planner: the same run with and without `--live`'s watch.

    python benchmarks/live_overhead.py                        # spheres, p = 32, g = 4, 15 s, 5 repeats
    python benchmarks/live_overhead.py --clients 2 --repeats 7 --json results/benchmarks/cpu_live_overhead.json

Each repeat runs the episode three ways, interleaved so that a machine's load drifts over all alike,
on one cpu-backend Imagination and one seed (so every way makes the same moves, which is checked):
- off: no watch (what `plan` does without --live);
- live: the live watch serving its page on a free port, no browser connected;
- live + N: the same with N page readers connected (each a process of its own, as a browser is,
  reading every message the page would be sent).
Reported: the run's wall seconds (the episode, start line to finish or cap: planning, real moves
and the watch) and its planning wall seconds, medians over the repeats, and each live way's
overhead against off. The rows go to --json.
"""

from __future__ import annotations

import argparse
import dataclasses
import socket
import statistics
import subprocess
import sys
import time

from _common import emit, header, write_json

import mjx_imagine as mi

READER = """
import sys
from websockets.sync.client import connect
with connect(sys.argv[1], max_size=None) as ws:
    print("ready", flush=True)
    for text in ws:
        if text.startswith('{"type":"end"'):
            break
"""


def readers(port: int, n: int) -> list[subprocess.Popen]:
    """n page readers connected to the live server on `port` (each has said "ready")."""
    procs = [subprocess.Popen([sys.executable, "-c", READER, f"ws://127.0.0.1:{port}/ws"],
                              stdout=subprocess.PIPE, text=True) for _ in range(n)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    return procs


def once(t, config, im, way: str, clients: int) -> dict:
    from mjx_imagine.live.watcher import Live

    live, procs = None, []
    if way != "off":
        live = Live(t, config.real_physics, port=0).attach(im)
        procs = readers(live.server.port, clients)
    t0 = time.perf_counter()
    record = mi.run_episode(t, config, imagination=im, watch=live)
    wall = time.perf_counter() - t0
    if live is not None:
        live.close()
        for p in procs:
            p.wait(timeout=30)
    return {"way": way, "wall_s": wall, "planning_wall_s": record["planning_wall_seconds"],
            "moves": [m["rates"] for m in record["moves"]]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrain", default="spheres")
    ap.add_argument("-p", "--population", type=int, default=32)
    ap.add_argument("-g", "--generations", type=int, default=4)
    ap.add_argument("--max-seconds", type=float, default=15.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--clients", type=int, default=2, help="page readers of the third way (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if min(args.population, args.generations, args.repeats) < 1 or args.clients < 0:
        print("error: -p, -g and --repeats must be >= 1, --clients >= 0", file=sys.stderr)
        return 2
    device = header(backend="cpu", terrain=args.terrain, p=args.population, g=args.generations,
                    host=socket.gethostname())
    t = mi.resolve_terrain(args.terrain)
    config = mi.PlanConfig(algo="random", generations=args.generations, population=args.population,
                           seed=args.seed, backend="cpu", max_seconds=args.max_seconds)
    im = mi.Imagination(t, config.imagined_physics, "cpu")
    mi.run_episode(t, dataclasses.replace(config, max_seconds=2), imagination=im)  # warm: jit, caches
    ways = ["off", "live", f"live + {args.clients}"]
    walls = {w: [] for w in ways}
    planning = {w: [] for w in ways}
    reference = None
    for r in range(args.repeats):
        for way in ways:
            row = once(t, config, im, way, args.clients if way != "live" else 0)
            if reference is None:
                reference = row["moves"]
            assert row["moves"] == reference, f"{way} made other moves"
            walls[way].append(row["wall_s"])
            planning[way].append(row["planning_wall_s"])
            print(f"repeat {r + 1} {way:>10}: {row['wall_s']:.3f} s ({len(row['moves'])} moves)", flush=True)
    rows = []
    base = statistics.median(walls["off"])
    for way in ways:
        wall = statistics.median(walls[way])
        emit(rows, {"way": way, "median_wall_s": wall, "min_wall_s": min(walls[way]),
                    "median_planning_wall_s": statistics.median(planning[way]),
                    "overhead": wall / base - 1.0, "overhead_of_min": min(walls[way]) / min(walls["off"]) - 1.0,
                    "moves": len(reference), "repeats": args.repeats})
    write_json(args.json, {"device": device, "args": vars(args), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
