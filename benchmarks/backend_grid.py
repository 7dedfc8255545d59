"""Whole episodes on two backends: one trials grid run on each, then how often and how fast each
crossed (a two-sided Mann-Whitney U test on the completion times, per terrain and pooled).

    python benchmarks/backend_grid.py --out results/fused-episodes                 # fused against cpu
    python benchmarks/backend_grid.py --backends fused,mjx --trials 5 --out runs/g  # on a GPU

Each backend's sweep is `python -m mjx_imagine.trials` into OUT/<backend>/ (resumable: a rerun goes
on from the runs it holds), the same grid and seeds, so both meet the same courses with the same
planner seeds; only the imagination differs. Writes OUT/compare.json and prints a table. An
imagination that ranks as its reference does finishes as often and as fast: the U test's p stays
above 0.05 and the finished counts agree within a run or two.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

from _common import csv, header, write_json

from mjx_imagine.studies.trials.stats import completion_times, u_test


def sweep(backend: str, args, out: pathlib.Path) -> float:
    """Runs (or resumes) the grid on `backend`; returns its wall seconds."""
    command = [sys.executable, "-m", "mjx_imagine.trials", "--backend", backend,
               "--configs", args.configs, "--terrains", args.terrains, "--algos", args.algos,
               "--trials", str(args.trials), "--max-seconds", str(args.max_seconds),
               "--workers", str(args.workers), "--no-report", "--out", str(out)]
    print(" ".join(command[1:]), file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    subprocess.run(command, check=True)
    return time.perf_counter() - t0


def rows_of(out: pathlib.Path) -> list[dict]:
    return [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines() if line.strip()]


def compare(a: list[dict], b: list[dict], terrain: str | None) -> dict:
    pick = [r for r in a if terrain in (None, r["terrain"])], [r for r in b if terrain in (None, r["terrain"])]
    times = [completion_times(rows, at_cap=True) for rows in pick]
    test = u_test(*times)
    return {"terrain": terrain or "all", "runs": [len(p) for p in pick],
            "finished": [sum(r["finished"] for r in p) for p in pick],
            "mean_real_s": [round(sum(t) / len(t), 2) if t else None for t in times],
            "p_two_sided": test["p_two_sided"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--backends", type=csv(str), default=["fused", "cpu"], help="the two backends (default fused,cpu)")
    p.add_argument("--configs", default="4x5,2x30", help="trials' --configs (default 4x5,2x30)")
    p.add_argument("--terrains", default="flat,rectangles,spheres,alternator")
    p.add_argument("--algos", default="random,pso")
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--max-seconds", type=float, default=60.0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if len(args.backends) != 2:
        p.error("--backends takes two backends")
    out = pathlib.Path(args.out)
    device = header(backends=",".join(args.backends))
    walls = {b: round(sweep(b, args, out / b), 1) for b in args.backends}
    a, b = (rows_of(out / backend) for backend in args.backends)
    terrains = [None] + sorted({r["terrain"] for r in a})
    table = [compare(a, b, t) for t in terrains]
    first, second = args.backends
    print(f"| terrain | runs | finished {first} / {second} | mean real s {first} / {second} "
          f"(unfinished at the cap) | U test p (two-sided) |\n|---|---|---|---|---|")
    for row in table:
        p_value = "-" if row["p_two_sided"] is None else f"{row['p_two_sided']:.3f}"
        print(f"| {row['terrain']} | {row['runs'][0]} | {row['finished'][0]} / {row['finished'][1]} | "
              f"{row['mean_real_s'][0]} / {row['mean_real_s'][1]} | {p_value} |")
    print(f"sweep wall seconds: {walls}")
    write_json(out / "compare.json", {"device": device, "args": vars(args), "sweep_wall_s": walls, "rows": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
