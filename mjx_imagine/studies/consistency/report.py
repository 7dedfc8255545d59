"""The study's report: plain-words answers to the issue's four questions, written from the numbers,
and summary.md."""

from __future__ import annotations

import pathlib

from mjx_imagine import constants
from mjx_imagine.io import write_text
from mjx_imagine.studies.consistency.runs import PERTURBATION, engine_of, mode_of, runs_in_order
from mjx_imagine.studies.consistency.scene import PX


def _px(v: float) -> str:
    if v == 0:
        return "0 px"
    if abs(v) < 1e-3:
        return f"{v:.1e} px"
    return f"{v:.3g} px"


CORRELATES = {"rate_norm": "larger rates", "limb_contacts": "more limb contacts",
              "angle_travel": "more limb turning"}


def _correlation_words(runs: dict, names: list[str], alpha: float = 0.05) -> str:
    """A sentence naming the significant (Spearman p < alpha) correlates of the dx spread."""
    found, tests = [], 0
    for n in names:
        for k, words in CORRELATES.items():
            c = runs[n]["correlations"][k]
            tests += "spearman_p" in c
            if "spearman_p" in c and c["spearman_p"] < alpha:
                found.append(f"{n}: {'more' if c['spearman_r'] > 0 else 'less'} spread with {words} "
                             f"(Spearman {c['spearman_r']:+.2f}, p {c['spearman_p']:.2g})")
    if not found:
        return (" Across trials, no correlation of the dx spread with the rate magnitude, the limb "
                f"contacts or the limb angles reached p < {alpha:g}.")
    return (" Across trials, the correlations of the dx spread with p < " + f"{alpha:g}: " +
            "; ".join(found) + f" (the others are not; {tests} tests, so about one in twenty "
            "would pass by chance).")


