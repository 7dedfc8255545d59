"""Solver and timestep tuning of the imagination, with its accuracy kept honest.

    python benchmarks/tuning.py                          # the full grid, cpu backend (~20 min, 2 cores)
    python benchmarks/tuning.py --quick                  # a smoke run (seconds)
    python benchmarks/tuning.py --backend mjx --populations 4096 --reuse   # on a GPU: adds mjx columns
    python benchmarks/tuning.py --table-only             # rewrite table.md from tuning.json

Each setting (timestep, solver iterations, line-search iterations, friction cone) imagines the same N
random candidates (uniform in [-6, 6]^4, held for one second) from a few start states on the rectangles
course: the settled start (x = 0) and the robot dropped among the obstacles at x = 2, 4, 6 and settled,
or (suffix "m", e.g. "3m") dropped, settled and then moved for one second at random rates, so it is in
motion. Every start state comes from the real world (REAL). Fitness is the chassis dx over the
second (flagged candidates get the worst fitness, as in planning). Against a high-accuracy reference
(--reference, default timestep 0.001, 100 iterations, 50 line-search iterations) each setting gets,
per start state and then averaged over the states:
- Spearman: rank correlation of its N fitness values with the reference's (scipy.stats.spearmanr);
- top-1: its best candidate is the reference's best; top-10 hit: the reference's best is among its ten
  best; top-10 overlap: the share of the reference's ten best among its ten best;
- regret: the reference dx of the reference's best minus that of the setting's best (m): what trusting
  the setting costs the planner;
- mean |dx err|: mean |dx - reference dx| over candidates flagged by neither (m); flagged: the share
  of candidates flagged as exploded or non-finite;
- Spearman vs real: the same rank correlation against REAL (what the planner's real world runs);
- solver its: the constraint solver's iterations per step actually used (mean/max over a sample of
  candidates stepped one by one): what the iteration caps really bound;
- cpu ISPS: imagined robot-seconds per wall second of the cpu backend, timed apart from the accuracy
  runs in --timing-rounds round-robin rounds over all settings (each round a fresh order and the next
  start state) and taken as the median, so that load drift on a shared machine hits every setting
  alike.
Two context rows: "real" is REAL (what the planner's real world runs), and "floor" is the
reference itself started from states perturbed by 1e-3 rad (an encoder's error) on each motor joint:
a setting that agrees with the reference about as well as that is as good as the real robot's state
estimate allows.

The accuracy runs on the cpu backend: C MuJoCo (float64) computes the same physics as MJX for these
settings (MJX: float32, its own line search, the obstacle window). With --backend mjx (or cpu,mjx)
each of the --mjx-settings is also run on the mjx backend: throughput at each of --populations (compile
seconds from the first call) and its own Spearman against the same reference (the N candidates padded
into population-sized calls, so no extra compile). The default "auto" list (at most --mjx-max) is the
current defaults plus, per timestep, the fewest iterations on the accuracy plateau with the fewest
plateau line-search iterations and with 4: under vmap MJX's solver loop runs as long as its slowest
robot needs and its line search always runs all ls_iterations, so on a GPU the caps cost time even
where C MuJoCo's early exit makes them free. --reuse [JSON] takes the cpu rows from an earlier
tuning.json (default --out/tuning.json) instead of recomputing them and keeps its mjx columns for the
settings not measured again, so the mjx settings can be measured over several runs. Results:
--out/tuning.json (written after every setting, so an interrupted run keeps what it did) and
--out/table.md. Prints versions and device first, one table last. Timings are noisy on a shared
machine: compare rows of one run only.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import pathlib
import platform
import statistics
import time

import numpy as np
from _common import cpus, csv, header, planar_pairs, random_rates, throughput, timed, versions

import mjx_imagine as mi
from mjx_imagine import resources, terrain
from mjx_imagine.config import CONES, IMAGINED, PLANAR_PAIRS, REAL, parse_pair_caps

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "results" / "tuning"
CACHE = pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "mjx_imagine_tuning"
PERTURB = 1e-3  # rad on each motor joint for the floor row: about a joint encoder's error


@dataclasses.dataclass(frozen=True)
class Setting:
    timestep: float
    iterations: int
    ls_iterations: int
    cone: str = "pyramidal"
    role: str = "grid"  # grid | reference | real | floor
    max_geom_pairs: int = -1  # MJX's contact caps (Physics; C MuJoCo ignores them)
    max_contact_points: int = -1
    # Physics.chassis: the chassis's collider; "planar": the box, with planar.box_box (the default
    # from 2026-12-16 to 2026-12-17); "allplanar": with every planar.py function (PLANAR_PAIRS)
    chassis: str = "box"
    pair_caps: str = ""  # Physics.pair_caps as written, e.g. "box-box=4+capsule-box=8"

    @property
    def capped(self) -> bool:
        return self.max_geom_pairs != -1 or self.max_contact_points != -1

    @property
    def key(self) -> str:
        chassis = f"/{self.chassis}" if self.chassis != "box" else ""
        chassis += f"/{self.pair_caps}" if self.pair_caps else ""
        caps = f"/{self.max_geom_pairs}/{self.max_contact_points}" if self.capped or chassis else ""
        return f"{self.timestep:g}/{self.iterations}/{self.ls_iterations}/{self.cone}{caps}{chassis}"

    @property
    def label(self) -> str:
        c = "ell" if self.cone == "elliptic" else "pyr"
        caps = f", caps {self.max_geom_pairs}/{self.max_contact_points}" if self.capped else ""
        caps += {"box": "", "capsule": ", capsule chassis", "planar": ", planar box-box",
                 "allplanar": ", planar contacts"}[self.chassis]
        caps += f", pairs {self.pair_caps.replace('+', ' ')}" if self.pair_caps else ""
        tag = {"grid": "", "reference": " (reference)", "real": " (real world)",
               "floor": " (floor: reference, start off by 1e-3 rad)"}[self.role]
        return f"dt {self.timestep:g}, it {self.iterations}, ls {self.ls_iterations}, {c}{caps}{tag}"

    def physics(self):
        return mi.Physics(timestep=self.timestep, iterations=self.iterations,
                          ls_iterations=self.ls_iterations, max_geom_pairs=self.max_geom_pairs,
                          max_contact_points=self.max_contact_points,
                          chassis="capsule" if self.chassis == "capsule" else "box",
                          planar=planar_pairs(self.chassis),
                          pair_caps=parse_pair_caps(self.pair_caps),
                          # not a setting: the imagination's own Cholesky, within rounding of jax's
                          unrolled=IMAGINED.unrolled, cone=self.cone)


def setting_of(physics, role: str = "grid") -> Setting:
    """The Setting whose physics() is `physics` as C MuJoCo runs it (Setting.physics's inverse, for
    the knobs a Setting has: MJX's solver effort is physics.on_mjx's)."""
    chassis = {(): physics.chassis, ("box-box",): "planar", PLANAR_PAIRS: "allplanar"}.get(physics.planar)
    if chassis is None or (physics.planar and physics.chassis != "box"):
        raise ValueError(f"no setting has chassis {physics.chassis!r} with planar pairs {physics.planar}")
    return Setting(physics.timestep, physics.iterations, physics.ls_iterations, physics.cone, role,
                   physics.max_geom_pairs, physics.max_contact_points, chassis,
                   "+".join(f"{pair}={cap}" for pair, cap in physics.pair_caps))


# IMAGINED as C MuJoCo runs it (the cpu rows), and as MJX runs it (its solver: mjx_solver).
CURRENT = setting_of(IMAGINED)
CURRENT_MJX = setting_of(IMAGINED.on_mjx)


def parse_setting(text: str, role: str = "grid") -> Setting:
    """"0.005/8/8", "0.005/8/8/elliptic", with MJX's contact caps (max_geom_pairs,
    max_contact_points; -1 = none) "0.005/8/8/pyramidal/16/24", with another chassis collider
    "0.005/8/8/pyramidal/16/24/capsule" (or the box with planar.box_box: .../planar, and with all of
    planar.py's functions: .../allplanar), and with caps
    for single pairs of geom types (pairs.py) "0.005/4/4/pyramidal/16/8/box-box=4+capsule-box=8"."""
    parts = text.split("/")
    pair_caps = parts.pop() if len(parts) >= 7 and "=" in parts[-1] else ""
    if len(parts) not in (3, 4, 6, 7) or (pair_caps and len(parts) < 6):
        raise ValueError("a setting is TIMESTEP/ITERATIONS/LS_ITERATIONS[/CONE[/PAIRS/POINTS[/CHASSIS]"
                         f"[/PAIR_CAPS]]], got {text!r}")
    cone = parts[3] if len(parts) >= 4 else "pyramidal"
    if cone not in CONES:  # Physics.cone
        raise ValueError(f"cone must be pyramidal or elliptic, got {cone!r}")
    caps = (int(parts[4]), int(parts[5])) if len(parts) >= 6 else (-1, -1)
    chassis = parts[6] if len(parts) == 7 else "box"
    if chassis not in ("box", "capsule", "planar", "allplanar"):
        raise ValueError(f"chassis must be box, capsule, planar or allplanar, got {chassis!r}")
    return Setting(float(parts[0]), int(parts[1]), int(parts[2]), cone, role, *caps, chassis, pair_caps)


def grid(timesteps, iterations, ls_iterations, elliptic_timesteps, elliptic_ls) -> list[Setting]:
    out = [Setting(dt, it, ls) for dt in timesteps for it in iterations for ls in ls_iterations]
    out += [Setting(dt, it, ls, "elliptic") for dt in elliptic_timesteps for it in iterations
            for ls in elliptic_ls]
    return out


# ------------------------------------------------------------------------------------------------
# Start states


def start_state(terrain, spec: str, seed: int = 0):
    """The real world's state for a start spec: "0" = world.start; "X" = dropped at chassis x = X
    and settled; "Xm" = that, then one second at uniform random rates."""
    import mujoco

    from mjx_imagine import world

    model = world.real_world(terrain, REAL)
    moving = spec.endswith("m")
    x = float(spec[:-1] if moving else spec)
    data = world.start(model, x, world.drop_lift(terrain, x))
    if moving:
        data.ctrl[:] = np.random.default_rng([seed, round(x * 1000)]).uniform(-6, 6, 4)
        for _ in range(round(1.0 / model.opt.timestep)):
            mujoco.mj_step(model, data)
    data.time = 0.0
    return world.capture(data)


def describe_start(state) -> str:
    x, z, pitch = state.qpos[0], state.qpos[1] + 0.75, state.qpos[2]  # the chassis body sits at z 0.75
    speed = np.linalg.norm(state.qvel)
    return f"chassis x {x:.2f} m, z {z:.2f} m, pitch {pitch:+.2f} rad, |qvel| {speed:.1f}"


def start_meaning(spec: str) -> str:
    if spec == "0":
        return "world.start: the settled start"
    x = spec.rstrip("m")
    return f"dropped at x = {x}, settled 1 s" + (", then 1 s at random rates" if spec.endswith("m") else "")


def perturbed(state):
    """The state with each motor joint turned by PERTURB rad (qpos of the hinges after the root)."""
    qpos = state.qpos.copy()
    qpos[3:] += PERTURB
    return state._replace(qpos=qpos)


# ------------------------------------------------------------------------------------------------
# Imaginations of a setting


def make_imagination(terrain, setting: Setting, backend: str, nthread=None):
    """The imagination of a setting (its friction cone too: Physics.cone)."""
    return mi.Imagination(terrain, setting.physics(), backend, nthread=nthread)


def cache_path(terrain, setting: Setting, start: str, candidates: np.ndarray) -> pathlib.Path:
    h = hashlib.sha1()
    h.update(json.dumps(terrain.to_dict(), sort_keys=True).encode())
    h.update(f"{setting.key}|{setting.role}|{start}".encode())
    h.update(np.ascontiguousarray(candidates).tobytes())
    import mujoco

    h.update(mujoco.__version__.encode())
    return CACHE / f"{h.hexdigest()[:20]}.npz"


def run_cpu(terrain, setting: Setting, starts: dict, candidates, nthread, use_cache: bool):
    """Per start: (fitness, dx, flagged, wall s or None if cached)."""
    im = None
    out = {}
    try:
        for name, state in starts.items():
            path = cache_path(terrain, setting, name, candidates)
            if use_cache and path.exists():
                z = np.load(path)
                out[name] = (z["fitness"], z["dx"], z["flagged"], float(z["wall"]))
                continue
            if im is None:
                im = make_imagination(terrain, setting, "cpu", nthread)
            s = perturbed(state) if setting.role == "floor" else state
            t0 = time.perf_counter()
            res = im.imagine(s, candidates)
            wall = time.perf_counter() - t0
            out[name] = (res.fitness, res.dx, res.flagged, wall)
            if use_cache:
                path.parent.mkdir(parents=True, exist_ok=True)
                np.savez(path, fitness=res.fitness, dx=res.dx, flagged=res.flagged, wall=wall)
    finally:
        if im is not None:
            im.close()
    return out


# ------------------------------------------------------------------------------------------------
# Agreement with the reference


def agreement(ref_fit, ref_dx, fit, dx, flagged, top: int = 10) -> dict:
    """One start state's agreement of a setting's fitness with the reference's."""
    from scipy.stats import spearmanr

    ref_fit, fit = np.asarray(ref_fit, float), np.asarray(fit, float)
    best_ref = int(np.argmax(ref_fit))
    best = int(np.argmax(fit))
    top_ref = set(np.argsort(-ref_fit, kind="stable")[:top].tolist())
    top_set = set(np.argsort(-fit, kind="stable")[:top].tolist())
    ref_ok = np.isfinite(ref_dx) & (ref_fit > -1e5)
    ok = ref_ok & ~np.asarray(flagged) & np.isfinite(dx)
    worst_ref = float(np.min(ref_dx[ref_ok])) if ref_ok.any() else 0.0
    chosen = float(ref_dx[best]) if ref_ok[best] else worst_ref
    rho = spearmanr(ref_fit, fit).statistic
    return {
        "spearman": float(rho) if np.isfinite(rho) else 0.0,
        "top1": best == best_ref,
        "top10_hit": best_ref in top_set,
        "top10_overlap": len(top_ref & top_set) / top,
        "regret": float(ref_dx[best_ref]) - chosen,
        "mean_abs_dx_err": float(np.mean(np.abs(dx[ok] - ref_dx[ok]))) if ok.any() else float("nan"),
        "flagged": float(np.mean(flagged)),
    }


METRICS = ("spearman", "top1", "top10_hit", "top10_overlap", "regret", "mean_abs_dx_err", "flagged")


def summarise(per_start: dict) -> dict:
    vals = list(per_start.values())
    out = {m: float(np.mean([float(v[m]) for v in vals])) for m in METRICS}
    out["spearman_min"] = float(min(v["spearman"] for v in vals))
    return out


def solver_iterations(im, starts, candidates) -> dict:
    """Constraint-solver iterations per step (mean and max) over a sample of candidates stepped one
    by one with C MuJoCo: how many of the allowed iterations the solver really uses."""
    import mujoco

    from mjx_imagine import world

    m, d = im.model, mujoco.MjData(im.model)
    counts = []
    for state in starts.values():
        for rates in candidates:
            world.restore(m, d, state)
            d.ctrl[:] = rates
            for _ in range(im.nstep):
                mujoco.mj_step(m, d)
                counts.append(int(d.solver_niter[0]))
                if not np.all(np.isfinite(d.qvel)):
                    break
    counts = np.asarray(counts)
    return {"solver_iters_mean": float(counts.mean()), "solver_iters_max": int(counts.max())}


def time_settings(terrain, settings, starts, candidates, nthread, rounds, seed, sample):
    """cpu ISPS per setting key (one value per round; each round uses the next start state and a
    fresh order of settings) and solver-iteration counts."""
    names = list(starts)
    isps = {s.key: [] for s in settings}
    niter = {}
    rng = np.random.default_rng(seed + 2)
    for k in range(rounds):
        state = starts[names[k % len(names)]]
        for i in rng.permutation(len(settings)):
            setting = settings[i]
            im = make_imagination(terrain, setting, "cpu", nthread)
            try:
                if setting.key not in niter:
                    niter[setting.key] = solver_iterations(im, starts, candidates[:sample])
                im.imagine(state, candidates[:2 * nthread])  # wake the pool's threads
                t0 = time.perf_counter()
                im.imagine(state, candidates)
                isps[setting.key].append(len(candidates) / (time.perf_counter() - t0))
            finally:
                im.close()
    return isps, niter


# ------------------------------------------------------------------------------------------------
# mjx


def run_mjx(terrain, setting: Setting, starts: dict, candidates, reference, populations, repeats):
    """Throughput at each p (compile s from the first call) and agreement of the mjx fitness with the
    reference (the candidates padded into calls of the largest p)."""
    im = make_imagination(terrain, setting, "mjx")
    rng = np.random.default_rng(1)
    state0 = starts[next(s for s in starts if s != "0")] if len(starts) > 1 else next(iter(starts.values()))
    out = {"device": im.device, "throughput": {}}
    pmax = max(populations)
    for p in populations:
        rates = rng.uniform(-6, 6, (p, 4))
        first, wall, _ = timed(lambda: im.imagine(state0, rates), repeats)
        out["throughput"][str(p)] = throughput(p, im.nstep, wall, first)
        print(json.dumps({"mjx": setting.key, "population": p} | out["throughput"][str(p)]), flush=True)
    if reference is not None:
        per_start = {}
        n = len(candidates)
        for name, state in starts.items():
            fit, dx, flagged = np.empty(n), np.empty(n), np.empty(n, bool)
            for lo in range(0, n, pmax):
                chunk = candidates[lo:lo + pmax]
                pad = rng.uniform(-6, 6, (pmax - len(chunk), 4))
                res = im.imagine(state, np.concatenate([chunk, pad]))
                k = len(chunk)
                part = slice(lo, lo + k)
                fit[part], dx[part], flagged[part] = res.fitness[:k], res.dx[:k], res.flagged[:k]
            rf, rdx = reference[name]
            per_start[name] = agreement(rf, rdx, fit, dx, flagged)
        out["agreement"] = summarise(per_start)
        out["per_start"] = per_start
    im.close()
    return out


PLATEAU = 0.002  # Spearman within this of the best at the same timestep and cone: "converged" caps


def plateau(rows) -> set[str]:
    """Grid settings that flag nothing and reach their timestep's (and cone's) best Spearman within
    PLATEAU: where more solver iterations buy nothing."""
    grid_rows = [r for r in rows if r["role"] == "grid"]
    out = set()
    for r in grid_rows:
        peers = [o["spearman"] for o in grid_rows
                 if o["timestep"] == r["timestep"] and o["cone"] == r["cone"]]
        if r["flagged"] == 0 and r["spearman"] >= max(peers) - PLATEAU:
            out.add(r["key"])
    return out


def auto_mjx_settings(rows, limit: int) -> list[str]:
    """The current defaults (MJX's and C MuJoCo's solver), and per timestep (pyramidal) the fewest
    iterations on the accuracy plateau with the fewest plateau line-search iterations and with 4:
    the caps worth timing on MJX, where under vmap the solver loop runs as long as its slowest
    robot and the line search always runs its full ls_iterations."""
    grid_rows = [r for r in rows if r["role"] == "grid"]
    flat = plateau(rows)
    keys = [CURRENT_MJX.key, CURRENT.key]
    for dt in sorted({r["timestep"] for r in grid_rows}):
        on = [r for r in grid_rows if r["timestep"] == dt and r["cone"] == "pyramidal" and r["key"] in flat]
        if not on:
            continue
        it = min(r["iterations"] for r in on)
        ls = min(r["ls_iterations"] for r in on if r["iterations"] == it)
        keys += [Setting(dt, it, ls).key, Setting(dt, it, 4).key]
    out = []
    for k in keys:
        if k not in out and any(r["key"] == k for r in grid_rows):
            out.append(k)
    return out[:limit]


# ------------------------------------------------------------------------------------------------
# Output


def recommend(rows, speed_key="cpu_isps", slack: float = 0.02, noise: float = 0.15) -> dict | None:
    """The fastest grid setting that flags nothing, keeps Spearman within `slack` of the current
    default's and its top-10 hit rate; speeds within `noise` of the fastest count as ties, broken by
    Spearman (3 decimals) and then by the smaller iterations x ls_iterations. For mjx speeds the
    accuracy is the mjx backend's own (its agreement with the reference) where it was measured."""
    grid_rows = [r for r in rows if r["role"] == "grid" and r.get(speed_key)]

    def acc(r):
        m = (r.get("mjx") or {}).get("agreement") if speed_key == "mjx_isps" else None
        return m or r

    default = (CURRENT_MJX if speed_key == "mjx_isps" else CURRENT).key
    cur = next((r for r in grid_rows if r["key"] == default), None)
    if cur is None:
        return None
    ok = [r for r in grid_rows if acc(r)["flagged"] == 0
          and acc(r)["spearman"] >= acc(cur)["spearman"] - slack
          and acc(r)["top10_hit"] >= acc(cur)["top10_hit"] - 1e-9]
    if not ok:
        return None
    fastest = max(r[speed_key] for r in ok)
    ties = [r for r in ok if r[speed_key] >= (1 - noise) * fastest]
    return min(ties, key=lambda r: (-round(acc(r)["spearman"], 3), r["iterations"] * r["ls_iterations"],
                                    r["iterations"]))


def write_table(path, doc):
    rows = doc["rows"]
    mjx_ps = sorted({int(p) for r in rows for p in (r.get("mjx") or {}).get("throughput", {})})
    front = plateau(rows)
    lines = [
        f"Imagination settings against the reference ({doc['reference']}) on the "
        f"{doc['terrain']} course: {doc['candidates']} random candidates from each of "
        f"{len(doc['starts'])} start states; means over the start states. "
        f"cpu ISPS: cpu backend, {doc['nthread']} threads on {doc['cpu']}, median of "
        f"{doc.get('timing_rounds', '?')} round-robin rounds of {doc.get('timing_candidates', '?')} "
        "candidates."
        + (f" mjx: {doc.get('mjx_device')}." if mjx_ps else ""),
        "",
    ]
    if doc.get("start_states"):
        lines += ["Start states (real world, REAL):", ""]
        lines += [f"- `{k}` ({start_meaning(k)}): {v}" for k, v in doc["start_states"].items()] + [""]
    head = ["setting", "Spearman", "min Spearman", "top-1", "top-10 hit", "top-10 overlap", "regret m",
            "mean abs dx err m", "flagged %", "Spearman vs real", "solver its mean/max", "cpu ISPS"]
    for p in mjx_ps:
        head += [f"mjx ISPS p={p}", f"mjx compile s p={p}"]
    if mjx_ps:
        head.append("mjx Spearman")
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]

    def order(r):
        role = {"reference": 0, "floor": 1, "real": 2, "grid": 3}[r["role"]]
        return (role, r["timestep"], r["cone"], r["iterations"], r["ls_iterations"],
                r.get("max_geom_pairs", -1), r.get("max_contact_points", -1), r.get("chassis", "box"),
                r.get("pair_caps", ""))

    for r in sorted(rows, key=order):
        mark = " *" if r["key"] in front else ""
        cur = {CURRENT.key: " (current default)", CURRENT_MJX.key: " (current mjx default)"
               }.get(r["key"], "") if r["role"] == "grid" else ""
        cells = [f"{r['label']}{cur}{mark}", f"{r['spearman']:.3f}", f"{r['spearman_min']:.3f}",
                 f"{r['top1']:.2f}", f"{r['top10_hit']:.2f}", f"{r['top10_overlap']:.2f}",
                 f"{r['regret']:.3f}", f"{r['mean_abs_dx_err']:.3f}", f"{100 * r['flagged']:.1f}",
                 f"{r['spearman_vs_real']:.3f}" if "spearman_vs_real" in r else "-",
                 f"{r['solver_iters_mean']:.2f}/{r['solver_iters_max']}" if "solver_iters_mean" in r else "-",
                 f"{r['cpu_isps']:.0f}" if r.get("cpu_isps") else "-"]
        m = r.get("mjx") or {}
        for p in mjx_ps:
            t = m.get("throughput", {}).get(str(p))
            cells += [f"{t['isps']:.4g}", f"{t['compile_s']:.1f}"] if t else ["-", "-"]
        if mjx_ps:
            cells.append(f"{m['agreement']['spearman']:.3f}" if m.get("agreement") else "-")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"`*`: on its timestep's accuracy plateau (Spearman within {PLATEAU} of the best at that "
              "timestep and cone, nothing flagged): more solver iterations buy nothing there. "
              "regret: reference dx of the reference's best candidate minus that of the setting's best. "
              "floor: the reference against itself from starts off by 1e-3 rad per motor joint. "
              "Spearman vs real: against REAL instead of the reference. solver its: constraint-"
              "solver iterations per step actually used (C MuJoCo, a sample of candidates)."]
    for key, name in (("cpu_isps", "cpu"),) + ((("mjx_isps", "mjx"),) if mjx_ps else ()):
        rec = recommend(rows, key)
        if rec:
            lines.append(f"Rule (fastest on {name}, speeds within 15% counted as ties, that flags nothing "
                         f"and keeps Spearman within 0.02 and the top-10 hit rate of the current "
                         f"default{', by the mjx accuracy columns' if name == 'mjx' else ''}): "
                         f"{rec['label']}.")
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrain", default="rectangles")
    ap.add_argument("--starts", type=csv(str), default=["0", "2", "4", "6", "3m"],
                    help="start states: 0 = the settled start, X = dropped at x = X and settled, "
                         "Xm = that and one random second")
    ap.add_argument("--candidates", type=int, default=1000)
    ap.add_argument("--timesteps", type=csv(float), default=[0.0025, 0.005, 0.01])
    ap.add_argument("--iterations", type=csv(int), default=[1, 2, 4, 8, 16])
    ap.add_argument("--ls-iterations", type=csv(int), default=[1, 4, 8])
    ap.add_argument("--elliptic-timesteps", type=csv(float), default=[0.005],
                    help="timesteps at which the elliptic cone is tried too (empty: none)")
    ap.add_argument("--elliptic-ls", type=csv(int), default=[1, 8],
                    help="line-search iterations of the elliptic settings")
    ap.add_argument("--reference", default="0.001/100/50")
    ap.add_argument("--settings", type=csv(str), default=None,
                    help="explicit grid settings T/IT/LS[/CONE] instead of the product")
    ap.add_argument("--backend", default="cpu", help="cpu, mjx or cpu,mjx (accuracy is always cpu)")
    ap.add_argument("--populations", type=csv(int), default=None,
                    help="mjx populations for throughput (default 4096 on an accelerator, 16 on a CPU)")
    ap.add_argument("--mjx-settings", default="auto", help="auto, all, or a comma list of T/IT/LS[/CONE]")
    ap.add_argument("--mjx-max", type=int, default=8, help="at most this many auto mjx settings")
    ap.add_argument("--mjx-accuracy", action=argparse.BooleanOptionalAction, default=True,
                    help="also rank the candidates on mjx against the reference")
    ap.add_argument("--timing-candidates", type=int, default=200,
                    help="candidates per timed cpu call (the throughput phase)")
    ap.add_argument("--timing-rounds", type=int, default=5,
                    help="round-robin timing rounds over all settings (start states taken in turn)")
    ap.add_argument("--solver-sample", type=int, default=8,
                    help="candidates per start stepped one by one to count solver iterations")
    ap.add_argument("--repeats", type=int, default=3, help="steady mjx calls timed per population")
    ap.add_argument("--threads", type=int, default=None, help="cpu backend threads (default: all)")
    ap.add_argument("--reuse", nargs="?", const="", default=None, metavar="JSON",
                    help="take the cpu rows (and mjx rows not measured again) from an earlier "
                         "tuning.json (default: --out/tuning.json)")
    ap.add_argument("--no-cache", action="store_true",
                    help=f"do not read or write the fitness cache ({CACHE})")
    ap.add_argument("--table-only", action="store_true",
                    help="rewrite --out/table.md from --out/tuning.json and stop")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 2 starts, 50 candidates, 4 settings, a cheap reference")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    if args.quick:
        args.starts, args.candidates = ["0", "2"], 50
        args.timing_candidates, args.timing_rounds, args.solver_sample = 50, 2, 2
        args.settings = args.settings or ["0.005/8/8", "0.01/2/4", "0.005/2/1/elliptic", "0.0025/4/4"]
        args.reference = "0.0025/50/20"
    if args.table_only:
        path = pathlib.Path(args.out) / "tuning.json"
        doc = json.loads(path.read_text())
        if "start_states" not in doc:
            t = terrain.resolve(doc["terrain"])
            doc["start_states"] = {s: describe_start(start_state(t, s, doc["seed"])) for s in doc["starts"]}
            path.write_text(json.dumps(doc, indent=1) + "\n")
        write_table(path.parent / "table.md", doc)
        print((path.parent / "table.md").read_text())
        return
    backends = args.backend.split(",")
    if any(b not in ("cpu", "mjx") for b in backends):
        ap.error(f"--backend must be cpu, mjx or cpu,mjx, got {args.backend!r}")

    import jax

    named = [args.reference, *(args.settings or [])]
    named += [] if args.mjx_settings in ("auto", "all") else args.mjx_settings.split(",")
    try:
        for text in named:
            parse_setting(text).physics()
    except ValueError as e:
        ap.exit(2, f"tuning: {e}\n")
    ncpu = cpus()
    nthread = args.threads or ncpu
    cpu = f"{ncpu} cores ({resources.cpu_model() or platform.machine()})"
    device = header()

    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "tuning.json"
    t = terrain.resolve(args.terrain)
    candidates = random_rates(args.candidates, seed=args.seed)
    starts = {s: start_state(t, s, args.seed) for s in args.starts}
    described = {name: describe_start(s) for name, s in starts.items()}
    for name, d in described.items():
        print(f"start {name}: {d}", flush=True)
    reference = parse_setting(args.reference, "reference")
    real = Setting(REAL.timestep, REAL.iterations, REAL.ls_iterations, role="real")
    floor = dataclasses.replace(reference, role="floor")
    if args.settings:
        settings = [parse_setting(s) for s in args.settings]
    else:
        settings = grid(args.timesteps, args.iterations, args.ls_iterations, args.elliptic_timesteps,
                        args.elliptic_ls)
    doc = {"versions": {k: v for k, v in versions().items() if k in ("python", "jax", "mujoco")},
           "terrain": args.terrain, "starts": args.starts, "candidates": args.candidates,
           "seed": args.seed, "reference": reference.key, "cpu": cpu, "nthread": nthread,
           "device": device, "start_states": described, "timing_rounds": args.timing_rounds,
           "timing_candidates": args.timing_candidates, "rows": []}

    if args.reuse is not None:
        reuse_path = pathlib.Path(args.reuse) if args.reuse else json_path
        if not reuse_path.exists():
            ap.error(f"--reuse needs {reuse_path}")
        old = json.loads(reuse_path.read_text())
        same = all(old.get(k) == doc[k] for k in ("terrain", "starts", "candidates", "seed", "reference"))
        if not same:
            ap.error(f"--reuse: {reuse_path} was made with other terrain/starts/candidates/seed/reference")
        for k in ("rows", "cpu", "nthread", "timing_rounds", "timing_candidates", "mjx_device"):
            if k in old:
                doc[k] = old[k]
    use_cache = not args.no_cache

    def save():
        json_path.write_text(json.dumps(doc, indent=1) + "\n")
        write_table(out_dir / "table.md", doc)

    # The reference (always, mjx agreement needs its fitness; cached after the first run).
    t0 = time.perf_counter()
    print(f"reference {reference.key} ...", flush=True)
    ref_res = run_cpu(t, reference, starts, candidates, nthread, use_cache)
    reference_fd = {s: (ref_res[s][0], ref_res[s][1]) for s in starts}

    if args.reuse is None:
        # Accuracy: every setting's fitness on all N candidates from every start (cached).
        order = np.random.default_rng(args.seed + 1).permutation(len(settings))
        todo = [reference, real, floor] + [settings[i] for i in order]
        real_res = run_cpu(t, real, starts, candidates, nthread, use_cache)
        for i, setting in enumerate(todo):
            res = {"reference": ref_res, "real": real_res}.get(setting.role) or run_cpu(
                t, setting, starts, candidates, nthread, use_cache)
            per_start = {s: agreement(ref_res[s][0], ref_res[s][1], *res[s][:3]) for s in starts}
            vs_real = {s: agreement(real_res[s][0], real_res[s][1], *res[s][:3]) for s in starts}
            walls = [res[s][3] for s in starts]
            r = {"key": setting.key, "role": setting.role, "label": setting.label,
                 **dataclasses.asdict(setting), **summarise(per_start),
                 "spearman_vs_real": float(np.mean([v["spearman"] for v in vs_real.values()])),
                 "regret_vs_real": float(np.mean([v["regret"] for v in vs_real.values()])),
                 "accuracy_call_isps": args.candidates / statistics.median(walls),
                 "per_start": per_start}
            doc["rows"].append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "per_start"}), flush=True)
            print(f"  [{i + 1}/{len(todo)}] {time.perf_counter() - t0:.0f} s", flush=True)
            save()
        # Throughput: round-robin over the settings, so that load drift hits them all alike.
        timed = [reference, real] + settings
        print(f"timing {len(timed)} settings x {args.timing_rounds} rounds of "
              f"{args.timing_candidates} candidates ...", flush=True)
        isps, niter = time_settings(t, timed, starts, candidates[:args.timing_candidates], nthread,
                                    args.timing_rounds, args.seed, args.solver_sample)
        for r in doc["rows"]:
            k = r["key"]
            r["cpu_isps"] = statistics.median(isps[k])
            r["cpu_isps_rounds"] = isps[k]
            r |= niter[k]
        print(f"  timed in {time.perf_counter() - t0:.0f} s", flush=True)
        save()

    if "mjx" in backends:
        on_cpu = jax.default_backend() == "cpu"
        pops = args.populations or ([16] if on_cpu else [4096])
        rows = doc["rows"]
        if args.mjx_settings == "auto":
            keys = auto_mjx_settings(rows, args.mjx_max)
        elif args.mjx_settings == "all":
            keys = [r["key"] for r in rows if r["role"] == "grid"]
        else:
            keys = [parse_setting(s).key for s in args.mjx_settings.split(",")]
        print(f"mjx settings: {', '.join(keys)}; populations {pops}", flush=True)
        for key in keys:
            setting = parse_setting(key)
            r = next((r for r in rows if r["key"] == key and r["role"] == "grid"), None)
            if r is None and setting.capped:
                # C MuJoCo ignores the caps and the planar functions: the cpu columns are the plain setting's.
                plain = dataclasses.replace(setting, max_geom_pairs=-1, max_contact_points=-1, pair_caps="",
                                            chassis="capsule" if setting.chassis == "capsule" else "box")
                base = next((r for r in rows if r["key"] == plain.key and r["role"] == "grid"), None)
                if base is not None:
                    r = {k: v for k, v in base.items() if k not in ("mjx", "mjx_isps")}
                    r |= {"key": key, "label": setting.label, **dataclasses.asdict(setting),
                          "cpu_columns_from": plain.key}
                    rows.append(r)
            if r is None:
                print(f"  {key}: not in the cpu rows; skipped", flush=True)
                continue
            m = run_mjx(t, setting, starts, candidates, reference_fd if args.mjx_accuracy else None,
                        pops, args.repeats)
            r["mjx"] = m
            r["mjx_isps"] = m["throughput"][str(max(pops))]["isps"]
            doc["mjx_device"] = m["device"]
            print(json.dumps({"mjx": key, "agreement": m.get("agreement")}), flush=True)
            save()
    save()
    print(f"wrote {json_path} and {out_dir / 'table.md'} in {time.perf_counter() - t0:.0f} s")
    print()
    print((out_dir / "table.md").read_text())


if __name__ == "__main__":
    main()
