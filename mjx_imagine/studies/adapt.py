"""python -m mjx_imagine.adapt: how much a wrong imagination costs, and how much calibration recovers.

    python -m mjx_imagine.adapt --out results/adaptation
    python -m mjx_imagine.adapt --out DIR --trials 3 --backend cpu --algo random -g 4 -p 32 \\
        --max-seconds 120 --terrain flat --mismatch gravity,friction,viscosity,none

For each mismatch between the real world and the imagination (low gravity, slippery ground, a viscous
medium, and a control without one) and each condition
- matched: the imagination has the real world's knobs (still its cheaper timestep and solver),
- mismatched: the imagination keeps the defaults (gravity 9, traction 2, no viscosity),
- calibrated: mismatched, but it estimates the knobs after every real move (planning/calibrate.py),
it runs a few trials (search seeds) to the finish line and records the real seconds needed and the
prediction error (mean |imagined dx - real dx| of the planned moves). Writes table.md, table.csv,
summary.json and adaptation.png in DIR; each episode's run record goes to DIR/runs/, and a rerun with
the same settings reuses the episodes already there (resumable). Progress on stderr.
The command line is mjx_imagine/cli/adapt.py.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import pathlib
import time

from mjx_imagine.config import IMAGINED, REAL, PlanConfig
from mjx_imagine.io import write_json

# JAX and MuJoCo (imagination/, planning/) are imported by study(), not here: the command's --help
# and its bad flags, which need only this module's names, are answered without them.

# name: (what it stands for, the real world's knobs, the mismatched imagination's knobs)
MISMATCHES = {
    "gravity": ("low gravity", {"gravity": 4.0}, {"gravity": 9.0}),
    "friction": ("slippery ground", {"friction": 0.3}, {"friction": 2.0}),
    "viscosity": ("viscous medium", {"viscosity": 10.0}, {"viscosity": 0.0}),
    "none": ("no mismatch (control)", {}, {}),
}
CONDITIONS = ("matched", "mismatched", "calibrated")


def calibrate_settings() -> dict:
    from mjx_imagine.planning import calibrate

    return json.loads(json.dumps(calibrate.settings()))  # as it reads back from a run file


def conditions_for(mismatch: str) -> tuple[str, ...]:
    """The control has nothing to mismatch: matched and calibrated only."""
    return ("matched", "calibrated") if mismatch == "none" else CONDITIONS


def worlds(mismatch: str, condition: str):
    """(real Physics, imagined Physics, calibrate) of one cell of the study."""
    _, real_knobs, imagined_knobs = MISMATCHES[mismatch]
    real = dataclasses.replace(REAL, **real_knobs)
    if condition == "matched":
        imagined = dataclasses.replace(IMAGINED, **real_knobs)
    else:
        imagined = dataclasses.replace(IMAGINED, **imagined_knobs)
    return real, imagined, condition == "calibrated"


def episode_summary(record: dict) -> dict:
    """What the table needs from one run record."""
    fid = record["fidelity"]
    out = {
        "seed": record["seed"],
        "finished": record["finished"],
        "real_seconds": record["real_seconds"],
        "moves": len(record["moves"]),
        "dx_error": fid["mean_abs_dx_error"],
        "dx_error_second_half": fid["second_half"],
        "wall_seconds": record["wall_seconds"],
        "stuck_events": record["stuck_events"],
    }
    calibrations = [m["calibration"] for m in record["moves"] if "calibration" in m]
    if calibrations:
        out["estimates"] = [[c[k] for k in ("gravity", "friction", "viscosity")] for c in calibrations]
        last = calibrations[-1]
        out["estimate"] = {k: last[k] for k in ("gravity", "friction", "viscosity")}
        out["calibration_wall_seconds"] = sum(c["wall_seconds"] for c in calibrations)
    return out


def _mean(values):
    values = [v for v in values if v is not None and math.isfinite(v)]
    return sum(values) / len(values) if values else None


def _std(values):
    values = [v for v in values if v is not None and math.isfinite(v)]
    if len(values) < 2:
        return 0.0 if values else None
    m = sum(values) / len(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))


def aggregate(results: dict) -> list[dict]:
    """results[(mismatch, condition)] = [episode summaries] -> one row per cell."""
    rows = []
    for (mismatch, condition), eps in results.items():
        row = {
            "mismatch": mismatch,
            "description": MISMATCHES[mismatch][0],
            "condition": condition,
            "trials": len(eps),
            "finished": sum(e["finished"] for e in eps),
            "real_seconds_mean": _mean([e["real_seconds"] for e in eps]),
            "real_seconds_std": _std([e["real_seconds"] for e in eps]),
            "dx_error_mean": _mean([e["dx_error"] for e in eps]),
            "dx_error_second_half_mean": _mean([e["dx_error_second_half"] for e in eps]),
            "wall_seconds_mean": _mean([e["wall_seconds"] for e in eps]),
            "real_seconds": [e["real_seconds"] for e in eps],
            "dx_error": [e["dx_error"] for e in eps],
        }
        estimates = [e["estimate"] for e in eps if "estimate" in e]
        if estimates:
            row["estimate"] = {k: _mean([x[k] for x in estimates]) for k in estimates[0]}
            row["estimates_per_move"] = [e["estimates"] for e in eps if "estimates" in e]
        rows.append(row)
    return rows


def recovery(rows: list[dict]) -> dict:
    """Per mismatch: the share of the real seconds lost to the mismatch that calibration recovers,
    (T_mismatched - T_calibrated) / (T_mismatched - T_matched)."""
    cell = {(r["mismatch"], r["condition"]): r for r in rows}
    out = {}
    for mismatch in dict.fromkeys(r["mismatch"] for r in rows):
        try:
            t_match = cell[(mismatch, "matched")]["real_seconds_mean"]
            t_mis = cell[(mismatch, "mismatched")]["real_seconds_mean"]
            t_cal = cell[(mismatch, "calibrated")]["real_seconds_mean"]
        except KeyError:
            continue
        lost = t_mis - t_match
        out[mismatch] = {"seconds_lost": lost, "seconds_recovered": t_mis - t_cal,
                         "share_recovered": (t_mis - t_cal) / lost if lost > 0 else None}
    return out


def _fmt(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"


def table_md(rows: list[dict], rec: dict, settings: dict) -> str:
    lines = [
        f"# Adaptation study: {settings['terrain']}, {settings['algo']}, g = {settings['generations']}, "
        f"p = {settings['population']}, {settings['trials']} trials, backend {settings['backend']}",
        "",
        "| mismatch | real world | condition | finished | real seconds (mean ± sd) | "
        "prediction error |dx| (m) | 2nd-half error (m) | estimate at the end | wall s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        real = ", ".join(f"{k} {v:g}" for k, v in MISMATCHES[r["mismatch"]][1].items()) or "defaults"
        est = r.get("estimate")
        est_text = (f"g {est['gravity']:.2f}, mu {est['friction']:.2f}, visc {est['viscosity']:.2f}"
                    if est else "")
        lines.append(
            f"| {r['description']} | {real} | {r['condition']} | {r['finished']}/{r['trials']} | "
            f"{_fmt(r['real_seconds_mean'])} ± {_fmt(r['real_seconds_std'])} | "
            f"{_fmt(r['dx_error_mean'], 3)} | {_fmt(r['dx_error_second_half_mean'], 3)} | {est_text} | "
            f"{_fmt(r['wall_seconds_mean'], 1)} |")
    if rec:
        lines += ["", "| mismatch | real seconds lost to it | recovered by calibration | share |",
                  "| --- | --- | --- | --- |"]
        for m, v in rec.items():
            share = "-" if v["share_recovered"] is None else f"{100 * v['share_recovered']:.0f}%"
            lines.append(f"| {MISMATCHES[m][0]} | {v['seconds_lost']:.2f} | "
                         f"{v['seconds_recovered']:.2f} | {share} |")
    lines += ["", "Imagined defaults: gravity 9, traction (friction) 2, viscosity 0; the imagination "
              f"always uses its cheaper timestep ({IMAGINED.timestep:g} s) and "
              f"{IMAGINED.iterations} solver iterations ({IMAGINED.on_mjx.iterations} on MJX), "
              f"the real world {REAL.timestep:g} s and {REAL.iterations}. Unfinished trials count at the time cap "
              f"({settings['max_seconds']:g} s)."]
    return "\n".join(lines) + "\n"


def table_csv(rows: list[dict]) -> str:
    fields = ["mismatch", "condition", "trials", "finished", "real_seconds_mean", "real_seconds_std",
              "dx_error_mean", "dx_error_second_half_mean", "wall_seconds_mean",
              "estimate_gravity", "estimate_friction", "estimate_viscosity"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(fields)
    for r in rows:
        est = r.get("estimate") or {}
        flat = dict(r, **{f"estimate_{k}": v for k, v in est.items()})
        w.writerow(["" if flat.get(f) is None else flat.get(f) for f in fields])
    return buf.getvalue()


SHORT = {"gravity": "low gravity\n(4, imagined 9)", "friction": "slippery ground\n(0.3, imagined 2)",
         "viscosity": "viscous medium\n(10, imagined 0)", "none": "no mismatch\n(control)"}


def figure(rows: list[dict], path: pathlib.Path) -> None:
    """Real seconds and prediction error per cell; how the calibrated estimates approach the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    mismatches = list(dict.fromkeys(r["mismatch"] for r in rows))
    cell = {(r["mismatch"], r["condition"]): r for r in rows}
    colours = {"matched": "#4c9a6a", "mismatched": "#c8553d", "calibrated": "#3d6fc8"}
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    width = 0.26
    for ax, key, title in ((axes[0], "real_seconds", "real seconds to the finish"),
                           (axes[1], "dx_error", "prediction error: mean |imagined dx - real dx| (m)")):
        for j, cond in enumerate(CONDITIONS):
            xs, means = [], []
            for i, m in enumerate(mismatches):
                r = cell.get((m, cond))
                if r is None:
                    continue
                x = i + (j - 1) * width
                vals = [v for v in r[key] if v is not None]
                xs.append(x)
                means.append(_mean(vals) or 0.0)
                ax.scatter([x] * len(vals), vals, s=10, color="k", zorder=3)
            ax.bar(xs, means, width, color=colours[cond], label=cond)
        ax.set_xticks(range(len(mismatches)))
        ax.set_xticklabels([SHORT.get(m, m) for m in mismatches], fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=9)

    ax = axes[2]
    knob_colours = {"gravity": "#8e44ad", "friction": "#d68910", "viscosity": "#1f8a9e"}
    floor = 0.03
    for m in mismatches:
        r = cell.get((m, "calibrated"))
        real = MISMATCHES[m][1]
        if r is None or not real:
            continue
        (knob, truth), = real.items()
        start = MISMATCHES[m][2][knob]
        i = ("gravity", "friction", "viscosity").index(knob)
        for n, trace in enumerate(r.get("estimates_per_move", [])):
            ys = [max(v / truth, floor) for v in [start] + [e[i] for e in trace]]
            ax.plot(range(len(ys)), ys, color=knob_colours[knob], alpha=0.6, lw=1,
                    label=f"{knob} ({MISMATCHES[m][0]})" if n == 0 else None)
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhspan(0.9, 1.1, color="k", alpha=0.08)
    ax.set_yscale("log")
    ax.set_ylim(floor * 0.8, 12)
    ax.set_xlim(0, 20)
    ax.set_xlabel("real moves observed")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_title("calibrated estimate / real value (band: 10%; imagined viscosity 0 at the bottom)",
                 fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle("An imagination that adapts: matched, mismatched and calibrated imagination "
                 "(bars: mean, dots: trials)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def study(terrain, out: pathlib.Path, mismatches=tuple(MISMATCHES), *, trials: int = 3,
          algo: str = "random", generations: int = 4, population: int = 32, seed: int = 0,
          backend: str = "cpu", max_seconds: float = 120.0, say=None) -> dict:
    """Runs `trials` episodes (search seeds seed, seed + 1, ...) in every cell (mismatch, condition)
    on `terrain`, each to the finish line or the time cap, and writes out/runs/*.json (one run
    record per episode; a rerun with the same settings reuses those already there), table.md,
    table.csv, summary.json and adaptation.png. say: a progress line per episode, or None.
    Returns the summary."""
    say = say or (lambda line: None)
    from mjx_imagine.imagination import imagine
    from mjx_imagine.planning.episode import run_episode

    backend = imagine.resolve_backend(backend)
    settings = {"terrain": terrain.name or terrain.kind, "algo": algo, "generations": generations,
                "population": population, "backend": backend, "trials": trials,
                "max_seconds": max_seconds, "seed": seed}
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    cells = [(m, c) for m in mismatches for c in conditions_for(m)]
    total = len(cells) * trials
    results: dict = {}
    wall0, done = time.perf_counter(), 0
    for mismatch, condition in cells:
        real, imagined, calibrate = worlds(mismatch, condition)
        results[(mismatch, condition)] = []
        for trial in range(trials):
            trial_seed = seed + trial
            path = runs / f"{mismatch}-{condition}-trial{trial}.json"
            cell = dict(settings, mismatch=mismatch, condition=condition, trial=trial, seed=trial_seed)
            cell.pop("trials")
            if calibrate:
                cell["calibrator"] = calibrate_settings()
            record = None
            if path.exists():
                try:
                    record = json.loads(path.read_text())
                    if record.get("study") != cell:
                        record = None
                except (OSError, ValueError):
                    record = None
            reused = record is not None
            if record is None:
                config = PlanConfig(
                    algo=algo, generations=generations, population=population,
                    seed=trial_seed, backend=backend, max_seconds=max_seconds,
                    real_physics=real, imagined_physics=imagined, calibrate=calibrate)
                record = run_episode(terrain, config) | {"study": cell}
                write_json(path, record)
            summary = episode_summary(record)
            results[(mismatch, condition)].append(summary)
            done += 1
            est = summary.get("estimate")
            est_text = (f"  estimate g {est['gravity']:.2f} mu {est['friction']:.2f} "
                        f"visc {est['viscosity']:.2f}" if est else "")
            how = "reused" if reused else f"{summary['wall_seconds']:.1f} wall s"
            say(f"[{done:3d}/{total}] {mismatch:9s} {condition:10s} trial {trial}: "
                f"{'finished' if summary['finished'] else 'time cap'} in "
                f"{summary['real_seconds']:6.2f} real s, |dx| error {_fmt(summary['dx_error'], 3)} m"
                f"{est_text}  ({how}, "
                f"{time.perf_counter() - wall0:.0f} s so far)")
    rows = aggregate(results)
    rec = recovery(rows)
    summary = {"settings": settings, "mismatches": {m: {"description": MISMATCHES[m][0],
                                                        "real": MISMATCHES[m][1],
                                                        "imagined": MISMATCHES[m][2]}
                                                    for m in mismatches},
               "rows": rows, "recovery": rec,
               # the episodes' own wall time (reused ones as first run) and this invocation's
               "episode_wall_seconds_total": sum(e["wall_seconds"] for eps in results.values()
                                                 for e in eps),
               "wall_seconds": time.perf_counter() - wall0}
    (out / "table.md").write_text(table_md(rows, rec, settings))
    (out / "table.csv").write_text(table_csv(rows))
    figure(rows, out / "adaptation.png")
    write_json(out / "summary.json", summary)
    return summary
