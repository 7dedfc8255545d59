"""The study: every (engine, reset mode) run of StudyConfig's trials, their statistics, the answers,
and the files in the output directory (OUTPUTS); and the merge of other machines' GPU run-to-run
results into a summary already written."""

from __future__ import annotations

import copy
import dataclasses
import os
import pathlib
import time

import mujoco

from mjx_imagine.config import IMAGINED, REAL, describe
from mjx_imagine.errors import InputError
from mjx_imagine.io import read_json, write_json
from mjx_imagine.studies.consistency.analysis import forcerange_sweep, gap_stats, run_stats, run_to_run
from mjx_imagine.studies.consistency.figures import figures
from mjx_imagine.studies.consistency.options import PHYSICS_NAMES
from mjx_imagine.studies.consistency.report import answers, write_summary_md
from mjx_imagine.studies.consistency.runs import (
    BACKENDS,
    FRAMES,
    MODES,
    PERTURBATION,
    SOLVERS,
    MjxStudy,
    run_cpu,
    runs_in_order,
)
from mjx_imagine.studies.consistency.scene import PX, REACH, limb_contacts, progress, study_setup, trial_rates
from mjx_imagine.terrain import Terrain

FORMAT = "mjx_imagine.consistency/1"
PHYSICS = dict(zip(PHYSICS_NAMES, (REAL, IMAGINED)))
OUTPUTS = ("summary.json", "summary.md", "fig4_boxplots.png", "fig4_spread_vs_rates.png",
           "fig4_limb_angles.png", "fig4_contacts.png", "fig_gap.png")


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """What study() runs (the command line's flags; see mjx_imagine/cli/consistency.py)."""

    trials: int = 20
    repeats: int = 100
    mjx_repeats: int = 100
    backends: tuple = BACKENDS
    modes: tuple = MODES
    mjx_modes: tuple = MODES
    cpu_solvers: tuple = ("newton", "pgs")
    physics: str = "real"
    seed: int = 0
    sweep_moves: int = 200


def study(whole: Terrain, config: StudyConfig, out: pathlib.Path, command: str = "") -> dict:
    """Runs every (engine, mode), writes OUTPUTS into `out`, returns the summary."""
    import jax

    c = config
    physics = PHYSICS[c.physics]
    terrain, model, start = study_setup(whole, physics, c.seed)
    x0 = start.x0
    rates = trial_rates(c.seed, c.trials)
    progress(f"terrain {whole.name or whole.kind}: {len(terrain.obstacles)} obstacles near x = {x0} m; "
             f"start after {start.warmup_seconds} random s, limb on an obstacle: {start.touches_obstacle}")
    recordings, timing = {}, {}
    if "cpu" in c.backends:
        for solver in c.cpu_solvers:
            m = copy.copy(model)
            m.opt.solver = SOLVERS[solver]
            engine = "cpu" if solver == "newton" else f"cpu-{solver}"
            for mode in c.modes:
                t0 = time.perf_counter()
                recs = []
                for i, r in enumerate(rates):
                    recs.append(run_cpu(m, start, r, c.repeats, mode, c.seed))
                    if (i + 1) % max(1, c.trials // 4) == 0 or i + 1 == c.trials:
                        progress(f"{engine} {mode}: trial {i + 1}/{c.trials}, {c.repeats} repeats, "
                                 f"{time.perf_counter() - t0:.1f} s")
                name = f"{engine}/{mode}"
                recordings[name], timing[name] = recs, time.perf_counter() - t0
    gpu = jax.default_backend() != "cpu"
    device = str(jax.devices()[0].device_kind)
    if "mjx" in c.backends:
        mjx_study = MjxStudy(model, start, physics)
        for run in (1, 2) if gpu else (1,):
            for mode in c.mjx_modes:
                name = f"mjx/{mode}" + ("" if run == 1 else "#2")
                t0 = time.perf_counter()
                recordings[name] = mjx_study.run(rates, c.mjx_repeats, mode, c.seed,
                                                 label="mjx" if run == 1 else "mjx (second run)")
                timing[name] = time.perf_counter() - t0
    summary = {
        "format": FORMAT,
        "config": dataclasses.asdict(c) | {
            "command": command,
            "physics_name": c.physics, "physics": describe(physics),
            "terrain": terrain.to_dict(),
            "reach_m": REACH,
            "start": {"x0": start.x0, "warmup_seconds": start.warmup_seconds,
                      "warmup_x_range": list(start.x_range),
                      "limb_touches_obstacle": start.touches_obstacle,
                      "chassis_qpos": start.data.qpos[:3].tolist(),
                      "limb_contacts": limb_contacts(model, start.data).tolist()},
            "frames": FRAMES, "perturbation": PERTURBATION, "pixels_per_metre": PX,
            "jax_backend": jax.default_backend(), "device": device,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "mujoco": mujoco.__version__, "jax": jax.__version__,
        },
        "rates": rates.tolist(),
        "runs": {n: run_stats(recordings[n], rates) | {"wall_seconds": timing[n]}
                 for n in runs_in_order(recordings)},
    }
    if "cpu/full" in recordings and "mjx/full" in recordings:
        summary["gap"] = gap_stats(recordings["cpu/full"], recordings["mjx/full"])
    if gpu and "mjx" in c.backends:
        summary["gpu_run_to_run"] = {f"mjx/{m}": run_to_run(recordings[f"mjx/{m}"],
                                                             recordings[f"mjx/{m}#2"])
                                     for m in c.mjx_modes}
    if c.sweep_moves:
        summary["forcerange_sweep"] = forcerange_sweep(model, start, c.sweep_moves, c.seed)
    summary["answers"] = answers(summary)
    figures(out, recordings, summary)
    write_json(out / "summary.json", summary)
    write_summary_md(out, summary)
    return summary


def merge_gpu_runs(out: pathlib.Path, dirs: list[str]) -> dict:
    """out's summary (summary.json of a study run there) with the GPU run-to-run sections of the
    summaries in `dirs` (studies run on GPUs) added; its answers and summary.md are rewritten."""
    summary = read_json(out / "summary.json", "study summary")
    runs = []
    for d in dirs:
        other = read_json(pathlib.Path(d) / "summary.json", "GPU study summary")
        rr = other.get("gpu_run_to_run") if isinstance(other, dict) else None
        if not rr:
            raise InputError(f"{d}/summary.json has no GPU run-to-run results (run the study on a GPU)")
        c = other["config"]
        within = {n: {k: r[k] for k in ("simulations", "trials_identical", "max_dx_range_px")}
                  | {"trials": len(r["trials"])}
                  for n, r in other.get("runs", {}).items() if n.startswith("mjx/") and "#" not in n}
        runs.append({"dir": str(d), "device": c["device"], "jax": c.get("jax"),
                     "xla_flags": c.get("xla_flags", ""), "command": c.get("command"), "results": rr,
                     "within_run": within})
    summary["gpu_runs"] = runs
    summary["answers"] = answers(summary)
    write_json(out / "summary.json", summary)
    write_summary_md(out, summary)
    return summary
