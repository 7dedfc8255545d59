"""What a sweep would cost on the stacked runner (mjx_imagine/episodes.py), replayed from its records.

    python benchmarks/grid_schedule.py results/paper-grid/trials.jsonl \
        --cost 256:0.2,4096:0.572,16384:1.267 --compile 15

Every episode of a sweep plans the same moves whatever runner imagines them, so a sweep's records
(trials.jsonl: planned moves, g, p of each run) fix the stacked runner's schedule. An episode is
imagined for g calls per planned move and sits one call out while its real move is executed, so it
is live for its first planned_moves x (g + 1) calls, recovery moves taking none. That gives the live
robots at every call, the compacted axis size (episodes.axis_size), and, with a cost per call at a
few axis sizes (seconds; from GPU rollout rows, interpolated linearly, flat below the first), the
wall time, with each axis size's compilation scheduled as episodes.Programs does. An upper-bound
replay: it counts an episode as live through its idle calls too.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from mjx_imagine.planning import batched as episodes


def schedule(rows: list[dict], floor: int = episodes.FLOOR) -> dict:
    """The stacked schedule of these runs: calls, and the axis size at each call."""
    until = np.array([r["planned_moves"] * (r["generations"] + 1) for r in rows])
    population = np.array([r["population"] for r in rows])
    calls = int(until.max(initial=0))
    live = np.zeros(calls, int)
    for u, p in zip(until, population):
        live[:u] += p
    total = int(population.sum())
    axis = np.array([episodes.axis_size(int(n), total, floor) for n in live], int)
    longest = rows[int(np.argmax(until))] if rows else None
    return {"runs": len(rows), "robots": total, "calls": calls, "live": live, "axis": axis,
            "longest": longest and longest["key"]}


def cost(axis: np.ndarray, points: dict[int, float]) -> float:
    """Seconds for these calls, given seconds per call at a few axis sizes."""
    return float(_per_call(axis, points).sum())


def _per_call(axis, points):
    sizes = sorted(points)
    return np.interp(axis, sizes, [points[s] for s in sizes])


def wall(axis: np.ndarray, points: dict[int, float], compile_s: float, sizes: list[int]) -> float:
    """Seconds for these calls and their compilations as episodes.Programs schedules them: one
    compiling thread; when a size is first used the next size down (in `sizes`) is queued, and a call
    waits only for its own size's program."""
    ready, free, t = {}, 0.0, 0.0

    def queue(size, now):
        nonlocal free
        if size not in ready:
            ready[size] = free = max(now, free) + compile_s

    for a, c in zip(axis.tolist(), _per_call(axis, points)):
        queue(a, t)
        t = max(t, ready[a])
        smaller = [s for s in sizes if s < a]
        if smaller:
            queue(max(smaller), t)
        t += c
    return t


def _points(text: str) -> dict[int, float]:
    try:
        out = {int(a): float(b) for a, b in (item.split(":") for item in text.split(",") if item)}
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SIZE:SECONDS,..., got {text!r}") from None
    if not out:
        raise argparse.ArgumentTypeError("give at least one SIZE:SECONDS")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("trials", type=pathlib.Path, help="a sweep's trials.jsonl")
    ap.add_argument("--cost", type=_points, default=None,
                    help="seconds per call at axis sizes, SIZE:SECONDS,... (say which card they are from)")
    ap.add_argument("--compile", type=float, default=0.0, help="seconds to compile one axis size")
    ap.add_argument("--floor", type=int, default=episodes.FLOOR)
    args = ap.parse_args(argv)
    if not args.trials.is_file():
        print(f"grid_schedule: no such file: {args.trials}", file=sys.stderr)
        return 2
    rows = [json.loads(line) for line in args.trials.read_text().splitlines() if line.strip()]
    s = schedule([r for r in rows if "planned_moves" in r], args.floor)
    print(f"{s['runs']} runs, {s['robots']} robots, {s['calls']} calls (longest: {s['longest']}); "
          f"{int(s['live'].sum())} live robot-calls")
    sizes, counts = np.unique(s["axis"], return_counts=True)
    for size, n in zip(sizes, counts):
        print(f"  axis {size:>6d}: {n:>5d} calls")
    if args.cost:
        calls = cost(s["axis"], args.cost)
        ahead = wall(s["axis"], args.cost, args.compile, episodes.axis_sizes(s["robots"], args.floor))
        print(f"estimated wall: {ahead / 60:.1f} min, each size compiled ahead of its first use "
              f"(one after another: {(calls + args.compile * len(sizes)) / 60:.1f} min; "
              f"{len(sizes)} compilations of {args.compile:g} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
