"""Does a memory of favourite motions (and a warm start) get the robot to the finish line sooner?

    python benchmarks/memory_study.py --out results/memory
    python benchmarks/memory_study.py --out results/memory --trials 5      # resumes, adds trials
    python benchmarks/memory_study.py --out results/memory --table-only    # rebuild table.md

Runs the planner on the paper's small configs (Sect. V-A, V-B: g = 4, p = 5 and g = 30, p = 5) on flat,
rectangles, spheres and alternator with random, DE and PSO, in four variants:

    none          the paper's searches as published
    memory        --memory K: the K best real moves seeded into every cycle's first generation
    warm          --warm-start: the previous cycle's winner (DE/PSO: its population) seeded
    memory+warm   both (memory first, then the warm start, cut to p)

Trial t uses terrain.generate(kind, seed=t) and planner seed t for every variant, so the variants of
one trial meet the identical terrain and the comparison is paired. Each finished run is appended to
OUT/runs.jsonl as it completes (a rerun skips what is there); OUT/table.md is rewritten after every
run. Real seconds of a run that hit the cap count as the cap (a lower bound on its true time), and the
table says how many finished. cpu backend; progress on stderr.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
import pathlib
import platform
import sys
import time

import numpy as np
from _common import csv

import mjx_imagine as mi
from mjx_imagine.io import write_text

TERRAINS = ("flat", "rectangles", "spheres", "alternator")
ALGOS = ("random", "de", "pso")
CONFIGS = ((4, 5), (30, 5))  # (g, p), the paper's two smallest configs (Sect. V-A and V-B)
VARIANTS = {"none": (False, False), "memory": (True, False), "warm": (False, True),
            "memory+warm": (True, True)}


def _config(text):
    g, p = text.lower().split("x")
    return int(g), int(p)


def label(g: int, p: int) -> str:
    return f"g={g}, p={p}"


def key_of(row) -> tuple:
    return (row["terrain"], row["trial"], row["algo"], row["generations"], row["population"],
            row["variant"], row["memory_k"], row["max_seconds"])


# ------------------------------------------------------------------------------------------------
# One run (in a worker process)

_IMAGINATIONS: dict = {}
_WARM: set = set()


def run_one(job: dict) -> dict:
    """Plans one episode; returns the study's row."""
    t = mi.generate_terrain(job["terrain"], job["trial"])
    im = _IMAGINATIONS.get((job["terrain"], job["trial"]))
    if im is None:
        im = _IMAGINATIONS[(job["terrain"], job["trial"])] = mi.Imagination(
            t, backend="cpu", nthread=job["threads"])
    cycle = (job["algo"], job["generations"], job["population"])
    if cycle not in _WARM:
        # Compile this (search, g, p) once per worker before timing anything, seeded and unseeded.
        import jax

        state = mi.capture(mi.start(im.model))
        for seeds in (None, np.zeros((1, 4))):
            mi.plan_cycle(im, state, jax.random.key(0), *cycle, seeds=seeds)
        _WARM.add(cycle)
    use_memory, warm = VARIANTS[job["variant"]]
    config = mi.PlanConfig(algo=job["algo"], generations=job["generations"],
                           population=job["population"], seed=job["trial"], backend="cpu",
                           max_seconds=job["max_seconds"],
                           memory=job["memory_k"] if use_memory else 0, warm_start=warm)
    rec = mi.run_episode(t, config, imagination=im)
    plans = [m for m in rec["moves"] if m["kind"] == "plan"]
    seen, reused = set(), 0
    for m in plans:
        r = tuple(m["rates"])
        reused += r in seen
        seen.add(r)
    memory = rec.get("memory")
    return {k: job[k] for k in ("terrain", "trial", "algo", "generations", "population", "variant",
                                "memory_k", "max_seconds")} | {
        "finished": rec["finished"],
        "real_seconds": rec["real_seconds"],
        "wall_seconds": round(rec["wall_seconds"], 3),
        "planning_wall_seconds": round(rec["planning_wall_seconds"], 3),
        "moves": len(rec["moves"]),
        "planned_moves": len(plans),
        "stuck_events": rec["stuck_events"],
        # planned moves that re-executed rates already executed earlier in the run (memory at work)
        "reused_moves": reused,
        "mean_real_dx": float(np.mean([m["real_dx"] for m in plans])) if plans else None,
        "memory_best_dx": memory["entries"][0]["real_dx"] if memory and memory["entries"] else None,
        "final_x": rec["moves"][-1]["x"] if rec["moves"] else None,
    }


# ------------------------------------------------------------------------------------------------
# The table


def load_rows(path: pathlib.Path) -> list[dict]:
    rows = {}
    if path.exists():
        for line in path.read_text().splitlines():
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut short by an interrupted run; it is redone
            rows[key_of(row)] = row
    return list(rows.values())


def _wilcoxon(diffs):
    """Two-sided Wilcoxon signed-rank p-value of paired differences (None when undefined)."""
    diffs = [d for d in diffs if d != 0]
    if len(diffs) < 5:
        return None
    from scipy import stats

    return float(stats.wilcoxon(diffs).pvalue)


