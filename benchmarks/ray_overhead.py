"""What Ray costs a sweep on one machine: the same small grid with `trials --executor local` and
`--executor ray`, the same --workers, each as the command a user types, in turn.

    python benchmarks/ray_overhead.py                       # 36 cpu runs, 2 workers, 3 repeats
    python benchmarks/ray_overhead.py --workers 2 --trials 4 --repeats 3 --json ray.json

Three ways, each a fresh output folder, interleaved repeat by repeat so that drift in the machine's
load falls on all of them:
- local: the spawned worker pool (today's default);
- ray, joined: --address of a Ray instance this script started once (a cluster already up, as with
  `ray start --head`): the driver's connection and the tasks are the whole cost;
- ray, started: no --address, so the command starts (and stops) a local Ray instance itself.
Reported per way, the median over the repeats: the command's wall seconds (start to exit: imports,
Ray's start and stop included), the sweep's wall seconds (sessions.jsonl: the first run submitted to
the last recorded), the command's seconds outside the sweep (what starting and stopping cost), runs a
second over the sweep, and each against local; in brackets the best sweep of the repeats, the
figure least disturbed by other work on a shared machine. Every way must record the
same trials.jsonl rows as local, wall-clock fields aside; the script says so, or exits 1.
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

from _common import cpus, header, versions, write_json

from mjx_imagine.studies.trials import store


def grid_flags(args) -> list[str]:
    return ["--configs", args.configs, "--terrains", args.terrains, "--algos", args.algos,
            "--trials", str(args.trials), "--length", str(args.length), "--max-seconds",
            str(args.max_seconds), "--backend", "cpu", "--workers", str(args.workers), "--no-report"]


def records(out: pathlib.Path) -> dict:
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    return {r["key"]: {k: v for k, v in r.items() if k not in store.WALL_FIELDS} for r in rows}


def sweep_seconds(out: pathlib.Path) -> float:
    lines = [json.loads(line) for line in (out / "sessions.jsonl").read_text().splitlines()]
    return lines[-1]["ended_at"] - lines[0]["started_at"]


def run(flags: list[str], out: pathlib.Path) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "mjx_imagine.trials", *flags, "--out", str(out)],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"ray_overhead: {' '.join(flags)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    return {"command_s": wall, "sweep_s": sweep_seconds(out), "records": records(out)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", default="2x2,3x2,4x5")
    ap.add_argument("--terrains", default="flat,spheres")
    ap.add_argument("--algos", default="random,de,pso")
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--length", type=float, default=2.0)
    ap.add_argument("--max-seconds", type=float, default=8.0)
    ap.add_argument("--workers", type=int, default=cpus())
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the rows and versions here")
    args = ap.parse_args(argv)

    import ray

    ray.init(address="local", num_cpus=cpus(), include_dashboard=False, logging_level=logging.ERROR,
             log_to_driver=False)
    address = ray.get_runtime_context().gcs_address
    flags = grid_flags(args)
    ways = {"local": flags, "ray, joined": flags + ["--executor", "ray", "--address", address],
            "ray, started": flags + ["--executor", "ray"]}
    results: dict[str, list[dict]] = {way: [] for way in ways}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for repeat in range(args.repeats):
                for i, (way, way_flags) in enumerate(ways.items()):
                    results[way].append(run(way_flags, pathlib.Path(tmp) / f"{repeat}-{i}"))
                    print(f"repeat {repeat + 1}/{args.repeats} {way}: "
                          f"{results[way][-1]['command_s']:.1f} s", file=sys.stderr, flush=True)
    finally:
        ray.shutdown()

    # The versions line last: it loads JAX, and a process with JAX's threads should not fork the runs.
    header(ray=ray.__version__)
    reference = results["local"][0]["records"]
    runs = len(reference)
    same = all(r["records"] == reference for rs in results.values() for r in rs)
    rows = []
    for way, rs in results.items():
        command = statistics.median(r["command_s"] for r in rs)
        sweep = statistics.median(r["sweep_s"] for r in rs)
        outside = statistics.median(r["command_s"] - r["sweep_s"] for r in rs)
        rows.append({"way": way, "runs": runs, "workers": args.workers, "repeats": args.repeats,
                     "command_s": round(command, 2), "sweep_s": round(sweep, 2),
                     "best_sweep_s": round(min(r["sweep_s"] for r in rs), 2),
                     "outside_s": round(outside, 2), "runs_per_s": round(runs / sweep, 3),
                     "each": [{"command_s": round(r["command_s"], 2), "sweep_s": round(r["sweep_s"], 2)}
                              for r in rs]})
    base = rows[0]
    print(f"\n{runs} cpu runs ({args.configs} on {args.terrains}, {args.algos}, {args.trials} trials, "
          f"{args.length} m, cap {args.max_seconds:g} s), {args.workers} workers, median of "
          f"{args.repeats}\n")
    print("| executor | command wall s | sweep wall s (best) | outside the sweep s | runs/s (sweep) | "
          "command vs local | sweep vs local (best) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        r["command_vs_local"] = round(r["command_s"] / base["command_s"] - 1, 3)
        r["sweep_vs_local"] = round(r["sweep_s"] / base["sweep_s"] - 1, 3)
        r["best_sweep_vs_local"] = round(r["best_sweep_s"] / base["best_sweep_s"] - 1, 3)
        print(f"| {r['way']} | {r['command_s']:.1f} | {r['sweep_s']:.1f} ({r['best_sweep_s']:.1f}) | "
              f"{r['outside_s']:.1f} | {r['runs_per_s']:.2f} | {r['command_vs_local']:+.0%} | "
              f"{r['sweep_vs_local']:+.0%} ({r['best_sweep_vs_local']:+.0%}) |")
    print(f"\nsame trials.jsonl records (wall clocks aside) on every way: {'yes' if same else 'NO'}")
    if args.json:
        write_json(args.json, {"versions": versions(ray=ray.__version__), "args": vars(args), "rows": rows,
                               "same_records": same})
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
