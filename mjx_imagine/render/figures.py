"""Figures: the terrains with the robot at its start (the paper's Fig. 3) and a run's plot. They use
matplotlib's Agg canvas (matplotlib.figure.Figure), never pyplot, so nothing here needs a display,
and they are written atomically."""

from __future__ import annotations

import math
import pathlib

import numpy as np

from mjx_imagine import constants, world
from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_file, parse_json, save_figure
from mjx_imagine.render.raster import Renderer, to_uint8


def figure_formats() -> tuple[str, ...]:
    """The suffixes matplotlib writes a figure as, PNG first (pgf needs LaTeX: left out)."""
    from matplotlib.figure import Figure

    kinds = sorted("." + k for k in Figure().canvas.get_supported_filetypes() if k != "pgf")
    return (".png",) + tuple(k for k in kinds if k != ".png")


def check_figure_out(out_path) -> pathlib.Path:
    """A figure file to write, checked before any drawing (io.check_out_file): a format matplotlib
    writes (PNG without a suffix), in a writable directory; raises InputError."""
    return check_out_file(out_path, figure_formats(), what="figure", allow_no_suffix=True)


MAX_MAGNITUDE = 1e9  # of a run's times and positions: beyond it a record is damaged, not a run


def _finite(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and abs(v) <= MAX_MAGNITUDE


def _number(v) -> float | None:
    """A record's optional number as a float, None where it is missing or not a usable number."""
    return float(v) if _finite(v) else None


def _plain(text: str) -> str:
    """Text matplotlib draws as written: a "$" in a name would start mathtext (and may not parse)."""
    return str(text).replace("$", r"\$")


def check_run(record, where: str = "run record") -> dict:
    """A run.json's content as run_plot reads it; raises InputError naming `where` and the first
    problem: a JSON object whose "moves" is a list of objects with numbers t, x and real_dx,
    imagined_dx a number or null (numbers within +-MAX_MAGNITUDE), and kind a string."""
    moves = record.get("moves") if isinstance(record, dict) else None
    keys = ("t", "x", "real_dx")
    if not isinstance(moves, list) or not all(isinstance(m, dict) and all(k in m for k in keys)
                                              for m in moves):
        raise InputError(f"{where} is not a run record (a 'moves' list with t, x and real_dx)")
    within = f"a number within +-{MAX_MAGNITUDE:g}"
    for i, m in enumerate(moves, 1):
        for k in keys:
            if not _finite(m[k]):
                raise InputError(f"{where}: move {i}: {k} must be {within}, got {m[k]!r:.40}")
        if m.get("imagined_dx") is not None and not _finite(m["imagined_dx"]):
            raise InputError(f"{where}: move {i}: imagined_dx must be {within} or null, "
                             f"got {m['imagined_dx']!r:.40}")
        if not isinstance(m.get("kind", "plan"), str):
            raise InputError(f"{where}: move {i}: kind must be a string, got {m['kind']!r:.40}")
    return record


def load_run(path) -> dict:
    """A run.json read and checked (check_run); raises InputError naming the file and the problem."""
    path = pathlib.Path(path)
    try:
        record = parse_json(path.read_text())
    except FileNotFoundError:
        raise InputError(f"run record {str(path)!r} does not exist") from None
    except (OSError, ValueError) as e:  # UnicodeDecodeError and bad JSON are ValueErrors
        raise InputError(f"cannot read run record {str(path)!r}: {e}") from None
    return check_run(record, f"run record {str(path)!r}")


def terrain_image(terrain, scale: float = 100.0) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """The whole course with the robot settled at its start: (H, W, 3) uint8 and its world extent
    (x0, x1, z0, z1) in metres, for imshow."""
    model = world.real_world(terrain)
    data = world.start(model)
    tops = [o.z + (o.size[1] if o.shape == "box" else o.size[0]) for o in terrain.obstacles]
    z0, z1 = -0.25, max([1.2] + [t + 0.3 for t in tops])
    x0, x1 = -0.8, terrain.length + 0.6
    W, H = round((x1 - x0) * scale), round((z1 - z0) * scale)
    renderer = Renderer(model, (W, H), x_range=(x0, x1), z_bottom=z0)
    img = renderer.draw(data.qpos)
    return to_uint8(img), (x0, x0 + W / scale, z0, z0 + H / scale)


def terrain_figure(terrains, out_path, *, columns: int = 1, scale: float = 100.0, dpi: int = 100) -> dict:
    """One PNG with one panel per terrain (the five kinds = the paper's Fig. 3), each with the robot at
    its start pose and titled by kind. Returns {"path", "panels", "layout": (rows, columns),
    "size": (width, height) px}."""
    from matplotlib.figure import Figure

    terrains = list(terrains)
    if not terrains:
        raise ValueError("no terrain to draw")
    out = check_figure_out(out_path)
    columns = max(1, min(int(columns), len(terrains)))
    rows = math.ceil(len(terrains) / columns)
    images = [terrain_image(t, scale) for t in terrains]
    panel_w = max(e[1] - e[0] for _, e in images)
    panel_h = max(e[3] - e[2] for _, e in images)
    inch = 1.6  # inches per metre of course
    fig = Figure(figsize=(columns * (panel_w * inch + 0.6), rows * (panel_h * inch + 0.7)),
                 layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= len(terrains):
            ax.set_axis_off()
            continue
        t, (img, extent) = terrains[k], images[k]
        ax.imshow(img, extent=extent, interpolation="antialiased")
        ax.set_xlim(extent[0], extent[0] + panel_w)
        ax.set_ylim(extent[2], extent[3])
        title = t.kind if not t.name or t.name == t.kind else f"{t.kind}  ({t.name})"
        ax.set_title(_plain(f"{title}: {len(t.obstacles)} obstacles, finish at x = {t.length:g} m"),
                     fontsize=11, loc="left")
        ax.set_xlabel("x (m)", fontsize=9)
        ax.set_ylabel("z (m)", fontsize=9)
        ax.tick_params(labelsize=8)
    save_figure(fig, out, dpi)
    w, h = fig.canvas.get_width_height()
    return {"path": out, "panels": len(terrains), "layout": (rows, columns), "size": (w, h)}


def run_plot(run_record: dict, out_path, *, dpi: int = 110) -> dict:
    """From a run.json dict: chassis x over real time with stuck events marked (top), and the winner's
    imagined dx against the real dx per move: a scatter with y = x (bottom left) and per move (bottom
    right). A move whose winner is the guards' marker (constants.FLAGGED_DX: every imagined robot was
    flagged) is no prediction: it is marked as such, left out of the error and of the dx scales.
    Returns {"path", "moves", "planned", "flagged", "mean_abs_error"}."""
    from matplotlib.figure import Figure

    out = check_figure_out(out_path)
    moves = list(check_run(run_record)["moves"])
    t = np.array([m["t"] for m in moves], float)
    x = np.array([m["x"] for m in moves], float)
    real_dx = np.array([m["real_dx"] for m in moves], float)
    imagined = np.array([np.nan if m.get("imagined_dx") is None else m["imagined_dx"] for m in moves],
                        float)
    kinds = [m.get("kind", "plan") for m in moves]
    stuck = np.array([bool(m.get("stuck")) for m in moves], bool)
    flagged = np.isfinite(imagined) & (imagined <= constants.FLAGGED_DX)
    planned = np.isfinite(imagined) & ~flagged

    fig = Figure(figsize=(10, 7.2), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=(1.0, 1.0), width_ratios=(1.0, 1.6))
    ax_x = fig.add_subplot(grid[0, :])
    ax_s = fig.add_subplot(grid[1, 0])
    ax_m = fig.add_subplot(grid[1, 1])

    terrain = run_record.get("terrain")
    terrain_name = terrain.get("name") or terrain.get("kind") if isinstance(terrain, dict) else terrain
    finished = run_record.get("finished")
    secs = _number(run_record.get("real_seconds"))
    state = "finished" if finished else "did not finish" + (f" in {secs:g} s" if secs is not None else "")
    fig.suptitle(_plain(f"{terrain_name or 'run'} / {run_record.get('algo', '?')}: {state}"
                        + (f" in {secs:g} s of real time" if secs is not None and finished else "")
                        + f", {run_record.get('stuck_events', int(stuck.sum()))} stuck events"),
                 fontsize=12)

    # Chassis x over real time, recovery and reverse moves shaded, stuck triggers marked.
    if len(moves):
        x_start = x[0] - real_dx[0] if math.isfinite(x[0] - real_dx[0]) else x[0]
        t_all = np.concatenate([[t[0] - constants.MOVE_SECONDS], t])
        x_all = np.concatenate([[x_start], x])
        ax_x.plot(t_all, x_all, "-o", color="0.25", ms=2.5, lw=1.2, label="chassis x")
        shade = {"recovery": ("tab:orange", "recovery (random) move"),
                 "reverse": ("tab:blue", "reverse move")}
        labelled = set()
        for tm, k in zip(t, kinds):
            if k in shade:
                colour, text = shade[k]
                ax_x.axvspan(tm - constants.MOVE_SECONDS, tm, color=colour, alpha=0.18, lw=0,
                             label=None if k in labelled else text)
                labelled.add(k)
        if stuck.any():
            ax_x.plot(t[stuck], x[stuck], "v", color="tab:red", ms=9, label="stuck rule triggered")
    length = _number(terrain.get("length") if isinstance(terrain, dict) else run_record.get("course_length"))
    if length is not None:
        if len(moves) and np.nanmax(x) < 0.6 * length:  # far from the line: say where it is
            ax_x.text(0.99, 0.04, f"finish line at x = {length:g} m", transform=ax_x.transAxes,
                      ha="right", fontsize=8, color="#8a7300")
        else:
            ax_x.axhline(length, color="#d9b400", lw=2, label=f"finish line (x = {length:g} m)")
    ax_x.set_xlabel("real time (s)")
    ax_x.set_ylabel("chassis x (m)")
    ax_x.grid(alpha=0.3)
    if ax_x.get_legend_handles_labels()[0]:
        ax_x.legend(loc="upper left", fontsize=8)

    # Imagined vs real dx of the winner, per planned move.
    err = np.abs(imagined[planned] - real_dx[planned])
    mae = float(err.mean()) if err.size else float("nan")
    if planned.any():
        lo = float(min(imagined[planned].min(), real_dx[planned].min()))
        hi = float(max(imagined[planned].max(), real_dx[planned].max()))
        pad = 0.05 * (hi - lo or 1.0)
        ax_s.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "--", color="0.5", lw=1, label="y = x")
        ax_s.scatter(imagined[planned], real_dx[planned], s=16, color="tab:purple", alpha=0.8,
                     label="planned move")
        corr = np.corrcoef(imagined[planned], real_dx[planned])[0, 1] if planned.sum() > 2 else np.nan
        ax_s.set_title(f"mean |imagined - real| = {mae:.3f} m"
                       + (f", r = {corr:.2f}" if np.isfinite(corr) else ""), fontsize=10)
        ax_s.legend(loc="upper left", fontsize=8)
    else:
        ax_s.text(0.5, 0.5, "no planned moves", ha="center", va="center", transform=ax_s.transAxes)
    ax_s.set_xlabel("winner's imagined dx (m)")
    ax_s.set_ylabel("real dx (m)")
    ax_s.grid(alpha=0.3)
    ax_s.set_aspect("equal", adjustable="datalim")

    index = np.arange(1, len(moves) + 1)
    recovery = np.array([k == "recovery" for k in kinds], bool)
    ax_m.bar(index[~recovery], real_dx[~recovery], width=0.8, color="0.65", label="real dx")
    if recovery.any():
        ax_m.bar(index[recovery], real_dx[recovery], width=0.8, color="tab:orange",
                 label="real dx (recovery move)")
    ax_m.plot(index[planned], imagined[planned], "_", color="tab:purple", ms=10, mew=2,
              label="winner's imagined dx")
    if flagged.any():
        ax_m.plot(index[flagged], np.zeros(int(flagged.sum())), "x", color="tab:red", ms=7, mew=1.5,
                  label="every imagined robot flagged by the guards (no prediction)")
    ax_m.axhline(constants.STUCK_PIXELS / constants.PIXELS_PER_METRE, color="tab:red", lw=0.8, ls=":",
                 label=f"stuck threshold ({constants.STUCK_PIXELS:g} px of displacement)")
    ax_m.axhline(0, color="0.3", lw=0.8)
    ax_m.set_xlabel("move")
    ax_m.set_ylabel("dx (m)")
    ax_m.grid(alpha=0.3, axis="y")
    ax_m.legend(loc="upper right", fontsize=8)

    save_figure(fig, out, dpi)
    return {"path": out, "moves": len(moves), "planned": int(planned.sum()),
            "flagged": int(flagged.sum()), "mean_abs_error": mae}
