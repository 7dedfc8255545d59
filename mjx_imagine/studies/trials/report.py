"""A sweep's report, rewritten from its trials.jsonl: table.md and table.csv (the Table I analogue),
stats.json, the figures, and report.md, which says in plain words what the runs say about each of the
paper's conclusions."""

from __future__ import annotations

import csv
import io
import pathlib

from mjx_imagine.io import line_numbers, write_json, write_text
from mjx_imagine.studies.trials.figures import boxplots, fig5
from mjx_imagine.studies.trials.grid import ALPHA, PAPER_P, PAPER_SKEW
from mjx_imagine.studies.trials.stats import TABLE_FIELDS, Grid, fmt, hms, load_grid, statistics, table_rows
from mjx_imagine.studies.trials.store import sessions_summary, spec_damage


def write_tables(out: pathlib.Path, table: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TABLE_FIELDS, lineterminator="\n")
    w.writeheader()
    for row in table:
        w.writerow({k: ("" if row[k] is None else row[k]) for k in TABLE_FIELDS})
    write_text(out / "table.csv", buf.getvalue())
    write_text(out / "table.md", "# Table I analogue\n\n" + table_markdown(table) + "\n" + TABLE_NOTE)


TABLE_NOTE = ("\nMeans, medians and std over finished runs; 'at cap' counts an unfinished run at the "
              "time cap (a lower bound on its time); wall seconds over all runs; p: one-sided "
              "Mann-Whitney U (H1: this search is faster than random in this cell, unfinished at the "
              "cap). Paper: Table I's mean of 10 trials.\n")