def answers(summary: dict) -> dict:
    """Plain-words answers to the issue's four questions, written from the numbers."""
    runs, out = summary["runs"], {}
    first = [n for n in runs_in_order(runs) if "#" not in n]

    full = [n for n in first if mode_of(n) == "full"]
    if full:
        same = all(runs[n]["trials_identical"] == len(runs[n]["trials"]) for n in full)
        parts = []
        for n in full:
            r = runs[n]
            text = (f"{n}: {r['simulations']} simulations, {r['trials_identical']}/{len(r['trials'])} "
                    "trials bitwise identical over every repeat and frame")
            if r["trials_identical"] < len(r["trials"]):
                text += f" (largest dx max-min {_px(r['max_dx_range_px'])})"
            parts.append(text)
        out["repeatable"] = (
            ("Yes, exactly. " if same else "Not entirely. ") + "With the full integration state restored "
            "(mj_setState with mjSTATE_INTEGRATION: positions, velocities, actuator state, warm start, "
            "controls), the same rates from the same state "
            + ("gave the same motion: " if same else "did not always give the same motion: ")
            + "; ".join(parts) + "."
            + ("" if same or summary["config"].get("jax_backend") in (None, "cpu") else
               " On a GPU, XLA's default kernels may sum in a different order from call to call "
               "(atomics); XLA_FLAGS=--xla_gpu_deterministic_ops=true makes them deterministic."))

    partial = [n for n in first if mode_of(n) == "partial"]
    if partial:
        parts, unchanged, changed = [], [], []
        for n in partial:
            r = runs[n]
            k = len(r["trials"]) - r["trials_identical"]
            if k == 0:
                unchanged.append(n)
                parts.append(f"{n}: no change, every repeat bitwise identical to repeat 0 (the full "
                             "reset's simulation)")
            else:
                changed.append(n)
                parts.append(f"{n}: {k}/{len(r['trials'])} trials vary between repeats, dx std median "
                             f"{_px(r['median_dx_std_px'])} and largest {_px(r['max_dx_std_px'])}, dx "
                             f"max-min up to {_px(r['max_dx_range_px'])}, dy max-min up to "
                             f"{_px(r['max_dy_range_px'])}")
        text = ("Restoring only qpos and qvel into a data object that keeps running leaves the solver's "
                "warm start (qacc_warmstart) from the end of the previous repeat; for this model (no "
                "actuator activation, no plugins) nothing else in MjData carries over from one step to "
                "the next. " + "; ".join(parts) + ".")
        newton = [n for n in unchanged if engine_of(n) in ("cpu", "mjx")]
        if newton:
            text += (" The stale warm start seeds only the first constraint solve of a repeat (each step "
                     "overwrites it), and the Newton solver (" + ", ".join(newton) + ") converges from "
                     "wherever it starts, so that first step, and with it the whole second, came out the "
                     "same to the last bit.")
        float32 = [n for n in changed if engine_of(n) == "mjx"]
        for n in float32:
            r = runs[n]
            text += (f" In float32 ({n}) the Newton solver stops at its tolerance short of the last bit, "
                     f"so the stale warm start did change {len(r['trials']) - r['trials_identical']}/"
                     f"{len(r['trials'])} trials, by at most {_px(r['max_dx_range_px'])} in dx and "
                     f"{_px(r['max_dy_range_px'])} in dy (max-min over the repeats).")
        iterative = [n for n in changed if engine_of(n).endswith("pgs")]
        if iterative:
            worst = max(runs[n]["max_dx_range_px"] for n in iterative)
            text += (" The projected Gauss-Seidel solver (PGS: iterative impulses, like PyMunk's "
                     "Chipmunk) stops short of convergence, so there the stale warm start does change "
                     f"the motion, by at most {_px(worst)} in a second: the mechanism behind the paper's "
                     "inconsistency, far too small here to see.")
        pert = [n for n in first if mode_of(n) == "perturbed" and engine_of(n) == "cpu"]
        if pert:
            p = runs[pert[0]]
            nudge = PERTURBATION * PX
            growth = p["max_dx_std_px"] / nudge
            text += (f" For scale ({pert[0]}): nudging every coordinate by up to {PERTURBATION:g} m "
                     f"({nudge:g} px) spread dx by a median {_px(p['median_dx_std_px'])} and at most "
                     f"{_px(p['max_dx_std_px'])} (std) after one second, "
                     + (f"a growth of at most {growth:.2g} times: these one-second moves do not amplify "
                        "tiny differences much." if growth < 100 else
                        f"a growth of up to {growth:.2g} times: contacts amplify tiny differences."))
        text += _correlation_words(runs, [n for n in first if mode_of(n) != "full"])
        out["partial_reset"] = text

    gap = summary.get("gap")
    if gap:
        text = (f"For identical inputs (same model, start state and rates; repeat 0 of each of "
                f"{len(gap['trials'])} trials), float32 MJX and float64 C MuJoCo end one second apart by a "
                f"median {_px(gap['median_abs_dx_diff_px'])} in dx (mean {_px(gap['mean_abs_dx_diff_px'])}, "
                f"largest {_px(gap['max_abs_dx_diff_px'])}); the chassis positions differ by a median "
                f"{_px(gap['median_position_diff_px_per_frame'][-1])} at the last frame.")
        pert = [n for n in first if mode_of(n) == "perturbed" and engine_of(n) == "cpu"]
        if pert and runs[pert[0]]["median_dx_std_px"] > 0:
            ratio = gap["median_abs_dx_diff_px"] / runs[pert[0]]["median_dx_std_px"]
            if ratio > 10:
                text += (f" That is about {ratio:.2g} times the spread a round-off-sized nudge of the start "
                         "produces, so the gap comes from the engines themselves, most likely float32 "
                         "arithmetic with its looser solver convergence and MJX's own collision routines, "
                         "accumulated step by step (the median position difference is already "
                         f"{_px(gap['median_position_diff_px_per_frame'][1])} after the first 20 ms "
                         "frame and grows steadily, see fig_gap.png), rather than from chaotic growth "
                         "of the first rounding.")
        text += (f" Against the {constants.STUCK_PIXELS:g} px that counts as a move, the imagination "
                 "predicts the real engine's outcome closely.") if gap["median_abs_dx_diff_px"] < 0.1 * \
            constants.STUCK_PIXELS else ""
        out["float32_drift"] = text

    rr = summary.get("gpu_run_to_run")
    gpu_runs = summary.get("gpu_runs") or ([{"device": summary["config"]["device"], "results": rr,
                                             "xla_flags": summary["config"].get("xla_flags", "")}]
                                           if rr else [])
    if gpu_runs:
        texts = []
        for g in gpu_runs:
            parts = [f"{k}: {v['trials_identical']}/{v['trials']} trials bitwise identical between two "
                     f"runs, largest dx difference {_px(v['max_abs_dx_diff_px'])}"
                     for k, v in g["results"].items()]
            flags = f"XLA_FLAGS={g['xla_flags']}" if g.get("xla_flags") else "default XLA flags"
            texts.append(f"On {g['device']} ({flags}"
                         + (f", jax {g['jax']}" if g.get("jax") else "")
                         + (f"; `{g['dir']}`" if g.get("dir") else "") + "): " + "; ".join(parts)
                         + "".join(f"; within one run, {n}: {w['trials_identical']}/{w['trials']} trials "
                                   f"identical over {w['simulations']} simulations"
                                   + (f" (largest dx max-min {_px(w['max_dx_range_px'])})"
                                      if w["trials_identical"] < w["trials"] else "")
                                   for n, w in g.get("within_run", {}).items()) + ".")
        out["gpu_run_to_run"] = " ".join(texts)
    else:
        out["gpu_run_to_run"] = (
            "Not measured on this CPU machine (jax.default_backend() = "
            f"{summary['config']['jax_backend']!r}); the same command on a GPU runs mjx twice and fills "
            "this in.")
    return out


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v == 0:
            return "0"
        return f"{v:.{digits}g}" if abs(v) >= 1e-3 else f"{v:.1e}"
    return str(v)