def _breakdown(by: dict, variants, what: str, group, order) -> list[str]:
    """Mean paired change vs none, per group of rows (per search, terrain or config)."""
    if "none" not in variants or len(variants) < 2:
        return []
    others = [v for v in variants if v != "none"]
    diffs: dict = {}
    for k, cell in by.items():
        trials = set.intersection(*(set(cell.get(v, {})) for v in variants))
        for t in trials:
            base = cell["none"][t]["real_seconds"]
            for v in others:
                diffs.setdefault(group(k), {}).setdefault(v, []).append(
                    (cell[v][t]["real_seconds"] - base, base))
    groups = [g for g in (order or sorted(diffs)) if g in diffs]
    lines = ["", f"Mean paired change in real seconds vs none, per {what} (faster/slower runs):", "",
             f"| {what} | runs | " + " | ".join(others) + " |",
             "| --- | --- | " + " | ".join("---" for _ in others) + " |"]
    for g in groups:
        parts = []
        for v in others:
            d = np.array([x for x, _ in diffs[g][v]])
            base = np.mean([b for _, b in diffs[g][v]])
            parts.append(f"{d.mean():+.1f} s ({100 * d.mean() / base:+.0f}%, "
                         f"{int(np.sum(d < 0))}/{int(np.sum(d > 0))})")
        lines.append(f"| {g} | {len(diffs[g][others[0]])} | " + " | ".join(parts) + " |")
    return lines


