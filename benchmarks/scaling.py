"""Population scaling study: what a larger imagination buys in real seconds to the finish.

    python benchmarks/scaling.py --populations 30,256,4096,16384 --terrains rectangles,alternator \
        --trials 3 -g 2 --backend mjx --out results/scaling

Runs the planner for every (terrain, p, trial) with small g, appends one JSON line per finished run
to OUT/runs.jsonl, then writes OUT/table.md and OUT/scaling.png: real seconds to the finish and wall
seconds per planning cycle against p. A rerun resumes; runs in OUT of other settings (another -g,
search, backend, time cap or imagination physics) are refused rather than mixed in. Each trial's
terrain is generated from its seed, so every p meets the same courses.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import sys
import time

from _common import compile_seconds, csv, timed

import mjx_imagine as mi
from mjx_imagine.config import describe


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--populations", type=csv(int), default=[30, 256, 4096, 16384])
    ap.add_argument("--terrains", type=csv(str), default=["rectangles", "alternator"])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("-g", "--generations", type=int, default=2)
    ap.add_argument("--algo", default="random")
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--max-seconds", type=float, default=200.0)
    ap.add_argument("--out", default="results/scaling")
    args = ap.parse_args(argv)

    import jax

    from mjx_imagine.imagination import imagine, window

    try:
        backend = imagine.resolve_backend(args.backend)
    except ValueError as e:  # an unknown backend, or warp without warp-lang
        ap.exit(2, f"scaling: {e}\n")
    # What every run in OUT shares (as JSON gives it back), so that a resumed study stays one study.
    settings = json.loads(json.dumps({"generations": args.generations, "algo": args.algo,
                                      "backend": backend, "max_seconds": args.max_seconds,
                                      "physics": describe(mi.IMAGINED)}))
    out = pathlib.Path(args.out)
    log = out / "runs.jsonl"
    done = set()
    if log.exists():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
                key = (r["terrain_kind"], r["population"], r["trial"])
            except (json.JSONDecodeError, KeyError, TypeError):
                continue  # a line cut by an interrupted run
            differ = [k for k in settings if r.get(k) != settings[k]]
            if differ:
                ap.exit(2, f"scaling: {log} holds runs of other settings ({', '.join(differ)} differ); "
                           "give another --out\n")
            done.add(key)
    out.mkdir(parents=True, exist_ok=True)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}", file=sys.stderr)
    for kind in args.terrains:
        for p in args.populations:
            im, compile_s = None, None
            for trial in range(args.trials):
                if (kind, p, trial) in done:
                    continue
                t = mi.generate_terrain(kind, trial)
                # one slot layout for the kind, so the p's program compiles once for all trials
                if im is not None and im.window is not None:
                    im.retarget(t)
                else:
                    im = mi.Imagination(t, backend=backend,
                                        slots=window.SLOTS.get(kind) if backend != "cpu" else None)
                cfg = mi.PlanConfig(algo=args.algo, generations=args.generations, population=p,
                                    seed=trial, backend=im.backend, max_seconds=args.max_seconds)
                if compile_s is None:
                    compile_s = warm_up(im, cfg)
                t0 = time.perf_counter()
                rec = mi.run_episode(t, cfg, imagination=im)
                planned = [m for m in rec["moves"] if m["kind"] == "plan"]
                row = {"terrain_kind": kind, "population": p, "trial": trial, **settings,
                       "device": rec["device"], "finished": rec["finished"],
                       "real_seconds": rec["real_seconds"], "wall_seconds": time.perf_counter() - t0,
                       "cycle_wall_seconds": rec["planning_wall_seconds"] / max(1, len(planned)),
                       "stuck_events": rec["stuck_events"], "compile_seconds": compile_s}
                with open(log, "a") as f:
                    f.write(json.dumps(row) + "\n")
                    f.flush()
                    os.fsync(f.fileno())
                print(json.dumps(row), file=sys.stderr, flush=True)
    report(out, log)


def warm_up(im, cfg) -> float:
    """Compiles the planning cycle for this imagination and p (two calls: first minus second), so
    that the episodes' wall seconds per cycle exclude compilation."""
    import jax

    state = mi.capture(mi.start(im.model))
    keys = iter([jax.random.key(0), jax.random.key(1)])
    first, wall, _ = timed(lambda: mi.plan_cycle(im, state, next(keys), cfg.algo, cfg.generations,
                                                 cfg.population), 1)
    return compile_seconds(first, wall)


def cycle_wall(rows) -> float:
    """Mean wall seconds per cycle, over the runs timed without compilation when there are any."""
    warm = [r for r in rows if not r.get("includes_compile")] or rows
    return statistics.mean(r["cycle_wall_seconds"] for r in warm)


def report(out, log):
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    cells = {}
    for r in rows:
        cells.setdefault((r["terrain_kind"], r["population"]), []).append(r)
    lines = ["| terrain | p | runs | finished | mean real s (finished) | median real s | "
             "wall s per cycle | device |", "|---|---|---|---|---|---|---|---|"]
    for (kind, p), rs in sorted(cells.items()):
        fin = [r["real_seconds"] for r in rs if r["finished"]]
        lines.append(f"| {kind} | {p} | {len(rs)} | {len(fin)} | "
                     f"{statistics.mean(fin) if fin else float('nan'):.1f} | "
                     f"{statistics.median(fin) if fin else float('nan'):.1f} | "
                     f"{cycle_wall(rs):.3f} | {rs[0]['device']} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for kind in sorted({k for k, _ in cells}):
        ps = sorted(p for k, p in cells if k == kind)
        real = [statistics.median([r["real_seconds"] for r in cells[(kind, p)]]) for p in ps]
        wall = [cycle_wall(cells[(kind, p)]) for p in ps]
        a.plot(ps, real, "o-", label=kind)
        b.plot(ps, wall, "o-", label=kind)
    for ax, title in ((a, "median real seconds to the finish (cap counts as cap)"),
                      (b, "wall seconds per planning cycle")):
        ax.set_xscale("log")
        ax.set_xlabel("population p")
        ax.set_title(title, fontsize=9)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)


if __name__ == "__main__":
    main()
