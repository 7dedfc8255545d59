"""Many episodes advanced together on the mjx backend: each real second, the imagined populations of
every episode (different terrains, seeds, trials) are stacked in one MJX call; each episode's real
world is still stepped by its own C MuJoCo model.

All episodes of a group share one compiled program: the same search and (g, p), and one obstacle
slot layout wide enough for all their terrains; each episode's obstacle window (geom positions and
sizes, traced fields) rides along the episode axis of a vmap.
"""

from __future__ import annotations

import functools
import sys
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mjx_imagine import imagine, planner
from mjx_imagine import window as windowing
from mjx_imagine.planner import Cycle, Episode, PlanConfig
from mjx_imagine.terrain import Terrain

WINDOW_FIELDS = ("geom_pos", "geom_size", "geom_rbound", "geom_aabb")


@functools.partial(jax.jit, static_argnames=("algo", "generations", "population", "steps_per_frame",
                                             "sharding"))
def plan_cycles_mjx(mx, fields, d0, keys, seeds, masks, algo: str, generations: int,
                    population: int, steps_per_frame: int, sharding=None):
    """plan_cycle_mjx vmapped over E episodes: fields (each (E, ...)), d0 (an mjx.Data with a
    leading E axis), keys (E,), seeds (E, p, 4), masks (E, p)."""

    def one(f, d, k, s, m):
        return planner.plan_cycle_mjx(mx.replace(**f), d, k, s, m, algo, generations, population,
                                      steps_per_frame, sharding)

    return jax.vmap(one)(fields, d0, keys, seeds, masks)


def _group_key(config: PlanConfig):
    return (config.algo, config.generations, config.population, config.imagined_physics)


def run_batched(jobs: list[tuple[Terrain, PlanConfig]],
                progress: Callable[[str], None] | None = None,
                on_record: Callable[[int, dict], None] | None = None,
                devices: int | None = None) -> list[dict]:
    """Runs every (terrain, config) episode; returns their records in the order given.

    Episodes are grouped by (search, g, p, imagined physics); within a group they advance in
    lockstep, one batched planning call per real second. on_record(index, record) is called the
    moment an episode ends (so a sweep can save it at once)."""
    for _, config in jobs:
        if config.calibrate:
            raise ValueError("calibration changes an episode's own model: run it unbatched")
    records: list[dict | None] = [None] * len(jobs)
    groups: dict = {}
    for i, (_, config) in enumerate(jobs):
        groups.setdefault(_group_key(config), []).append(i)
    for indices in groups.values():
        for i, record in _run_group([jobs[i] for i in indices], progress, devices):
            records[indices[i]] = record
            if on_record is not None:
                on_record(indices[i], record)
    return records


def _run_group(jobs, progress, devices):
    config0 = jobs[0][1]
    slots = [windowing.slots_for(t) for t, _ in jobs]
    slots = (max(s[0] for s in slots), max(s[1] for s in slots))
    # One imagination (model, template, sharding) for the whole group; each episode its window.
    im = imagine.Imagination(jobs[0][0], config0.imagined_physics, "mjx", devices=devices,
                             window=windowing.HALF_WIDTH, slots=slots)
    windows = [windowing.Window(t, im.model, windowing.HALF_WIDTH) for t, _ in jobs]
    episodes = [Episode(t, c) for t, c in jobs]
    p, reported = config0.population, set()
    t_start = time.perf_counter()
    while True:
        live = [i for i, e in enumerate(episodes) if not e.done]
        for i, e in enumerate(episodes):
            if e.done and i not in reported:
                reported.add(i)
                yield i, e.record("mjx", f"{im.device} (batched: {len(episodes)} episodes)",
                                  im.devices)
        if not live:
            return
        requests = {i: episodes[i].begin() for i in live}
        planned = [i for i in live if requests[i] is not None]
        cycles, wall = {}, 0.0
        if planned:
            t0 = time.perf_counter()
            cycles = _plan(im, windows, episodes, requests, planned, config0, p)
            wall = (time.perf_counter() - t0) / len(planned)
        for i in live:
            episodes[i].finish(cycles.get(i), wall if i in cycles else 0.0)
        if progress is not None:
            done = sum(e.done for e in episodes)
            progress(f"batched {config0.algo} {config0.generations}x{p}: {done}/{len(episodes)} "
                     f"episodes done, {time.perf_counter() - t_start:.0f} s")


def _plan(im, windows, episodes, requests, planned, config, p) -> dict[int, Cycle]:
    """One batched planning call over all episodes of the group (fixed E: episodes without a
    request repeat a planned one's inputs and their results are dropped, so E never recompiles)."""
    E = len(episodes)
    order = [i if requests.get(i) is not None else planned[0] for i in range(E)]
    fields = {k: [] for k in WINDOW_FIELDS}
    starts, keys, seeds, masks = [], [], [], []
    dtype = im.mx.geom_pos.dtype
    for i in order:
        r = requests[i]
        x = float(r.state.qpos[0] + im.offset[0])
        for k, v in windows[i].fields(x).items():
            fields[k].append(np.asarray(v))
        starts.append(imagine.mjx_start(im.mx, im.template, r.state))
        keys.append(r.key)
        s, m = planner.seed_arrays(r.seeds, p)
        seeds.append(s)
        masks.append(m)
    fields = {k: jnp.asarray(np.stack(v), dtype) for k, v in fields.items()}
    d0 = jax.tree.map(lambda *xs: jnp.stack(xs), *starts)
    args = im.place((fields, d0, jnp.stack(keys), jnp.stack(seeds), jnp.stack(masks)))
    out = plan_cycles_mjx(im.mx, *args, config.algo, config.generations, p, im.steps_per_frame,
                          im.sharding)
    out = [np.asarray(a, np.float64) for a in out]
    return {i: Cycle(out[0][i], float(out[1][i]), out[2][i], out[3][i], out[4][i], out[5][i])
            for i in planned}


def stderr_progress(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
