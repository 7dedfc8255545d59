"""What a sweep would cost on the stacked runner (mjx_imagine/planning/batched.py), replayed from its records.

    python benchmarks/grid_schedule.py results/paper-grid/trials.jsonl \
        --cost 256:0.2,4096:0.572,16384:1.267 --compile 15
    python benchmarks/grid_schedule.py results/benchmarks/h100-2026-12-21/grid_trials.jsonl \
        --add 30x5/rectangles/5/de=60 --cost 256:0.121,1024:0.159,4096:0.182,8400:0.249 \
        --move-cost 0.0086 --compile 30 --admit 4096,all

Every episode of a sweep plans the same moves whatever runner imagines them, so a sweep's records
(trials.jsonl: planned moves, g, p of each run) fix the stacked runner's schedule. An episode is
imagined for g calls per planned move and sits one call out while its real move is executed, so it
is live for its first planned_moves x (g + 1) calls, recovery moves taking none. That gives the live
robots at every call, the compacted axis size (episodes.axis_size), and, with a cost per call at a
few axis sizes (seconds; from GPU rollout rows, interpolated linearly, flat below the first), the
wall time, with each axis size's compilation scheduled as episodes.Programs does. An upper-bound
replay: it counts an episode as live through its idle calls too.

--admit replays the runner's admission (batched.priority and batched.admit: longest-expected first,
within a budget of robots; "all": every episode at once, the runner before admission). --move-cost
adds host seconds for each real move executed beside a call (one a planned move). --add KEY=MOVES
stands in for a run the records lack (KEY: CONFIG/TERRAIN/TRIAL/ALGO, CONFIG GxP).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from mjx_imagine.planning import batched as episodes


class _Config:  # what batched.priority reads of a run
    def __init__(self, row):
        self.generations, self.population = row["generations"], row["population"]


def schedule(rows: list[dict], floor: int = episodes.FLOOR, admit: int | None = None) -> dict:
    """The stacked schedule of these runs: calls, the axis size and the real moves at each call,
    and the call each run starts at. admit: the runner's admission budget (robots); None: every run
    at once."""
    length = [r["planned_moves"] * (r["generations"] + 1) for r in rows]
    population = [r["population"] for r in rows]
    total = int(sum(population))
    pending = episodes.priority([_Config(r) for r in rows])
    start, ends, running, call = [0] * len(rows), {}, 0, 0
    live, moves = [], []
    while pending or ends:
        for i in (r for r, e in list(ends.items()) if e <= call):
            running -= population[i]
            del ends[i]
        for i in episodes.admit(pending, population, running, admit):
            pending.remove(i)
            start[i], running = call, running + population[i]
            if length[i]:
                ends[i] = call + length[i]
        if not ends:
            continue  # runs without a planned move take no call
        live.append(running)
        # a planned move is executed beside the call after its cycle's g calls
        moves.append(sum((call - start[i]) % (rows[i]["generations"] + 1) == rows[i]["generations"]
                         for i in ends))
        call += 1
    live = np.array(live, int)
    axis = np.array([episodes.axis_size(int(n), total, floor) for n in live], int)
    last = int(np.argmax([s + n for s, n in zip(start, length)])) if rows else None
    return {"runs": len(rows), "robots": total, "calls": len(live), "live": live, "axis": axis,
            "moves": np.array(moves, int), "start": start,
            "longest": None if last is None else rows[last]["key"]}


def cost(axis: np.ndarray, points: dict[int, float]) -> float:
    """Seconds for these calls, given seconds per call at a few axis sizes."""
    return float(_per_call(axis, points).sum())


def _per_call(axis, points):
    sizes = sorted(points)
    return np.interp(axis, sizes, [points[s] for s in sizes])


def wall(axis: np.ndarray, points: dict[int, float], compile_s: float, sizes: list[int],
         moves: np.ndarray | None = None, move_cost: float = 0.0, fallback: bool = True,
         times: list | None = None) -> float:
    """Seconds for these calls and their compilations as episodes.Programs schedules them: one
    compiling thread; when a size is first used the next size down (in `sizes`) is queued; a call
    whose size is not ready runs on the smallest larger one that is (Programs.pick), or waits for
    its own without `fallback` or any ready. moves: real moves beside each call, move_cost seconds
    each. times: if given, filled with each call's end."""
    ready, free, t = {}, 0.0, 0.0
    moves = np.zeros(len(axis)) if moves is None else moves

    def queue(size, now):
        nonlocal free
        if size not in ready:
            ready[size] = free = max(now, free) + compile_s

    for a, m in zip(axis.tolist(), moves.tolist()):
        queue(a, t)
        larger = [s for s in ready if s > a and ready[s] <= t]
        used = min(larger) if fallback and ready[a] > t and larger else a
        t = max(t, ready[used])
        smaller = [s for s in sizes if s < used]
        if smaller:
            queue(max(smaller), t)
        t += float(_per_call(np.array([used]), points)[0]) + m * move_cost
        if times is not None:
            times.append(t)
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
    ap.add_argument("--move-cost", type=float, default=0.0, help="host seconds a real move adds to its call")
    ap.add_argument("--admit", type=_admits, default=[None],
                    help="admission budgets to compare, ROBOTS or all, comma-separated (default: all)")
    ap.add_argument("--add", type=_added, action="append", default=[], metavar="KEY=MOVES",
                    help="a run the records lack, with its planned moves (e.g. 30x5/rectangles/5/de=60)")
    args = ap.parse_args(argv)
    if not args.trials.is_file():
        print(f"grid_schedule: no such file: {args.trials}", file=sys.stderr)
        return 2
    rows = [json.loads(line) for line in args.trials.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "planned_moves" in r] + args.add
    for budget in args.admit:
        s = schedule(rows, args.floor, budget)
        print(f"admit {budget or 'all'}: {s['runs']} runs, {s['robots']} robots, {s['calls']} calls "
              f"(last to end: {s['longest']}); {int(s['live'].sum())} live robot-calls")
        sizes, counts = np.unique(s["axis"], return_counts=True)
        for size, n in zip(sizes, counts):
            print(f"  axis {size:>6d}: {n:>5d} calls")
        if args.cost:
            calls = cost(s["axis"], args.cost) + args.move_cost * int(s["moves"].sum())
            all_sizes = episodes.axis_sizes(s["robots"], args.floor)
            ahead = wall(s["axis"], args.cost, args.compile, all_sizes, s["moves"], args.move_cost)
            waits = wall(s["axis"], args.cost, args.compile, all_sizes, s["moves"], args.move_cost, False)
            print(f"  estimated wall: {ahead / 60:.1f} min ({ahead:.0f} s), each size compiled ahead "
                  f"and a larger ready program used while one compiles (waiting for it instead: "
                  f"{waits:.0f} s; compiled one after another: "
                  f"{calls + args.compile * len(sizes):.0f} s; {len(sizes)} compilations of {args.compile:g} s)")
    return 0


def _admits(text: str) -> list[int | None]:
    out = []
    for item in text.split(","):
        if item == "all":
            out.append(None)
        elif item.isdigit() and int(item) > 0:
            out.append(int(item))
        else:
            raise argparse.ArgumentTypeError(f"expected ROBOTS or all, comma-separated, got {text!r}")
    return out


def _added(text: str) -> dict:
    key, _, moves = text.partition("=")
    config = key.split("/")[0]
    g, _, p = config.partition("x")
    if not (g.isdigit() and p.isdigit() and moves.isdigit() and key.count("/") == 3):
        raise argparse.ArgumentTypeError(f"expected CONFIG/TERRAIN/TRIAL/ALGO=MOVES (CONFIG GxP), got {text!r}")
    return {"key": key, "generations": int(g), "population": int(p), "planned_moves": int(moves)}


if __name__ == "__main__":
    sys.exit(main())
