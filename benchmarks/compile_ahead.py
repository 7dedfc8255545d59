"""What compiling the stacked runner's axis sizes ahead buys: one small sweep, with and without.

    python benchmarks/compile_ahead.py                                  # flat, 6 episodes, floor 4
    python benchmarks/compile_ahead.py --terrain rectangles --episodes 24 --floor 16 --repeats 2

The stacked runner (mi.run_batched) compiles its `generation` program once per robot-axis size.
Ahead (compile_ahead=True), the next size down is compiled on a host thread as soon as a size is in
use (the default on an accelerator); otherwise (compile_ahead=False) a size is compiled when the axis
first shrinks to it, and every episode waits; on_compile gives each size's compile seconds. Each
variant runs in a fresh process (so no program is reused), the two alternating, on the same
episodes: the first --episodes // 3 have g = 6, the rest g = 2 (they end sooner, so the axis
shrinks). Reported per run: the sweep's wall, each size's compile seconds, and the final x of every
episode (the same in both ways: only when a program compiles differs). Rows go to --json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from _common import emit, header, write_json

import mjx_imagine as mi
from mjx_imagine.terrain import KINDS

CHILD = "--child"


def child(args) -> dict:
    compiled = []  # (axis size, compile s), appended on the compiling thread
    course = mi.generate_terrain(args.terrain, 0, length=args.length)
    long = args.episodes // 3
    jobs = [(course, mi.PlanConfig(algo="de", generations=6 if k < long else 2, population=args.population,
                                   backend="mjx", max_seconds=args.max_seconds, seed=k))
            for k in range(args.episodes)]
    t0 = time.perf_counter()
    records = mi.run_batched(jobs, floor=args.floor, compile_ahead=args.way == "ahead",
                             on_compile=lambda size, s: compiled.append((size, round(s, 2))))
    wall = time.perf_counter() - t0
    return {"way": args.way, "wall_s": wall, "compiled": compiled,
            "final_x": [r["moves"][-1]["x"] for r in records]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrain", default="flat", choices=KINDS)
    ap.add_argument("--length", type=float, default=3.0)
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--population", type=int, default=4)
    ap.add_argument("--max-seconds", type=float, default=3.0)
    ap.add_argument("--floor", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--way", choices=("ahead", "when-needed"), help=argparse.SUPPRESS)
    ap.add_argument(CHILD, action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(child(args)))
        return 0
    counts = (args.episodes, args.population, args.floor, args.repeats)
    if min(counts) < 1 or min(args.max_seconds, args.length) <= 0:
        print("error: --episodes, --population, --floor, --repeats, --max-seconds and --length must be "
              "positive", file=sys.stderr)
        return 2

    device = header()
    rows = []
    passthrough = [f"--{k.replace('_', '-')}={getattr(args, k)}"
                   for k in ("terrain", "length", "episodes", "population", "max_seconds", "floor")]
    for _ in range(args.repeats):
        for way in ("when-needed", "ahead"):
            r = subprocess.run([sys.executable, __file__, CHILD, f"--way={way}", *passthrough],
                               capture_output=True, text=True)
            if r.returncode != 0:
                print(r.stderr[-2000:], file=sys.stderr)
                return 1
            emit(rows, {**json.loads(r.stdout.strip().splitlines()[-1]), "device": device})
    print(f"\n{'way':12s} {'wall s':>7s}  compiled (axis size: s)")
    for r in rows:
        print(f"{r['way']:12s} {r['wall_s']:7.1f}  " + ", ".join(f"{a}: {s:.1f}" for a, s in r["compiled"]))
    same = all(r["final_x"] == rows[0]["final_x"] for r in rows)
    print(f"final x of every episode the same in every run: {same}")
    write_json(args.json, {"device": device, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
