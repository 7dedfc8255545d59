"""The sweep's figures: the Fig. 5 analogue (density of completion times per search) and boxplots
of completion times per terrain, config and search. Finished runs only; unfinished ones are counted
in the titles and labels."""

from __future__ import annotations

import math
import pathlib

from mjx_imagine.io import save_figure
from mjx_imagine.studies.trials.grid import PAPER_SKEW
from mjx_imagine.studies.trials.stats import Grid, completion_times, fmt

COLORS = {"random": "tab:blue", "de": "tab:orange", "pso": "tab:green"}


def fig5(grid: Grid, stats: dict, path: pathlib.Path) -> None:
    """Fig. 5 analogue: probability density of the completion times of each search (finished runs
    pooled over the grid): a Gaussian KDE over a density histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy import stats as st

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    times = {a: completion_times([r for r in grid.rows if r["algo"] == a], False) for a in grid.algos}
    top = max((max(t) for t in times.values() if t), default=1.0) * 1.1
    xs = np.linspace(0, top, 500)
    bins = np.linspace(0, top, 31)
    for a, t in times.items():
        color = COLORS.get(a)
        if not t:
            continue
        ax.hist(t, bins=bins, density=True, histtype="step", color=color, alpha=0.45)
        skew = stats["completion_times"][a]["skew"]
        label = f"{a} (n = {len(t)}, skew {fmt(skew)}; paper {PAPER_SKEW.get(a, '-')})"
        if len(t) > 1 and np.ptp(t) > 0:
            ax.plot(xs, st.gaussian_kde(t)(xs), color=color, lw=2, label=label)
        else:
            ax.plot([], [], color=color, lw=2, label=label)
    ax.set_xlim(0, top)
    ax.set_xlabel("real seconds to the finish line")
    ax.set_ylabel("probability density")
    unfinished = sum(not r["finished"] for r in grid.rows)
    ax.set_title("Completion times per search, pooled over the grid (Fig. 5 analogue)"
                 + (f"\n{unfinished} unfinished runs not shown" if unfinished else ""), fontsize=10)
    if any(times.values()):  # no search finished: nothing to name (and no matplotlib warning)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def boxplots(grid: Grid, path: pathlib.Path) -> None:
    """Completion times (finished runs) per config and search, one panel per terrain; the number of
    unfinished runs of a box is written above it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    n = max(1, len(grid.terrains))
    cols = min(n, 2)
    rows_ = math.ceil(n / cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(6.5 * cols, 4.2 * rows_ + 0.6), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    width = 0.8 / max(1, len(grid.algos))
    jitter = np.random.default_rng(0)
    for ax, terrain in zip(axes.flat, grid.terrains):
        for ci, config in enumerate(grid.configs):
            for ai, algo in enumerate(grid.algos):
                rows = grid.cell(config, terrain, algo)
                if not rows:
                    continue
                pos = ci + (ai - (len(grid.algos) - 1) / 2) * width
                t = completion_times(rows, False)
                if t:
                    b = ax.boxplot([t], positions=[pos], widths=width * 0.85, patch_artist=True,
                                   manage_ticks=False, flierprops={"markersize": 3},
                                   medianprops={"color": "black"})
                    for patch in b["boxes"]:
                        patch.set_facecolor(COLORS.get(algo, "0.7"))
                        patch.set_alpha(0.6)
                    ax.scatter(pos + jitter.uniform(-0.25, 0.25, len(t)) * width, t, s=6,
                               color="black", alpha=0.5, zorder=3)
                capped = len(rows) - len(t)
                if capped:
                    ax.annotate(f"{capped}x", (pos, 1.0), xycoords=("data", "axes fraction"),
                                ha="center", va="bottom", fontsize=7, color="tab:red")
        ax.set_xticks(range(len(grid.configs)), grid.configs)
        ax.set_xlim(-0.6, len(grid.configs) - 0.4)
        ax.set_title(terrain, pad=12)
        ax.set_xlabel("g x p")
        ax.set_ylabel("real seconds to the finish line")
    fig.legend(handles=[Patch(color=COLORS.get(a, "0.7"), alpha=0.7, label=a) for a in grid.algos],
               loc="lower center", ncol=len(grid.algos), fontsize=8)
    fig.suptitle("Completion times per terrain, finished runs (red Nx: N runs unfinished at the cap)",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.6 / fig.get_figheight(), 1, 1))
    save_figure(fig, path)
    plt.close(fig)