def table_markdown(table: list[dict]) -> str:
    head = ("| g x p | terrain | search | finished | mean real s | median | std | mean at cap | "
            "mean wall s | stuck | paper mean s | p vs random |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in table:
        lines.append(
            f"| {r['config']} | {r['terrain']} | {r['algo']} | {r['finished']}/{r['runs']} | "
            f"{fmt(r['mean_real_seconds'])} | {fmt(r['median_real_seconds'])} | "
            f"{fmt(r['std_real_seconds'])} | {fmt(r['mean_real_seconds_at_cap'])} | "
            f"{fmt(r['mean_wall_seconds'], '.1f')} | {fmt(r['mean_stuck_events'], '.1f')} | "
            f"{fmt(r['paper_mean_real_seconds'])} | {fmt(r['p_vs_random'], '.3f')} |")
    return "\n".join(lines) + "\n"


def _verdicts(grid: Grid, table: list[dict], stats: dict) -> list[str]:
    """Plain words on the paper's conclusions, decided from the numbers."""
    import numpy as np

    says = []
    primary = stats["u_tests"]["unfinished_at_cap"]
    finished_only = stats["u_tests"]["finished_only"]
    if primary:
        parts, rejected, reverse = [], [], []
        for a, t in primary.items():
            if t["p"] is None:
                continue
            parts.append(f"random vs {a}: p = {t['p']:.3g} (finished only "
                         f"{fmt(finished_only[a]['p'], '.3g')}; paper {PAPER_P.get(a, '-')})")
            if t["p"] < ALPHA:
                rejected.append(a)
            if t["p_random_faster"] is not None and t["p_random_faster"] < ALPHA:
                reverse.append(f"{a} (p = {t['p_random_faster']:.3g})")
        if parts:
            if not rejected:
                verdict = ("**Supported.** H0 is not rejected at 0.05: neither CI search finished "
                           "significantly faster than uniform random search")
            elif len(rejected) == len(parts):
                verdict = ("**Not supported.** H0 is rejected at 0.05: every CI search finished "
                           "significantly faster than uniform random search")
            else:
                verdict = (f"**Partly supported.** H0 is rejected for {', '.join(rejected)} but not "
                           f"for the other search")
            says.append(f"*Uniform random search is as good as DE and PSO* (the paper's H0, one-sided "
                        f"Mann-Whitney U over pooled completion times). {verdict}: "
                        + "; ".join(parts) + "."
                        + (f" In the opposite direction random was significantly faster than "
                           f"{', '.join(reverse)}." if reverse else "")
                        + "".join(
                            f" Restricted to the cells the paper ran (finished runs only), H0 "
                            f"{'is' if t['p'] < ALPHA else 'is not'} rejected for {a} "
                            f"(p = {t['p']:.3g})."
                            for a, t in stats["u_tests"]["paper_cells_finished_only"].items()
                            if t["p"] is not None and (t["p"] < ALPHA) != (a in rejected))
                        + (" A test that does not reject H0 does not show the searches equal; "
                           "pooling cells of very different difficulty, as the paper did, also "
                           "costs the test power (see the paired test below)." if not rejected else ""))
        paired = stats["supplements"]["paired_wilcoxon_same_terrain_file"]
        pp = [f"{a}: p = {t['p']:.3g} over {t['pairs']} pairs" for a, t in paired.items()
              if t["p"] is not None]
        if pp:
            says.append("A stricter check the paper did not make: the Wilcoxon signed-rank test on "
                        "runs paired by config, terrain and trial (the same terrain file), H1: the CI "
                        "search is faster: " + "; ".join(pp) + ".")
    skews = {a: d["skew"] for a, d in stats["completion_times"].items() if d["skew"] is not None}
    if skews:
        pos = all(s > 0 for s in skews.values())
        says.append(f"*Completion times are positively skewed* (paper: 2.13 / 2.16 / 3.77). "
                    f"{'**Supported**' if pos else '**Not supported**'}: skew "
                    + ", ".join(f"{a} {s:.2f}" for a, s in skews.items()) + ".")
    # Does a larger search (g x p) reach the finish faster? Compare configs on the cells all have.
    score = {(r["config"], r["terrain"], r["algo"]): r["mean_real_seconds_at_cap"] for r in table}
    if len(grid.configs) > 1:
        common = [(t, a) for t in grid.terrains for a in grid.algos
                  if all((c, t, a) in score for c in grid.configs)]
        if common:
            means = {c: float(np.mean([score[(c, t, a)] for t, a in common])) for c in grid.configs}
            size = {c: int(c.split("x")[0]) * int(c.split("x")[1]) for c in grid.configs}
            ranked = sorted(grid.configs, key=lambda c: means[c])
            biggest, smallest = max(grid.configs, key=size.get), min(grid.configs, key=size.get)
            monotonic = ranked == sorted(grid.configs, key=lambda c: -size[c])
            if means[biggest] < means[smallest] and monotonic:
                verdict = "**Supported**: the more imagined robots per move, the faster"
            elif means[biggest] < means[smallest]:
                verdict = (f"**Partly supported**: the largest search ({biggest}) beats the smallest "
                           f"({smallest}), but the order is not monotonic in g x p")
            else:
                verdict = (f"**Not supported**: the largest search ({biggest}) is not faster than the "
                           f"smallest ({smallest})")
            says.append(
                f"*More generations and a larger population give faster locomotion.* {verdict}. "
                f"Mean real seconds (unfinished at the cap) over the {len(common)} terrain x search "
                f"cells every config has, fastest first: "
                + ", ".join(f"{c} ({size[c]} imagined robot-seconds per move) {means[c]:.1f}"
                            for c in ranked) + ".")
    if "random" in grid.algos and len(grid.algos) > 1:
        wins, cells = 0, 0
        for c in grid.configs:
            for t in grid.terrains:
                s = {a: score.get((c, t, a)) for a in grid.algos}
                if any(v is None for v in s.values()):
                    continue
                cells += 1
                wins += s["random"] <= min(s.values())
        if cells:
            share = wins / cells
            says.append(
                f"*Random gives a better result than DE or PSO in a majority of cases* (Sect. V-C). "
                f"{'**Supported**' if share > 0.5 else '**Not supported**'}: random has the lowest "
                f"mean time (unfinished at the cap) in {wins} of {cells} config x terrain cells "
                f"(chance: 1 in {len(grid.algos)}).")
    finished = stats["finished"]
    if grid.rows:
        says.append(f"*A robot that imagines its moves in a physics replica reaches the finish line.* "
                    f"{finished} of {len(grid.rows)} runs finished within {fmt(grid.cap, '.0f')} real s "
                    f"(success by search: " + ", ".join(
                        f"{a} {d['success_rate']:.0%}" for a, d in stats["completion_times"].items()
                        if d["success_rate"] is not None) + ").")
    terr = {t: [r["mean_real_seconds_at_cap"] for r in table if r["terrain"] == t] for t in grid.terrains}
    terr = {t: float(np.mean(v)) for t, v in terr.items() if v}
    if "flat" in terr and len(terr) > 1:
        says.append("*Obstacles make the course harder (flat fastest, rectangles and the alternator "
                    "slowest in the paper).* Mean time by terrain (unfinished at the cap): "
                    + ", ".join(f"{t} {v:.1f} s" for t, v in sorted(terr.items(), key=lambda kv: kv[1]))
                    + ".")
    return says


def report(out) -> list[pathlib.Path]:
    """Writes table.md, table.csv, stats.json, fig5_pdf.png, boxplots.png and report.md in OUT."""
    out = pathlib.Path(out)
    grid, spec, info = load_grid(out)
    table = table_rows(grid)
    stats = statistics(grid)
    stats["read"] = info
    write_tables(out, table)
    write_json(out / "stats.json", stats)
    fig5(grid, stats, out / "fig5_pdf.png")
    boxplots(grid, out / "boxplots.png")
    write_text(out / "report.md", report_markdown(out, grid, spec, table, stats))
    return [out / n for n in ("table.md", "table.csv", "stats.json", "fig5_pdf.png", "boxplots.png",
                              "report.md")]


def report_markdown(out, grid: Grid, spec: dict, table, stats) -> str:
    sess = sessions_summary(out, grid.rows)
    planned = (len(spec.get("configs", [])) * len(spec.get("terrains", [])) * len(spec.get("algos", []))
               * spec.get("trials", 0)) if spec else None
    last = sess["last"] or {}
    m = last.get("machine", {})
    backends = sorted({r.get("backend", "?") for r in grid.rows})
    devices = sorted({r.get("device", "?") for r in grid.rows})
    L = ["# The paper's trials, rerun in MuJoCo", ""]
    if spec.get("command"):
        L += [f"Command: `{spec['command']}`", ""]
    damage = spec_damage(pathlib.Path(out))
    if damage:
        L += [f"**{damage}**: the grid and the trial count come from trials.jsonl alone, and how "
              f"many runs the sweep planned is not known.", ""]
    L += [
        f"- Grid: configs {', '.join(grid.configs)}; terrains {', '.join(grid.terrains)}; searches "
        f"{', '.join(grid.algos)}; {grid.trials} trials (terrain and planner seed of trial i: "
        f"{spec.get('seed', 0)} + i). Course length: "
        f"{', '.join(sorted({str(r.get('course_length')) for r in grid.rows})) or '-'} m. "
        f"Time cap: {fmt(grid.cap, '.0f')} real s.",
        f"- Runs recorded: {len(grid.rows)}" + (f" of {planned}" if planned else "")
        + (" (complete)." if planned and len(grid.rows) >= planned else
           " (**partial**: the sweep has not finished; rerun its command to resume)." if planned else "."),
        f"- Machine: {m.get('cpu', '?')}, {m.get('cpu_count', '?')} cores, {m.get('platform', '?')}; "
        f"python {m.get('python', '?')}, mujoco {m.get('mujoco', '?')}, jax {m.get('jax', '?')} "
        f"({m.get('jax_backend', '?')}).",
        f"- Backend: {', '.join(backends)} (imagination on {', '.join(devices)}); workers: "
        f"{', '.join(map(str, sess['workers'])) or '-'}.",
        f"- Wall time of the sweep: {hms(sess['wall_seconds'])} over {sess['sessions']} session(s) "
        f"(sum of the runs' own wall times: {hms(sess['run_wall_seconds'])})"
        + (f"; mean 1-minute load average when a run ended: {sess['load_average']:.1f} on "
           f"{m.get('cpu_count', '?')} cores (other work shared the machine)"
           if sess["load_average"] and m.get("cpu_count") and sess["load_average"] > m["cpu_count"]
           else "") + ".",
        "",
        "Our robot, course (8 m by default) and physics differ from the paper's PyMunk world, so "
        "absolute seconds are not comparable; the orderings and the tests are.",
        "",
        "## What the runs say about the paper's conclusions", "",
    ]
    if planned and len(grid.rows) < planned:
        L += [f"**Preliminary**: from {len(grid.rows)} of the grid's {planned} runs (the sweep runs "
              f"trial by trial, so these are whole trials across the grid plus part of the next). "
              f"`python -m mjx_imagine.trials report {out}` rewrites this page from the runs recorded "
              f"so far.", ""]
    L += [f"{i}. {s}" for i, s in enumerate(_verdicts(grid, table, stats), 1)] + [""]
    L += ["## Table I analogue (`table.md`, `table.csv`)", "", table_markdown(table), TABLE_NOTE]
    L += ["## The paper's tests (`stats.json`)", "",
          "One-sided Mann-Whitney U, `scipy.stats.mannwhitneyu(random, other, alternative='greater')` "
          "over completion times pooled across the grid (H1: the CI search's times are lower).", "",
          "| test | ours: unfinished at cap | ours: finished only | ours: paper's cells only | paper |",
          "|---|---|---|---|---|"]
    u = stats["u_tests"]
    for a in [a for a in grid.algos if a != "random"]:
        t, f, pc = u["unfinished_at_cap"].get(a, {}), u["finished_only"].get(a, {}), \
            u["paper_cells_finished_only"].get(a, {})
        L.append(f"| random vs {a} | p = {fmt(t.get('p'), '.3g')} (n {t.get('n_random')} vs "
                 f"{t.get('n_other')}) | p = {fmt(f.get('p'), '.3g')} (n {f.get('n_random')} vs "
                 f"{f.get('n_other')}) | p = {fmt(pc.get('p'), '.3g')} | p = {PAPER_P.get(a, '-')} |")
    by_t = stats["supplements"]["u_tests_by_terrain_at_cap"]
    others = [a for a in grid.algos if a != "random"]
    if others and by_t:
        L += ["", "The same test within each terrain (pooled over configs, unfinished at the cap):", "",
              "| terrain | " + " | ".join(f"random vs {a}" for a in others) + " |",
              "|---|" + "---|" * len(others)]
        for t, tests in by_t.items():
            L.append(f"| {t} | " + " | ".join(
                f"p = {fmt(tests.get(a, {}).get('p'), '.3g')}" for a in others) + " |")
    L += ["", "| search | runs | finished | mean s | median s | skew (ours) | skew (paper) |",
          "|---|---|---|---|---|---|---|"]
    for a, d in stats["completion_times"].items():
        L.append(f"| {a} | {d['runs']} | {d['n']} | {fmt(d['mean'])} | {fmt(d['median'])} | "
                 f"{fmt(d['skew'])} | {PAPER_SKEW.get(a, '-')} |")
    L += ["", "Skew: `scipy.stats.skew` (biased estimator, scipy's default) of finished runs' times.",
          "", "**Unfinished runs** (time cap) are never counted as finished: they lower the success "
          "rate and are left out of the means, medians, skews and densities. In the primary U test "
          "they enter at the cap as censored values (their rank above every finished time is exact, "
          "as the cap is common); the finished-only test excludes them.", "",
          "## Figures", "",
          "| Fig. 5 analogue: density of completion times | Completion times per terrain |",
          "|---|---|", "| ![fig5](fig5_pdf.png) | ![boxplots](boxplots.png) |", ""]
    if stats.get("read", {}).get("duplicates") or stats.get("read", {}).get("unreadable"):
        L += [f"Reading trials.jsonl skipped {stats['read']['duplicates']} duplicate and "
              f"{stats['read']['unreadable']} unreadable line(s)"
              + (f" (damaged: line {line_numbers(stats['read']['unreadable_lines'])})"
                 if stats["read"].get("unreadable_lines") else "") + ".", ""]
    return "\n".join(L)
