"""Running the grid's runs on this machine: one run from its terrain file (run_task, in a worker
process or in the parent), its trials.jsonl row (finish_row), a pool of spawned worker processes, and
the mjx backend's batched runner that advances every episode together. Each ended run is handed to an
on_done callback in the parent, which alone records it. ray_executor.py runs the same tasks on a Ray
cluster."""

from __future__ import annotations

import hashlib
import os
import pathlib
import signal
import time
import traceback

from mjx_imagine.io import write_json
from mjx_imagine.studies.trials.grid import FORMAT, Run, Sweep


def threads_per_run(workers: int, runs: int) -> int:
    """The CPU threads each run gets: the cores shared out among the runs in parallel."""
    return max(1, (os.cpu_count() or 1) // max(1, min(workers, runs or 1)))


def make_tasks(out: pathlib.Path, sweep: Sweep, todo: list[Run], moves_dir: pathlib.Path | None,
               threads: int, session: str) -> list[dict]:
    """What a worker needs to run each of `todo` (picklable: it crosses to spawned processes),
    with the part of its trials.jsonl row known before it runs."""
    tasks = []
    for r in todo:
        tpath = sweep.course_path(out, r.terrain, r.trial)
        moves_path = None if moves_dir is None else moves_dir / f"{r.stem}.json"
        moves_ref = None
        if moves_path is not None:
            moves_ref = (str(moves_path.relative_to(out)) if moves_path.is_relative_to(out)
                         else str(moves_path.resolve()))
        tasks.append({
            "config": sweep.plan_config(r), "threads": threads,
            "terrain_path": str(tpath), "moves_path": None if moves_path is None else str(moves_path),
            "moves_ref": moves_ref,
            "row": {"format": FORMAT, "key": r.key, "config": r.config,
                    "generations": r.generations, "population": r.population,
                    "terrain": r.terrain, "trial": r.trial,
                    "terrain_seed": sweep.terrain_seed(r.trial),
                    "terrain_file": str(tpath.relative_to(out)), "terrain_sha256": None,
                    "algo": r.algo, "seed": sweep.terrain_seed(r.trial), "session": session}})
    return tasks


def episode(task: dict, terrain_file: bytes) -> tuple[dict, dict]:
    """Runs one grid run on the terrain whose file holds `terrain_file`; returns its row so far and
    run_episode's record (finish_row completes the one and saves the other). Raises what the run
    raises."""
    from mjx_imagine import terrain
    from mjx_imagine.imagination import imagine
    from mjx_imagine.planning.episode import run_episode

    row = dict(task["row"])
    row["terrain_sha256"] = hashlib.sha256(terrain_file).hexdigest()  # the file this run loads
    t = terrain.loads(terrain_file, task["terrain_path"])
    config = task["config"]
    im = imagine.Imagination(t, config.imagined_physics, config.backend, nthread=task["threads"],
                             robot=config.robot, task=config.task)
    try:
        rec = run_episode(t, config, imagination=im)
    finally:
        im.close()
    return row, rec


def run_task(task: dict) -> dict:
    """Runs one grid run from its terrain file; returns its trials.jsonl row (or {"error": ...})."""
    try:
        row, rec = episode(task, pathlib.Path(task["terrain_path"]).read_bytes())
        return finish_row(task, row, rec)
    except Exception:  # noqa: BLE001 - reported to the parent, which records it and goes on
        return {"error": traceback.format_exc(), "key": task["row"]["key"]}


def finish_row(task: dict, row: dict, rec: dict) -> dict:
    """The trials.jsonl row of a finished run (and its per-move file, if kept)."""
    moves = rec["moves"]
    row.update({
        "backend": rec["backend"], "device": rec["device"],
        "course_length": rec["course_length"], "max_seconds": rec["max_seconds"],
        "finished": rec["finished"], "real_seconds": rec["real_seconds"],
        "wall_seconds": round(rec["wall_seconds"], 3),
        "planning_wall_seconds": round(rec["planning_wall_seconds"], 3),
        "stuck_events": rec["stuck_events"], "moves": len(moves),
        "planned_moves": sum(m["kind"] == "plan" for m in moves),
        "recovery_moves": sum(m["kind"] == "recovery" for m in moves),
        "final_x": moves[-1]["x"] if moves else None,
        "mean_abs_dx_error": rec["fidelity"]["mean_abs_dx_error"],
    })
    if task["moves_path"] is not None:
        path = pathlib.Path(task["moves_path"])
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json(path, rec | {"trial_key": row["key"]}, compact=True)
    row["moves_file"] = task["moves_ref"]
    return row


def _execute_batched(tasks: list[dict], on_done) -> None:
    """The mjx backend: every episode of the sweep advanced together, the imagined robots of all of
    them on one axis of one MJX call per generation (see planning/batched.py); each run is recorded as
    it ends."""
    from mjx_imagine.planning import batched as episodes

    jobs, rows = batched_jobs(tasks, [pathlib.Path(t["terrain_path"]).read_bytes() for t in tasks])
    episodes.run_batched(jobs, progress=episodes.stderr_progress,
                         on_record=lambda i, rec: on_done(finish_row(tasks[i], rows[i], rec)))


def batched_jobs(tasks: list[dict], terrain_files: list[bytes]) -> tuple[list, list[dict]]:
    """The batched runner's (terrain, config) jobs of `tasks`, each on the terrain whose file holds
    its `terrain_files` entry, and their rows so far."""
    from mjx_imagine import terrain

    jobs, rows = [], []
    for task, data in zip(tasks, terrain_files, strict=True):
        jobs.append((terrain.loads(data, task["terrain_path"]), task["config"]))
        rows.append(dict(task["row"], terrain_sha256=hashlib.sha256(data).hexdigest()))
    return jobs, rows


# A run's JAX work is a handful of tiny array ops per generation: one XLA thread per worker keeps
# N workers from oversubscribing the cores (set XLA_FLAGS yourself to override).
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _worker_init():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    os.environ.setdefault("XLA_FLAGS", WORKER_XLA_FLAGS)
    # If the parent dies without stopping the pool (SIGKILL), stop too: nobody would record our run.
    import threading

    parent = os.getppid()

    def watch():
        while True:
            time.sleep(2.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _execute_pool(tasks: list[dict], workers: int, on_done) -> None:
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            on_done(run_task(task))
        return
    import multiprocessing

    # spawn, not fork: fork copies none of the parent's threads (JAX's among them) but all their locks.
    pool = multiprocessing.get_context("spawn").Pool(min(workers, len(tasks)),
                                                     initializer=_worker_init)
    try:
        for result in pool.imap_unordered(run_task, tasks, chunksize=1):
            on_done(result)
        pool.close()
        pool.join()
    finally:
        pool.terminate()  # on an early exit: stop the runs in flight (they are not recorded)
        pool.join()


def execute(tasks: list[dict], backend: str, workers: int, unbatched: bool, on_done) -> None:
    """Runs every task, calling on_done(row) in this process as each ends: on the mjx backend all
    together in one batched runner unless `unbatched`, else one by one or in `workers` processes."""
    if backend == "mjx" and not unbatched and tasks:
        _execute_batched(tasks, on_done)
    else:
        _execute_pool(tasks, workers, on_done)
