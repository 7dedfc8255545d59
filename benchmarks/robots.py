"""Each shipped robot on each terrain kind (issue #38's study): a few seeds of random search and PSO
on the cpu backend at the planner's defaults, each run to the finish line or the time cap; finished,
real seconds and stuck events, and a still of each robot part-way along a course.

    python benchmarks/robots.py --out results/robots                  # 2 robots x 5 kinds x 2 searches x 3 seeds
    python benchmarks/robots.py --robots crawler --kinds flat --seeds 1 --max-seconds 60 --out runs/r

Writes OUT/runs.jsonl (a line a run, appended as each ends: a rerun skips the runs it holds),
OUT/table.md and OUT/<robot>-<kind>.png. The course of seed s is the kind's generator's seed s, as
trials' trial s; the planner's seed is s too.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from _common import csv, header

import mjx_imagine as mi
from mjx_imagine import terrain

STILL_KIND = "spheres"


def run(job: dict) -> dict:
    """One episode; returns its row."""
    from mjx_imagine.planning.episode import run_episode

    t = terrain.generate(job["kind"], job["seed"])
    config = mi.PlanConfig(algo=job["algo"], seed=job["seed"], backend="cpu", max_seconds=job["max_seconds"],
                           robot=job["robot"], generations=job["generations"], population=job["population"])
    t0 = time.perf_counter()
    record = run_episode(t, config)
    return job | {"finished": record["finished"], "real_seconds": record["real_seconds"],
                  "stuck_events": record["stuck_events"], "guard_events": record["guard_events"],
                  "final_x": record["moves"][-1]["x"], "course_length": t.length,
                  "wall_seconds": round(time.perf_counter() - t0, 2)}


def still(robot: str, kind: str, out: pathlib.Path, seconds: float = 6.0) -> pathlib.Path:
    """The robot on the kind's seed-0 course after `seconds` real seconds of the default planner."""
    import imageio.v3 as iio

    from mjx_imagine import world
    from mjx_imagine.planning.episode import run_episode
    from mjx_imagine.render.raster import Renderer, to_uint8

    t = terrain.generate(kind, 0)
    frames = []
    run_episode(t, mi.PlanConfig(backend="cpu", robot=robot, max_seconds=seconds),
                on_move=lambda move, real, ghosts, fittest: frames.append(real[-1]))
    model = world.real_world(t, robot=robot)
    x0, x1, scale = -0.8, t.length + 0.6, 100.0
    renderer = Renderer(model, (round((x1 - x0) * scale), round(1.5 * scale)), x_range=(x0, x1), z_bottom=-0.25)
    path = out / f"{robot}-{kind}.png"
    iio.imwrite(path, to_uint8(renderer.draw(frames[-1])))
    return path


def table(rows: list[dict], settings: str) -> str:
    lines = ["| robot | terrain | search | finished | mean real s (finished) | real s by seed | stuck events | wall s |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    keys = sorted({(r["robot"], r["kind"], r["algo"]) for r in rows},
                  key=lambda k: (k[0], terrain.KINDS.index(k[1]), k[2]))
    for robot, kind, algo in keys:
        cell = sorted((r for r in rows if (r["robot"], r["kind"], r["algo"]) == (robot, kind, algo)),
                      key=lambda r: r["seed"])
        done = [r["real_seconds"] for r in cell if r["finished"]]
        mean = f"{sum(done) / len(done):.1f}" if done else "-"
        by_seed = ", ".join(f"{r['real_seconds']:.1f}" + ("" if r["finished"] else " (cap)") for r in cell)
        lines.append(f"| {robot} | {kind} | {algo} | {len(done)}/{len(cell)} | {mean} | {by_seed} | "
                     f"{', '.join(str(r['stuck_events']) for r in cell)} | "
                     f"{sum(r['wall_seconds'] for r in cell):.0f} |")
    return "\n".join(lines + ["", settings])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=csv(str), default=["tumblebot", "crawler"])
    p.add_argument("--kinds", type=csv(str), default=list(terrain.KINDS))
    p.add_argument("--algos", type=csv(str), default=["random", "pso"])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("-g", "--generations", type=int, default=4)
    p.add_argument("-p", "--population", type=int, default=32)
    p.add_argument("--max-seconds", type=float, default=120.0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--no-stills", action="store_true")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(header(), file=sys.stderr)
    log = out / "runs.jsonl"
    rows = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    done = {(r["robot"], r["kind"], r["algo"], r["seed"]) for r in rows}
    # Kind-major, every robot on a kind before the next kind: a study stopped early compares robots.
    jobs = [dict(robot=robot, kind=kind, algo=algo, seed=seed, max_seconds=args.max_seconds,
                 generations=args.generations, population=args.population)
            for kind in args.kinds for seed in range(args.seeds) for robot in args.robots for algo in args.algos
            if (robot, kind, algo, seed) not in done]
    if args.workers > 1 and jobs:
        import multiprocessing

        pool = multiprocessing.get_context("spawn").Pool(args.workers)
        results = pool.imap_unordered(run, jobs)
    else:
        results = map(run, jobs)
    for row in results:
        with log.open("a") as f:
            f.write(json.dumps(row) + "\n")
        rows.append(row)
        print(f"{row['robot']:10s} {row['kind']:10s} {row['algo']:6s} seed {row['seed']}: "
              f"{'finished' if row['finished'] else 'cap'} {row['real_seconds']:6.1f} real s, "
              f"{row['stuck_events']} stuck, {row['wall_seconds']:.0f} wall s", file=sys.stderr, flush=True)
    import jax
    import mujoco

    settings = (f"cpu backend, g = {args.generations}, p = {args.population}, time cap {args.max_seconds:g} real s, "
                f"seeds 0-{args.seeds - 1} (course and planner); jax {jax.__version__}, mujoco {mujoco.__version__}; "
                f"{time.strftime('%Y-%m-%d')}; `python benchmarks/robots.py --out {args.out}`")
    (out / "table.md").write_text(table(rows, settings) + "\n")
    if not args.no_stills:
        for robot in args.robots:
            print(still(robot, STILL_KIND, out), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
