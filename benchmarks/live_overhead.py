"""What the live view costs the planner: the same run with and without `--live`'s watch.

    python benchmarks/live_overhead.py                        # spheres, p = 32, g = 4, 15 s, 5 repeats
    python benchmarks/live_overhead.py --clients 2 --repeats 7 --json results/benchmarks/cpu_live_overhead.json

Each repeat runs the episode three ways, interleaved so that a machine's load drifts over all alike,
on one cpu-backend Imagination and one seed (so every way makes the same moves, which is checked):
- off: no watch (what `plan` does without --live);
- live: the live watch serving its page on a free port, no browser connected;
- live + N: the same with N page readers connected (each a process of its own, as a browser is,
  reading every message the page would be sent).
Reported, medians over the repeats, and each live way's overhead against off:
- wall_s: the episode's wall seconds, start line to finish or cap (planning, real moves, the watch);
- cpu_s: the process's CPU seconds over the episode (every thread: the rollout's, the planner's, the
  server's), which other programs on a shared machine disturb far less than wall seconds;
- watch_s: the wall seconds the planner's thread spent inside the watch's calls (what it waited).
The rows go to --json.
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


class Timed:
    """A watch's calls, timed on the caller's thread."""

    def __init__(self, watch):
        self.watch, self.seconds = watch, 0.0

    def __getattr__(self, name):
        method = getattr(self.watch, name)

        def timed(*args):
            t0 = time.perf_counter()
            try:
                return method(*args)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def once(t, config, im, way: str, clients: int) -> dict:
    from mjx_imagine.live.watcher import Live

    live, procs, watch = None, [], None
    if way != "off":
        live = Live(t, config.real_physics, port=0).attach(im)
        procs = readers(live.server.port, clients)
        watch = Timed(live)
    t0, c0 = time.perf_counter(), time.process_time()
    record = mi.run_episode(t, config, imagination=im, watch=watch)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if live is not None:
        live.close()
        for p in procs:
            p.wait(timeout=30)
    return {"way": way, "wall_s": wall, "cpu_s": cpu, "watch_s": 0.0 if watch is None else watch.seconds,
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
    walls, cpus, watched = ({w: [] for w in ways} for _ in range(3))
    reference = None
    for r in range(args.repeats):
        for way in ways:
            row = once(t, config, im, way, args.clients if way != "live" else 0)
            if reference is None:
                reference = row["moves"]
            assert row["moves"] == reference, f"{way} made other moves"
            walls[way].append(row["wall_s"])
            cpus[way].append(row["cpu_s"])
            watched[way].append(row["watch_s"])
            print(f"repeat {r + 1} {way:>10}: {row['wall_s']:.3f} wall s, {row['cpu_s']:.3f} cpu s, "
                  f"{row['watch_s']:.3f} s in the watch ({len(row['moves'])} moves)", flush=True)
    rows = []
    med = statistics.median
    for way in ways:
        emit(rows, {"way": way, "wall_s": med(walls[way]), "cpu_s": med(cpus[way]), "watch_s": med(watched[way]),
                    "wall_overhead": med(walls[way]) / med(walls["off"]) - 1.0,
                    "cpu_overhead": med(cpus[way]) / med(cpus["off"]) - 1.0,
                    "watch_share": med(watched[way]) / med(walls["off"]),
                    "moves": len(reference), "repeats": args.repeats})
    write_json(args.json, {"device": device, "args": vars(args), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
