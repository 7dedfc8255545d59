"""The study's figures (the paper's Fig. 4 and the float32 gap), written atomically as PNGs."""

from __future__ import annotations

import pathlib

import numpy as np

from mjx_imagine import world
from mjx_imagine.io import save_figure
from mjx_imagine.studies.consistency.runs import FRAMES, MODES, engine_of, mode_of, runs_in_order
from mjx_imagine.studies.consistency.scene import PX


def _save(fig, path: pathlib.Path) -> None:
    """Atomic: written beside the target, then renamed."""
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    save_figure(fig, path, dpi=110, bbox_inches="tight")


def figures(out: pathlib.Path, recordings: dict, summary: dict) -> None:
    """The study's five PNGs in out, from the runs' recordings and the summary's statistics."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = runs_in_order(recordings)
    T = len(summary["rates"])

    # Box plots of dx and dy per trial, as in the paper, and of dx's deviation from repeat 0 on a
    # symlog axis, so that spreads far smaller than a pixel stay visible (a flat line = identical).
    fig, axes = plt.subplots(len(names), 3, figsize=(16, 2.3 * len(names)), squeeze=False)
    ticks = (range(1, T + 1), [str(i) for i in range(T)])
    for row, name in zip(axes, names):
        recs = recordings[name]
        for ax, key in zip(row[:2], ("dx", "dy")):
            ax.boxplot([getattr(rec, key) * PX for rec in recs], whis=(0, 100), widths=0.6)
            ax.set_title(f"{name}: {key} (px), {len(recs[0].dx)} repeats per trial", fontsize=9)
            ax.set_xticks(*ticks, fontsize=7)
        dev = [(rec.dx - rec.dx[0]) * PX for rec in recs]
        ax = row[2]
        ax.boxplot(dev, whis=(0, 100), widths=0.6)
        ax.set_yscale("symlog", linthresh=1e-8)
        ax.axhline(0, color="0.7", lw=0.5)
        if not np.any(np.concatenate(dev)):
            ax.set_ylim(-1e-7, 1e-7)
            ax.text(0.5, 0.75, "every repeat identical", transform=ax.transAxes, ha="center", fontsize=8)
        ax.set_title(f"{name}: dx - dx[repeat 0] (px, symlog)", fontsize=9)
        ax.set_xticks(*ticks, fontsize=7)
        row[0].set_ylabel("px")
    for ax in axes[-1]:
        ax.set_xlabel("trial")
    fig.suptitle("Fig. 4 analogue: one-second moves repeated from one state", fontsize=11)
    _save(fig, out / "fig4_boxplots.png")
    plt.close(fig)

    # dx spread against rate magnitude.
    fig, ax = plt.subplots(figsize=(8, 5))
    floor = 1e-10
    markers = {"cpu": "o", "cpu-pgs": "s", "mjx": "^"}
    engines = list(dict.fromkeys(engine_of(n) for n in names))
    top = floor
    for name in names:
        trials = summary["runs"][name]["trials"]
        x = np.array([t["rate_norm"] for t in trials])
        y = np.array([t["dx_std_px"] for t in trials])
        e = engine_of(name)
        jitter = 0.04 * (engines.index(e) - 1)  # keeps the identical runs' points apart
        colour = f"C{MODES.index(mode_of(name))}"
        style = {"facecolors": "none", "edgecolors": colour} if "#" in name else {"color": colour}
        ax.scatter(x + jitter, np.maximum(y, floor), s=22, marker=markers.get(e, "x"), alpha=0.8,
                   label=name, **style)
        top = max(top, float(np.max(y, initial=0.0)))
    ax.axhline(floor, color="0.6", lw=0.5)
    ax.text(ax.get_xlim()[0], floor * 1.6, " identical repeats (std 0) drawn here", fontsize=8,
            color="0.4")
    ax.set_ylim(floor / 3, max(top * 3, floor * 1e3))  # all-identical runs would give an empty range
    ax.set_yscale("log")
    ax.set_xlabel("rate magnitude |rates| (rad/s)")
    ax.set_ylabel("std of dx over the repeats (px)")
    ax.legend(fontsize=7, ncol=3, loc="upper left")
    ax.set_title("dx spread against the rates' magnitude")
    _save(fig, out / "fig4_spread_vs_rates.png")
    plt.close(fig)

    # Limb angles and contact counts per frame, for the trial with the largest spread.
    # Shown: the runs of the reset mode with the largest spread (partial, unless none spreads) and
    # the full resets, for the trial where that spread is largest.
    spread = {n: max(t["dx_std_px"] for t in summary["runs"][n]["trials"]) for n in names}
    candidates = [n for n in names if mode_of(n) != "full"] or names
    worst = max(candidates, key=lambda n: (spread[n], mode_of(n) == "partial"))
    trial = max(summary["runs"][worst]["trials"], key=lambda t: t["dx_std_px"])["trial"]
    frames = np.arange(FRAMES + 1)
    shown = [n for n in names if "#" not in n and (n == worst or mode_of(n) == "full")]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), squeeze=False)
    for k, ax in enumerate(axes.flat):
        for j, name in enumerate(shown):
            rec = recordings[name][trial]
            for r in range(len(rec.angles)):
                ax.plot(frames, np.degrees(rec.angles[r, :, k]), color=f"C{j}", lw=0.6, alpha=0.4,
                        label=name if r == 0 else None)
        ax.set_title(f"{world.LIMBS[k]}", fontsize=9)
        ax.set_xlabel("frame (1/50 s)")
        ax.set_ylabel("hinge angle (deg)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Limb angles per frame, trial {trial} (largest spread: {worst}), every repeat",
                 fontsize=11)
    _save(fig, out / "fig4_limb_angles.png")
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(12, 7), squeeze=False)
    for k, ax in enumerate(axes.flat):
        for j, name in enumerate(shown):
            c = recordings[name][trial].contacts[:, :, k]
            ax.fill_between(frames, c.min(0), c.max(0), color=f"C{j}", alpha=0.2, step="mid")
            ax.step(frames, c.mean(0), where="mid", color=f"C{j}", label=f"{name} (mean, min-max)")
        ax.set_title(f"{world.LIMBS[k]}", fontsize=9)
        ax.set_xlabel("frame (1/50 s)")
        ax.set_ylabel("contact points")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"Contact points per limb per frame, trial {trial}", fontsize=11)
    _save(fig, out / "fig4_contacts.png")
    plt.close(fig)

    # The gap between float32 MJX and float64 C for identical inputs.
    fig, ax = plt.subplots(figsize=(7, 4.5))
    if "cpu/full" in recordings and "mjx/full" in recordings:
        for a, b in zip(recordings["cpu/full"], recordings["mjx/full"]):
            d = np.linalg.norm(a.pose[0, :, :2] - b.pose[0, :, :2], axis=1) * PX
            ax.plot(frames, np.maximum(d, 1e-9), color="C0", lw=0.6, alpha=0.5)
        med = summary["gap"]["median_position_diff_px_per_frame"]
        ax.plot(frames, np.maximum(med, 1e-9), color="k", lw=2, label="median over trials")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
        ax.set_title("mjx (float32) - cpu (float64): chassis position difference, same inputs")
    else:
        ax.text(0.5, 0.5, "needs both backends (cpu and mjx)", ha="center", va="center")
        ax.set_axis_off()
    ax.set_xlabel("frame (1/50 s)")
    ax.set_ylabel("|chassis position difference| (px)")
    _save(fig, out / "fig_gap.png")
    plt.close(fig)