def table(rows: list[dict], variants, meta: dict) -> str:
    if not rows:
        return "# Memory study\n\nNo runs yet.\n"
    by = {}
    for r in rows:
        by.setdefault((r["generations"], r["population"], r["terrain"], r["algo"]), {}) \
          .setdefault(r["variant"], {})[r["trial"]] = r
    variants = [v for v in variants if any(r["variant"] == v for r in rows)]
    out = ["# Memory study: real seconds to the finish line", "",
           f"Memory K = {meta['memory_k']}; time cap {meta['max_seconds']:g} real s (a run that hit "
           "it counts as the cap: means are then lower bounds). Cells: mean real seconds over the "
           "trials that every variant of the row has completed (paired), then finished/trials. "
           f"cpu backend; {meta['device']}.", ""]
    pooled = {v: [] for v in variants}  # paired lists over (config, terrain, algo, trial)
    pooled_finished = {v: 0 for v in variants}
    for (g, p) in sorted({k[:2] for k in by}):
        out += [f"## {label(g, p)}", "",
                "| terrain | search | trials | " + " | ".join(variants) + " |",
                "| --- | --- | --- | " + " | ".join("---" for _ in variants) + " |"]
        for terrain in [t for t in TERRAINS if (g, p, t) in {k[:3] for k in by}] + \
                sorted({k[2] for k in by if k[:2] == (g, p)} - set(TERRAINS)):
            for algo in [a for a in ALGOS if (g, p, terrain, a) in by]:
                cell = by[(g, p, terrain, algo)]
                trials = sorted(set.intersection(*(set(cell.get(v, {})) for v in variants)))
                if not trials:
                    continue
                parts = []
                for v in variants:
                    rs = [cell[v][t] for t in trials]
                    secs = [r["real_seconds"] for r in rs]
                    pooled[v].extend(secs)
                    fin = sum(r["finished"] for r in rs)
                    pooled_finished[v] += fin
                    parts.append(f"{np.mean(secs):.1f} ({fin}/{len(rs)})")
                out.append(f"| {terrain} | {algo} | {len(trials)} | " + " | ".join(parts) + " |")
        out.append("")
    n = len(pooled[variants[0]])
    out += ["## All rows pooled (paired runs)", "",
            "| variant | runs | finished | mean real s | median real s | mean change vs none | "
            "faster / slower than none | Wilcoxon p vs none |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    base = np.array(pooled.get("none", []))
    for v in variants:
        x = np.array(pooled[v])
        if base.size == x.size and base.size and v != "none":
            d = x - base
            change = f"{d.mean():+.1f} s ({100 * d.mean() / base.mean():+.0f}%)"
            wl = f"{int(np.sum(d < 0))} / {int(np.sum(d > 0))}"
            pv = _wilcoxon(d.tolist())
            pv = "n/a" if pv is None else f"{pv:.3f}"
        else:
            change, wl, pv = "", "", ""
        out.append(f"| {v} | {x.size} | {pooled_finished[v]}/{x.size} | {x.mean():.1f} | "
                   f"{np.median(x):.1f} | {change} | {wl} | {pv} |")
    out += _breakdown(by, variants, "search", lambda k: k[3], ALGOS)
    out += _breakdown(by, variants, "terrain", lambda k: k[2], TERRAINS)
    out += _breakdown(by, variants, "config", lambda k: label(*k[:2]), None)
    mech: dict = {}
    for r in rows:
        m = mech.setdefault((r["generations"], r["population"], r["variant"]), [0, 0, []])
        m[0] += r["reused_moves"]
        m[1] += r["planned_moves"]
        m[2].append(r["stuck_events"])
    out += ["", "How the seeds act: share of planned moves that re-executed rates already executed "
            "earlier in the run, and mean stuck events per run (all runs):", "",
            "| config | " + " | ".join(variants) + " |",
            "| --- | " + " | ".join("---" for _ in variants) + " |"]
    for (g, p) in sorted({k[:2] for k in mech}):
        out.append(f"| {label(g, p)} | " + " | ".join(
            f"{mech[(g, p, v)][0] / max(1, mech[(g, p, v)][1]):.0%} reused, "
            f"{np.mean(mech[(g, p, v)][2]):.1f} stuck" for v in variants if (g, p, v) in mech) + " |")
    walls = {}
    for r in rows:
        if r["planned_moves"]:
            walls.setdefault((r["generations"], r["population"], r["variant"]), []).append(
                r["planning_wall_seconds"] / r["planned_moves"])
    out += ["", f"{n} paired runs per variant. Planning wall seconds per planned move (mean):", ""]
    for (g, p) in sorted({k[:2] for k in walls}):
        out.append(f"- {label(g, p)}: " + ", ".join(
            f"{v} {np.mean(walls[(g, p, v)]):.3f} s" for v in variants if (g, p, v) in walls))
    out.append("")
    return "\n".join(out)


def write_table(out: pathlib.Path, variants, meta: dict) -> None:
    text = table(load_rows(out / "runs.jsonl"), variants, meta)
    write_text(out / "table.md", text)


# ------------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/memory")
    ap.add_argument("--trials", type=int, default=3, help="trials (terrain and planner seeds 0..N-1)")
    ap.add_argument("--first-trial", type=int, default=0)
    ap.add_argument("--terrains", type=csv(str), default=list(TERRAINS))
    ap.add_argument("--algos", type=csv(str), default=list(ALGOS))
    ap.add_argument("--configs", type=csv(_config), default=list(CONFIGS),
                    help="GxP list, e.g. 4x5,30x5 (g generations, p robots)")
    ap.add_argument("--variants", type=csv(str), default=list(VARIANTS))
    ap.add_argument("--memory-k", type=int, default=2, help="favourite motions kept (default 2)")
    ap.add_argument("--max-seconds", type=float, default=200.0, help="time cap in real seconds")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="parallel runs (each imagines on one thread)")
    ap.add_argument("--table-only", action="store_true", help="rebuild table.md from runs.jsonl")
    args = ap.parse_args(argv)
    bad = [v for v in args.variants if v not in VARIANTS]
    if bad:
        ap.error(f"unknown variant {bad[0]!r} (choose from {', '.join(VARIANTS)})")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import jax
    import mujoco

    meta = {"memory_k": args.memory_k, "max_seconds": args.max_seconds,
            "device": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
                      f"{args.workers} parallel runs of one thread; python {platform.python_version()}, "
                      f"jax {jax.__version__}, mujoco {mujoco.__version__}"}
    if args.table_only:
        write_table(out, args.variants, meta)
        print((out / "table.md").read_text())
        return 0

    done = {key_of(r) for r in load_rows(out / "runs.jsonl")}
    jobs = []
    for trial in range(args.first_trial, args.first_trial + args.trials):
        for g, p in args.configs:
            for t in args.terrains:
                for algo in args.algos:
                    for v in args.variants:
                        job = {"terrain": t, "trial": trial, "algo": algo, "generations": g,
                               "population": p, "variant": v, "memory_k": args.memory_k,
                               "max_seconds": args.max_seconds, "threads": 1}
                        if key_of(job) not in done:
                            jobs.append(job)
    print(f"memory study -> {out}: {len(jobs)} runs to do ({len(done)} already done); "
          f"{meta['device']}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")  # JAX is not fork-safe
    with open(out / "runs.jsonl", "a") as log, \
            concurrent.futures.ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
        futures = {pool.submit(run_one, j): j for j in jobs}
        for i, f in enumerate(concurrent.futures.as_completed(futures), 1):
            j = futures[f]
            name = (f"{j['terrain']} {j['algo']} {label(j['generations'], j['population'])} "
                    f"trial {j['trial']} {j['variant']}")
            try:
                row = f.result()
            except Exception as e:  # noqa: BLE001 - one failed run must not end the study
                print(f"[{i}/{len(jobs)}] {name}: FAILED {type(e).__name__}: {e}", file=sys.stderr,
                      flush=True)
                continue
            log.write(json.dumps(row) + "\n")
            log.flush()
            write_table(out, args.variants, meta)
            elapsed = time.perf_counter() - t0
            eta = elapsed / i * (len(jobs) - i)
            verdict = "finished" if row["finished"] else "cap"
            print(f"[{i}/{len(jobs)}] {name}: {verdict} {row['real_seconds']:.1f} real s "
                  f"({row['wall_seconds']:.1f} wall s)  elapsed {elapsed / 60:.1f} min, "
                  f"eta {eta / 60:.1f} min", file=sys.stderr, flush=True)
    write_table(out, args.variants, meta)
    print((out / "table.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
