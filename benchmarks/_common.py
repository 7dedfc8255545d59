"""What the benchmark scripts share: list flags, the versions line, timing with compile apart,
throughput arithmetic, JSON rows, imagination settings as the scripts write them, and courses.

    from _common import csv, header, timed, throughput, emit, write_json

A script run as `python benchmarks/x.py` has benchmarks/ on sys.path, so this imports as `_common`.
Nothing here imports JAX or MuJoCo at import time: a script refuses bad flags before either starts.
"""

from __future__ import annotations

import json
import platform
import statistics
import time

import numpy as np

import mjx_imagine as mi
from mjx_imagine import constants, resources
from mjx_imagine.config import PLANAR_PAIRS, parse_pair_caps

# ------------------------------------------------------------------------------------------------
# Flags


def csv(kind):
    """An argparse type: "a,b,c" -> [kind(a), kind(b), kind(c)] (empty items dropped)."""
    return lambda text: [kind(v) for v in text.split(",") if v]


# ------------------------------------------------------------------------------------------------
# The versions line


cpus = resources.cores  # the cores this process may run on


def device() -> str:
    """JAX's first device as "platform:kind", e.g. "gpu:NVIDIA H100 80GB HBM3"."""
    import jax

    d = jax.devices()[0]
    return f"{d.platform}:{d.device_kind}"


def versions(**extra) -> dict:
    """python, jax and mujoco versions, the device and the cores, then `extra`."""
    import jax
    import mujoco

    return {"python": platform.python_version(), "jax": jax.__version__, "mujoco": mujoco.__version__,
            "device": device(), "cpus": cpus(), **extra}


def header(**extra) -> str:
    """Prints the versions line ("python X  jax Y  mujoco Z  device D  cpus N", then `extra`);
    returns the device."""
    v = versions(**extra)
    print("  ".join(f"{k} {value}" for k, value in v.items()), flush=True)
    return v["device"]


# ------------------------------------------------------------------------------------------------
# Timing and throughput


def timed(fn, repeats: int, slow: float = float("inf")):
    """(first call s, median steady call s, result of the last call): the first call compiles, the
    steady ones do not; one steady call only where the first took over `slow` seconds."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    walls = []
    for _ in range(max(1, repeats) if first < slow else 1):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return first, statistics.median(walls), out


def compile_seconds(first: float, wall: float) -> float:
    """A first call's compile seconds: what it took beyond a steady call."""
    return max(0.0, first - wall)


def isps(population: int, wall: float) -> float:
    """Imagined robot-seconds per wall second of a one-second imagination of `population` robots."""
    return population / wall


def steps_per_s(population: int, nstep: int, wall: float) -> float:
    """Physics steps per wall second: `population` robots of `nstep` steps each in `wall` s."""
    return population * nstep / wall


def throughput(population: int, nstep: int, wall: float, first: float | None = None) -> dict:
    """A row's wall_s, isps and steps_per_s (and compile_s, given the first call's seconds)."""
    row = {"wall_s": wall, "isps": isps(population, wall), "steps_per_s": steps_per_s(population, nstep, wall)}
    if first is not None:
        row["compile_s"] = compile_seconds(first, wall)
    return row


def random_rates(population: int, seed=0) -> np.ndarray:
    """(population, 4) motor rates, uniform in [-6, 6]."""
    limit = constants.RATE_LIMIT
    return np.random.default_rng(seed).uniform(-limit, limit, (population, constants.N_MOTORS))


# ------------------------------------------------------------------------------------------------
# Rows


def emit(rows: list, row: dict) -> dict:
    """Appends a row and prints it as one JSON line (gpu_queue.sh's table reads those lines)."""
    rows.append(row)
    print(json.dumps(row), flush=True)
    return row


def write_json(path, doc) -> None:
    """Writes doc (the rows and what they were measured on) to path, if one was given."""
    if path:
        with open(path, "w") as f:
            json.dump(doc, f, indent=1)


def versus(ref_dx, res) -> dict:
    """How an imagination's result `res` agrees with a reference's one-second dx for the same
    candidates (robots the imagination flagged, or the reference did not finish, are left out):
    Spearman, the largest and mean |dx| difference, the robots left out, and the regret of its pick
    (the reference's best dx less the reference's dx of the imagination's best)."""
    from scipy import stats

    ok = np.isfinite(ref_dx) & ~res.flagged
    err = np.abs(res.dx[ok] - ref_dx[ok])
    return {"spearman": float(stats.spearmanr(res.dx[ok], ref_dx[ok]).statistic),
            "max_abs_dx_err": float(err.max()), "mean_abs_dx_err": float(err.mean()),
            "flagged": int(np.sum(~ok)),
            "best_regret": float(np.nanmax(ref_dx) - ref_dx[np.argmax(res.fitness)])}


# ------------------------------------------------------------------------------------------------
# Imagination settings and courses

SETTING_HELP = ("default (IMAGINED) or TIMESTEP/ITERATIONS/LS_ITERATIONS/MAX_GEOM_PAIRS/MAX_CONTACT_POINTS"
                "[/CHASSIS][/unrolled:KINDS][/PAIR_CAPS] (-1 = no cap; CHASSIS box, capsule or planar (the "
                "box with planar.box_box), allplanar (all of planar.py's functions); KINDS cholesky, dot "
                "or cholesky+dot (linalg.py); PAIR_CAPS e.g. box-box=4+capsule-box=8)")
UNROLLED = "unrolled:"  # a setting's token for Physics.unrolled: unrolled:cholesky


def planar_pairs(token: str) -> tuple[str, ...]:
    """Physics.planar for a setting's token: "planar" the box-box pair (the default
    from 2026-12-16 to 2026-12-17), "allplanar" every pair of PLANAR_PAIRS, any other token none."""
    return {"planar": ("box-box",), "allplanar": PLANAR_PAIRS}.get(token, ())


def imagination_physics(setting: str):
    """The Physics a setting names (SETTING_HELP); ValueError for one that names none."""
    if setting == "default":
        return mi.IMAGINED
    if setting.count("/") < 4:
        raise ValueError(f"a setting is default or TIMESTEP/ITERATIONS/LS_ITERATIONS/MAX_GEOM_PAIRS/"
                         f"MAX_CONTACT_POINTS[/...], got {setting!r}")
    dt, it, ls, pairs, points, *rest = setting.split("/")
    caps = [c for r in rest if "=" in r for c in parse_pair_caps(r)]
    # a chassis collider, a planar_pairs token, "unrolled:KIND[+KIND]" (Physics.unrolled)
    flags = [r for r in rest if "=" not in r]
    unrolled = [k for r in flags if r.startswith(UNROLLED) for k in r.removeprefix(UNROLLED).split("+")]
    chassis = [r for r in flags if not planar_pairs(r) and not r.startswith(UNROLLED)]
    planar = next(filter(None, (planar_pairs(r) for r in flags)), ())
    return mi.Physics(timestep=float(dt), iterations=int(it), ls_iterations=int(ls),
                      max_geom_pairs=int(pairs), max_contact_points=int(points),
                      chassis=chassis[0] if chassis else "box", pair_caps=tuple(caps), planar=planar,
                      unrolled=tuple(unrolled))


def course(name: str):
    """A shipped terrain or file, or KIND@N: a generated course of N obstacles whose length grows
    with N (0.5 m per obstacle, at least 8 m). ValueError (TerrainError) for an unknown one."""
    if "@" not in name:
        return mi.resolve_terrain(name)
    kind, n = name.split("@")
    n = int(n)
    return mi.generate_terrain(kind, 0, length=max(8.0, 0.5 * n), count=n)