def summary_md(summary: dict) -> str:
    c = summary["config"]
    a = summary["answers"]
    lines = [
        "# Physics (in)consistency: the paper's Sect. IV in MuJoCo",
        "",
        f"Command: `{c['command']}`",
        "",
        f"Terrain {c['terrain']['name'] or c['terrain']['kind']} ({len(c['terrain']['obstacles'])} "
        f"obstacles kept near the start), {c['physics_name']} physics ({c['physics']['timestep']} s step, "
        f"{c['physics']['iterations']} solver iterations"
        + ("; MJX's {}/{}".format(*c['physics']['mjx_solver']) if c['physics'].get('mjx_solver') else "")
        + f"). Start: the robot settled at x = {c['start']['x0']} m "
        f"and moved by {c['start']['warmup_seconds']} random second(s); a limb touches an obstacle: "
        f"{_fmt(c['start']['limb_touches_obstacle'])}. {len(summary['rates'])} trials of uniform random "
        f"rates; JAX backend {c['jax_backend']} ({c['device']}). Pixels: {PX:g} px = 1 m.",
        "",
        "## Answers",
        "",
    ]
    titles = {"repeatable": "Is MuJoCo's motion repeatable?",
              "partial_reset": "What did the partial reset change?",
              "float32_drift": "How far does float32 MJX drift from float64 C in one second?",
              "gpu_run_to_run": "Is the GPU run-to-run identical?"}
    for k, title in titles.items():
        if k in a:
            lines += [f"**{title}** {a[k]}", ""]
    lines += ["## Runs", "",
              "| run | simulations | trials identical | median dx std | max dx std | max dx max-min | "
              "max dy max-min | guard trips | deepest contact | wall s |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for n in runs_in_order(summary["runs"]):
        r = summary["runs"][n]
        lines.append(f"| {n} | {r['simulations']} | {r['trials_identical']}/{len(r['trials'])} | "
                     f"{_fmt(r['median_dx_std_px'])} px | {_fmt(r['max_dx_std_px'])} px | "
                     f"{_fmt(r['max_dx_range_px'])} px | {_fmt(r['max_dy_range_px'])} px | "
                     f"{r['guard_trips']} | {_fmt(r['deepest_contact_m'])} m | {_fmt(r['wall_seconds'])} |")
    lines += ["", "## What goes with the spread (across trials, Spearman r, p)", "",
              "| run | rate magnitude | limb contacts per frame | limb angle travel |",
              "| --- | --- | --- | --- |"]
    for n in runs_in_order(summary["runs"]):
        cells = []
        for k in ("rate_norm", "limb_contacts", "angle_travel"):
            v = summary["runs"][n]["correlations"][k]
            cells.append(v["note"] if "note" in v else f"{v['spearman_r']:+.2f} (p {v['spearman_p']:.2g})")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    for n in runs_in_order(summary["runs"]):
        r = summary["runs"][n]
        lines += ["", f"### {n}", "",
                  "| trial | rates | \\|rates\\| | dx mean | dx std | dx max-min | dy std | dy max-min | "
                  "distinct | first diverging frame | contacts there | limb contacts/frame | angle travel | "
                  "guard |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
        for t in r["trials"]:
            rates = " ".join(f"{v:+.2f}" for v in summary["rates"][t["trial"]])
            lines.append(
                f"| {t['trial']} | {rates} | {t['rate_norm']:.2f} | {_fmt(t['dx_mean_px'])} | "
                f"{_fmt(t['dx_std_px'])} | {_fmt(t['dx_range_px'])} | {_fmt(t['dy_std_px'])} | "
                f"{_fmt(t['dy_range_px'])} | {t['distinct_outcomes']} | {_fmt(t['first_divergence_frame'])} | "
                f"{_fmt(t['contacts_at_divergence'])} | {_fmt(t['mean_limb_contacts'])} | "
                f"{_fmt(t['angle_travel_rad'])} | {t['guard_trips']} |")
    gap = summary.get("gap")
    if gap:
        lines += ["", "## float32 MJX against float64 C, identical inputs (repeat 0 of each trial)", "",
                  "| trial | dx cpu | dx mjx | dx diff | dy diff | max position diff | max angle diff | "
                  "first frame > 1 px |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for t in gap["trials"]:
            lines.append(f"| {t['trial']} | {_fmt(t['dx_cpu_px'])} | {_fmt(t['dx_mjx_px'])} | "
                         f"{_fmt(t['dx_diff_px'])} | {_fmt(t['dy_diff_px'])} | "
                         f"{_fmt(t['max_position_diff_px'])} | {_fmt(t['max_angle_diff_rad'])} rad | "
                         f"{_fmt(t['frame_over_1px'])} |")
    sweep = summary.get("forcerange_sweep")
    if sweep:
        lines += ["", "## The motors' force range (the paper's mitigation)", "",
                  forcerange_table(sweep), "",
                  "The servo (kv = 4) asks for at most 24 N m at a stall with rates up to 6 rad/s; "
                  "the model's 30 N m leaves that push untouched and clips only back-driven spikes "
                  "(see mjx_imagine/guards.py)."]
    lines += ["", "## Figures", "",
              "- `fig4_boxplots.png`: dx and dy of every repeat, per trial and run (deviation from repeat 0)",
              "- `fig4_spread_vs_rates.png`: dx spread against the rate magnitude",
              "- `fig4_limb_angles.png`: limb angles per frame, every repeat, of the trial with the largest "
              "spread",
              "- `fig4_contacts.png`: contact points per limb per frame, same trial",
              "- `fig_gap.png`: float32 MJX against float64 C, chassis position difference per frame", ""]
    return "\n".join(lines)


def forcerange_table(rows: list[dict]) -> str:
    head = ("| force range (N m) | mean dx (px) | mean \\|dx\\| (px) | best dx (px) | moves > 20 px | "
            "mean lift (px) | motor-steps saturated | p99 peak speed | max peak speed | deepest contact (m) "
            "| guard trips |")
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(
            f"| {r['forcerange_Nm']:g} | {r['mean_dx_px']:.1f} | {r['mean_abs_dx_px']:.1f} | "
            f"{r['best_dx_px']:.1f} | {r['moves_over_20px']} | {r['mean_lift_px']:.1f} | "
            f"{100 * r['saturated_fraction']:.2f}% | {r['peak_speed_p99']:.1f} | "
            f"{r['peak_speed_max']:.1f} | {r['deepest_contact_m']:.4f} | {r['guard_trips']} |")
    return "\n".join(lines)


def write_summary_md(out: pathlib.Path, summary: dict) -> None:
    """out/summary.md from the summary, written atomically."""
    write_text(out / "summary.md", summary_md(summary))
