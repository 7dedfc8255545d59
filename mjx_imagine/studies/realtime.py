"""python -m mjx_imagine.realtime: planning while moving against stopping to think.

    python -m mjx_imagine.realtime --out results/realtime
    python -m mjx_imagine.realtime --out DIR --terrains flat,spheres --algos pso --trials 2 \\
        --length 4 --max-seconds 30 --populations 8,32,128 --parts loops,population

Three parts, on the cpu backend by default (planning/realtime.py has the loops and their clocks):
- loops: on each terrain kind (trial i's course generated with seed i, L_x = --length), each search
  and trial, at p = 32, g = 4: stop-and-think (the world waits while the robot plans), pipelined
  with the deterministic twin at latency 0 (every plan ready in time: the pure cost of planning from
  a predicted start, reproducible) and pipelined on the wall clock at time scale 1;
- budget: the planning wall time of one cycle (g = 4) against p, from a few starts on the courses:
  the largest population that still plans within the one second a move allows on this machine;
- population: mission wall seconds (what an operator waits) against p for stop-and-think and
  pipelined on the wall clock, on one course (--figure-terrain) with one search.

Every ended run is one JSON line in DIR/runs.jsonl (appended and fsynced as it ends), keyed by its
settings: a rerun skips the runs already there, so a killed study resumes. Writes table.md,
summary.json and the figures realtime.png (mission wall against population, and the planning budget)
and loops.png (the loops part) in DIR. The search's programs are compiled before every run, so no
timing holds JAX's compilation. The command line is mjx_imagine/cli/realtime.py.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
import statistics
import time
from typing import TYPE_CHECKING

from mjx_imagine import resources, terrain
from mjx_imagine.config import PlanConfig
from mjx_imagine.io import append_jsonl, repair_jsonl_tail, write_json

if TYPE_CHECKING:
    from mjx_imagine.imagination.imagine import Imagination

# JAX and MuJoCo (world, imagination/, planning/) are imported by the functions that run the
# physics, not here: the command's --help and its bad flags need only this module's names.

TERRAINS = ("flat", "spheres", "rectangles", "alternator")
ALGOS = ("random", "pso")
LOOPS = ("stop-and-think", "latency", "realtime")  # the run's mode
LABELS = {"stop-and-think": "stop-and-think", "latency": "pipelined, latency 0",
          "realtime": "pipelined, wall clock"}
PARTS = ("loops", "budget", "population")
BUDGET_SECONDS = 1.0  # one move: the wall time a plan may take at time scale 1


def course(kind: str, trial: int, length: float):
    return terrain.generate(kind, trial, length=length)


def run_summary(record: dict) -> dict:
    """What the tables need from one run record."""
    plans = [m for m in record["moves"] if m["kind"] == "plan"]
    prediction = record.get("prediction", {})
    return {
        "finished": record["finished"],
        "real_seconds": record["real_seconds"],
        "mission_wall_seconds": record["mission_wall_seconds"],
        "planning_wall_seconds": record["planning_wall_seconds"],
        "cycle_wall": record["planning_wall_seconds"] / len(plans) if plans else None,
        "cycle_wall_max": max((m["planning_wall"] for m in plans), default=None)
        if plans and "planning_wall" in plans[0] else None,
        "moves": len(record["moves"]),
        "plans": len(plans),
        "late_moves": record.get("late_moves", 0),
        "late_seconds": record.get("late_seconds", 0.0),
        "discarded_plans": record.get("discarded_plans", 0),
        "stuck_events": record["stuck_events"],
        "guard_events": record["guard_events"],
        "dx_error": record["fidelity"]["mean_abs_dx_error"],
        "start_dx_error": prediction.get("mean_abs_dx"),
        "start_qpos_error": prediction.get("mean_qpos_max_abs"),
    }


class Store:
    """DIR/runs.jsonl: one line per ended run, found again by its key."""

    def __init__(self, path: pathlib.Path):
        self.path = path
        repair_jsonl_tail(path)
        self.rows = {}
        if path.exists():
            for line in path.read_text().splitlines():
                with contextlib.suppress(ValueError, KeyError):
                    row = json.loads(line)
                    self.rows[self.name(row["key"])] = row

    @staticmethod
    def name(key: dict) -> str:
        return json.dumps(key, sort_keys=True)

    def get(self, key: dict):
        return self.rows.get(self.name(key))

    def add(self, key: dict, result: dict) -> dict:
        row = {"key": key, "load_average": round(os.getloadavg()[0], 2)} | result
        append_jsonl(self.path, row)
        self.rows[self.name(key)] = row
        return row


def episode(imagination: Imagination, kind: str, trial: int, loop: str, algo: str, generations: int,
            population: int, length: float, max_seconds: float, backend: str, warmed: set,
            robot: str = "tumblebot", live=None) -> dict:
    """One run of one loop, to the finish line or the cap; returns its summary. warmed: the
    (algo, g, p) whose search programs are compiled already. live: the live view's watch
    (live/watcher.py), told of this run as the next (its cost is then in the run's timings)."""
    from mjx_imagine.planning.episode import run_episode
    from mjx_imagine.planning.realtime import FixedLatency, WallClock, run_pipelined, warm_up

    config = PlanConfig(algo=algo, generations=generations, population=population, seed=trial,
                        backend=backend, max_seconds=max_seconds, robot=robot)
    t = course(kind, trial, length)
    if (algo, generations, population) not in warmed:  # compiled before any timing
        warm_up(imagination, config)
        warmed.add((algo, generations, population))
    watch = None if live is None else live.next_run(
        t, config.real_physics, f"{kind} trial {trial}, {LABELS[loop]}, {algo}, g = {generations}, "
                                f"p = {population}", robot).attach(imagination)
    if loop == "stop-and-think":
        record = run_episode(t, config, imagination=imagination, watch=watch)
    else:
        clock = FixedLatency(0.0) if loop == "latency" else WallClock(1.0)
        record = run_pipelined(t, config, clock, imagination=imagination, watch=watch)
    return run_summary(record)


def budget(imagination_for, populations, generations: int, algo: str, cycles: int, say,
           store: Store, backend: str, starts, extra: dict | None = None) -> list[dict]:
    """Planning wall seconds per cycle against p; stops once a median exceeds 3 budgets, then halves
    the interval around the budget twice. extra: more of each run's key (the robot, if not the
    tumblebot)."""
    import jax

    from mjx_imagine.planning.cycle import plan_cycle
    from mjx_imagine.planning.realtime import warm_up

    rows = []

    def measure(p):
        key = {"part": "budget", "population": p, "generations": generations, "algo": algo,
               "cycles": cycles, "backend": backend} | (extra or {})
        row = store.get(key)
        if row is None:
            walls = []
            warm_up(imagination_for(starts[0][0]), PlanConfig(algo=algo, generations=generations,
                                                              population=p, backend=backend),
                    prediction=False)  # cycles alone are timed here
            for i in range(cycles):
                kind, state = starts[i % len(starts)]
                im = imagination_for(kind)
                t0 = time.perf_counter()
                plan_cycle(im, state, jax.random.key(i), algo, generations, p)
                walls.append(time.perf_counter() - t0)
            row = store.add(key, {"walls": walls, "median": statistics.median(walls)})
        say(f"budget: p = {p:4d}: {row['median']:.3f} wall s per cycle (median of {cycles})")
        rows.append(row)
        return row["median"]

    below, above = None, None
    for p in populations:
        m = measure(p)
        if m <= BUDGET_SECONDS:
            below = p
        elif above is None:
            above = p
        if m > 3 * BUDGET_SECONDS:
            break
    for _ in range(2):  # halve the interval around the budget
        if below is None or above is None or above - below < 4:
            break
        mid = round(math.sqrt(below * above))
        if measure(mid) <= BUDGET_SECONDS:
            below = mid
        else:
            above = mid
    return sorted(rows, key=lambda r: r["key"]["population"])


def _mean(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def _fmt(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"


def aggregate(rows: list[dict], by: tuple) -> list[dict]:
    """Runs grouped by the key fields `by`, with means over the trials."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(tuple(r["key"][k] for k in by), []).append(r)
    out = []
    for k, rs in groups.items():
        out.append(dict(zip(by, k)) | {
            "trials": len(rs), "finished": sum(r["finished"] for r in rs),
            **{f"{f}_mean": _mean([r[f] for r in rs]) for f in (
                "real_seconds", "mission_wall_seconds", "cycle_wall", "late_moves",
                "late_seconds", "dx_error", "start_dx_error", "stuck_events")},
            "real_seconds": [r["real_seconds"] for r in rs],
            "mission_wall_seconds": [r["mission_wall_seconds"] for r in rs]})
    return out


def loops_table(cells: list[dict], settings: dict) -> list[str]:
    index = {(c["terrain"], c["algo"], c["loop"]): c for c in cells}
    lines = [
        f"### Loops: p = {settings['population']}, g = {settings['generations']}, {settings['trials']} "
        f"trials, L_x = {settings['length']:g} m, cap {settings['max_seconds']:g} s, backend "
        f"{settings['backend']}",
        "",
        "Real seconds to the finish and mission wall seconds (means over trials; unfinished runs at "
        "the cap). Stop-and-think: mission wall = real seconds + planning wall. Pipelined: the world "
        "never waits, mission wall = real seconds (time scale 1). Late moves: plans not ready when "
        "their move should start (the first move always waits on the start line for its plan). "
        "Start error: mean |x| gap between the predicted and the real start of a move (latency 0, "
        "the first move left out). Cycle wall: mean planning wall seconds per planned move "
        "(stop-and-think).",
        "",
        "| terrain | search | finished s/l/w | real s: stop | latency 0 | wall clock | mission wall s: "
        "stop | latency 0 | wall clock | late moves (wall clock) | start error |dx| (m) | cycle wall (s) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for t in settings["terrains"]:
        for a in settings["algos"]:
            s, lat, rt = (index.get((t, a, loop)) for loop in LOOPS)
            if s is None and lat is None and rt is None:
                continue
            get = lambda c, f, d=2: _fmt(c and c[f], d)  # noqa: E731
            fin = "/".join(str(c["finished"]) if c else "-" for c in (s, lat, rt)) + \
                f" of {max(c['trials'] for c in (s, lat, rt) if c)}"
            lines.append(
                f"| {t} | {a} | {fin} | {get(s, 'real_seconds_mean')} | {get(lat, 'real_seconds_mean')} | "
                f"{get(rt, 'real_seconds_mean')} | {get(s, 'mission_wall_seconds_mean')} | "
                f"{get(lat, 'mission_wall_seconds_mean')} | {get(rt, 'mission_wall_seconds_mean')} | "
                f"{get(rt, 'late_moves_mean', 1)} | {get(lat, 'start_dx_error_mean', 4)} | "
                f"{get(s, 'cycle_wall_mean', 3)} |")
    totals = {loop: [c for c in cells if c["loop"] == loop] for loop in LOOPS}
    lines += ["", "All courses and searches; the difference from stop-and-think is paired by course, search "
              "and trial (mean ± standard error).", "",
              "| loop | runs | finished | real s (mean) | mission wall s (mean) | real s - stop | "
              "mission wall s - stop |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for loop, cs in totals.items():
        if not cs:
            continue
        n = sum(c["trials"] for c in cs)
        real = sum(sum(c["real_seconds"]) for c in cs) / n
        wall = sum(sum(c["mission_wall_seconds"]) for c in cs) / n
        diffs = {f: [] for f in ("real_seconds", "mission_wall_seconds")}
        for c in cs:
            stop = index.get((c["terrain"], c["algo"], "stop-and-think"))
            for f, d in diffs.items():
                if stop is not None and loop != "stop-and-think":
                    d += [a - b for a, b in zip(c[f], stop[f])]
        lines.append(f"| {LABELS[loop]} | {n} | {sum(c['finished'] for c in cs)} | {real:.2f} | {wall:.2f} | "
                     f"{paired(diffs['real_seconds'])} | {paired(diffs['mission_wall_seconds'])} |")
    return lines


def paired(d: list) -> str:
    if len(d) < 2:
        return "-"
    m = sum(d) / len(d)
    se = math.sqrt(sum((x - m) ** 2 for x in d) / (len(d) - 1) / len(d))
    return f"{m:+.2f} ± {se:.2f}"


def budget_table(rows: list[dict], largest) -> list[str]:
    lines = ["### Planning budget: wall seconds of one cycle (g = 4) against p", "",
             "| p | median wall s | cycles | load average |", "| --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['key']['population']} | {r['median']:.3f} | {len(r['walls'])} | "
                     f"{r['load_average']:.1f} |")
    lines += ["", f"Largest population planned within {BUDGET_SECONDS:g} s: p = {largest}."]
    return lines


def population_table(cells: list[dict], settings: dict) -> list[str]:
    lines = [f"### Mission wall seconds against p: {settings['figure_terrain']}, "
             f"{settings['figure_algo']}, g = {settings['generations']}, {settings['figure_trials']} trials",
             "", "| p | loop | finished | real s | mission wall s | cycle wall s | late moves |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for c in sorted(cells, key=lambda c: (c["population"], LOOPS.index(c["loop"]))):
        lines.append(f"| {c['population']} | {LABELS[c['loop']]} | {c['finished']}/{c['trials']} | "
                     f"{_fmt(c['real_seconds_mean'])} | {_fmt(c['mission_wall_seconds_mean'])} | "
                     f"{_fmt(c['cycle_wall_mean'], 3)} | "
                     f"{_fmt(c['late_moves_mean'], 1)} |")
    return lines


def figures(out: pathlib.Path, loop_cells, budget_rows, largest, pop_cells, settings,
            where: str) -> list[str]:
    """Draws the figures the parts run have data for; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"stop-and-think": "#c8553d", "latency": "#7f9cc8", "realtime": "#3d6fc8"}
    written = []
    if pop_cells or budget_rows:
        fig, axes = plt.subplots(1, 2, figsize=(13, 4.6))
        ax = axes[0]
        for loop in ("stop-and-think", "realtime"):
            cs = sorted((c for c in pop_cells if c["loop"] == loop), key=lambda c: c["population"])
            if not cs:
                continue
            ps = [c["population"] for c in cs]
            ax.plot(ps, [c["mission_wall_seconds_mean"] for c in cs], "o-", color=colours[loop],
                    label=f"{LABELS[loop]}: mission wall")
            if loop == "stop-and-think":  # pipelined, the mission wall is the real seconds
                ax.plot(ps, [c["real_seconds_mean"] for c in cs], "s--", color=colours[loop], alpha=0.6,
                        label=f"{LABELS[loop]}: real seconds")
            for c in cs:
                ax.scatter([c["population"]] * len(c["mission_wall_seconds"]), c["mission_wall_seconds"],
                           s=8, color="k", zorder=3)
        if largest:
            ax.axvline(largest, color="k", ls=":", lw=1, label=f"largest p within {BUDGET_SECONDS:g} s")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("population p (g = 4)")
        ax.set_ylabel("seconds")
        ax.set_title(f"time to the finish: {settings['figure_terrain']} (L_x = {settings['length']:g} m), "
                     f"{settings['figure_algo']}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax = axes[1]
        if budget_rows:
            ps = [r["key"]["population"] for r in budget_rows]
            ax.plot(ps, [r["median"] for r in budget_rows], "o-", color="#4c9a6a", label="median cycle")
            for r in budget_rows:
                ax.scatter([r["key"]["population"]] * len(r["walls"]), r["walls"], s=8, color="k", zorder=3)
            ax.axhline(BUDGET_SECONDS, color="k", lw=0.8, label="one move (time scale 1)")
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.set_xlabel("population p (g = 4)")
            ax.set_ylabel("planning wall seconds per cycle")
            ax.set_title("the planning budget", fontsize=10)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
        fig.suptitle(f"Planning while moving against stopping to think ({where})", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "realtime.png", dpi=110)
        plt.close(fig)
        written.append("realtime.png")
    if loop_cells:
        names = [(t, a) for t in settings["terrains"] for a in settings["algos"]]
        index = {(c["terrain"], c["algo"], c["loop"]): c for c in loop_cells}
        fig, axes = plt.subplots(1, 2, figsize=(14, 4.4))
        width = 0.27
        for ax, field, title in ((axes[0], "real_seconds", "real seconds to the finish"),
                                 (axes[1], "mission_wall_seconds", "mission wall seconds")):
            for j, loop in enumerate(LOOPS):
                xs, ys = [], []
                for i, n in enumerate(names):
                    c = index.get((*n, loop))
                    if c is None:
                        continue
                    x = i + (j - 1) * width
                    xs.append(x)
                    ys.append(c[f"{field}_mean"])
                    ax.scatter([x] * len(c[field]), c[field], s=8, color="k", zorder=3)
                ax.bar(xs, ys, width, color=colours[loop], label=LABELS[loop])
            ax.set_xticks(range(len(names)))
            ax.set_xticklabels([f"{t}\n{a}" for t, a in names], fontsize=8)
            ax.set_title(title, fontsize=10)
            ax.grid(axis="y", alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.suptitle(f"p = {settings['population']}, g = {settings['generations']}, L_x = "
                     f"{settings['length']:g} m ({where}; bars: means, dots: trials)", fontsize=10)
        fig.tight_layout()
        fig.savefig(out / "loops.png", dpi=110)
        plt.close(fig)
        written.append("loops.png")
    return written


def study(out: pathlib.Path, *, terrains_=TERRAINS, algos=ALGOS, trials: int = 6, population: int = 32,
          generations: int = 4, length: float = 4.0, max_seconds: float = 30.0,
          populations=(8, 16, 32, 64, 128, 256), budget_populations=(8, 16, 32, 64, 128, 256, 512),
          budget_cycles: int = 3, figure_terrain: str = "spheres", figure_algo: str = "pso",
          figure_trials: int = 3, parts=PARTS, backend: str = "cpu", say=None,
          robot: str = "tumblebot", live=None) -> dict:
    """Runs the study's parts into `out` (resumable) and writes table.md, summary.json and the figures.
    Returns the summary. robot: a shipped robot's name or a robot file, for every run. live: the live
    view's watch, shown each run in turn (not the budget's cycles)."""
    from mjx_imagine import world
    from mjx_imagine.imagination.imagine import Imagination

    say = say or (lambda line: None)
    out.mkdir(parents=True, exist_ok=True)
    store = Store(out / "runs.jsonl")
    wall0 = time.perf_counter()
    settings = {"terrains": list(terrains_), "algos": list(algos), "trials": trials,
                "population": population, "generations": generations, "length": length,
                "max_seconds": max_seconds, "populations": list(populations),
                "budget_populations": list(budget_populations), "budget_cycles": budget_cycles,
                "figure_terrain": figure_terrain, "figure_algo": figure_algo,
                "figure_trials": figure_trials, "parts": list(parts), "backend": backend}
    # Named where it is not the tumblebot, so that the runs stored before robots existed are reused.
    mine = {} if robot == "tumblebot" else {"robot": robot}
    settings |= mine
    imaginations: dict = {}
    warmed: set = set()

    def imagination_for(kind, trial=0):
        # One imagination per course: its model is the course's.
        if (kind, trial) not in imaginations:
            imaginations[(kind, trial)] = Imagination(course(kind, trial, length), backend=backend, robot=robot)
        return imaginations[(kind, trial)]

    def run(kind, trial, loop, algo, p):
        key = {"part": "episode", "terrain": kind, "trial": trial, "loop": loop, "algo": algo,
               "population": p, "generations": generations, "length": length,
               "max_seconds": max_seconds, "backend": backend} | mine
        row = store.get(key)
        how = "reused"
        if row is None:
            t0 = time.perf_counter()
            row = store.add(key, episode(imagination_for(kind, trial), kind, trial, loop, algo,
                                         generations, p, length, max_seconds, backend, warmed, robot,
                                         live))
            how = f"{time.perf_counter() - t0:.1f} wall s"
        say(f"{kind:10s} {algo:6s} p={p:3d} trial {trial} {LABELS[loop]:22s}: "
            f"{'finished' if row['finished'] else 'time cap'} in {row['real_seconds']:6.2f} real s, "
            f"mission wall {row['mission_wall_seconds']:6.2f} s, late {row['late_moves']}  ({how}, "
            f"{time.perf_counter() - wall0:.0f} s so far)")
        return row

    loop_rows, pop_rows, budget_rows, largest = [], [], [], None
    if "loops" in parts:
        for kind in terrains_:
            for algo in algos:
                for trial in range(trials):
                    for loop in LOOPS:
                        loop_rows.append(run(kind, trial, loop, algo, population))
    if "budget" in parts:
        starts = []
        for kind, x in (("rectangles", 0.0), ("spheres", 1.5), ("alternator", 1.2)):
            model = imagination_for(kind).model
            t = course(kind, 0, length)
            starts.append((kind, world.capture(world.start(model, x, world.drop_lift(t, x)))))
        budget_rows = budget(imagination_for, budget_populations, generations, figure_algo,
                             budget_cycles, say, store, backend, starts, mine)
        within = [r["key"]["population"] for r in budget_rows if r["median"] <= BUDGET_SECONDS]
        largest = max(within) if within else None
    if "population" in parts:
        for p in populations:
            for trial in range(figure_trials):
                for loop in ("stop-and-think", "realtime"):
                    pop_rows.append(run(figure_terrain, trial, loop, figure_algo, p))
    loop_cells = aggregate(loop_rows, ("terrain", "algo", "loop"))
    pop_cells = aggregate(pop_rows, ("population", "loop"))
    where = resources.machine()
    where_text = f"{backend} backend on {where['cpu']}, {where['cpu_count']} cores"
    lines = [f"# Planning while moving ({where_text})", "",
             f"python {where['python']}, jax {where['jax']}, mujoco {where['mujoco']}; "
             f"load average {os.getloadavg()[0]:.1f} at the end; {time.strftime('%Y-%m-%d')}", ""]
    if loop_cells:
        lines += loops_table(loop_cells, settings) + [""]
    if budget_rows:
        lines += budget_table(budget_rows, largest) + [""]
    if pop_cells:
        lines += population_table(pop_cells, settings) + [""]
    (out / "table.md").write_text("\n".join(lines))
    drawn = figures(out, loop_cells, budget_rows, largest, pop_cells, settings, where_text)
    summary = {"settings": settings, "machine": where,
               "files": ["table.md", "summary.json", *drawn],  # what this study wrote in DIR
               "loops": loop_cells,
               "budget": [{"population": r["key"]["population"], "median": r["median"],
                           "walls": r["walls"]} for r in budget_rows],
               "largest_population_within_budget": largest, "population": pop_cells,
               "wall_seconds": time.perf_counter() - wall0}
    write_json(out / "summary.json", summary)
    return summary
