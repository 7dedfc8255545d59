"""python -m mjx_imagine.trials: the paper's trials (Table I, its U tests and Fig. 5) from one command.

    python -m mjx_imagine.trials --out runs/trials --workers 2      # the paper's grid: 480 runs
    python -m mjx_imagine.trials --configs 30x5,2x30 --terrains flat,spheres --algos random,de \\
        --trials 3 --out runs/small
    python -m mjx_imagine.trials report runs/small                  # tables, tests, figures again

A run is one (config g x p, terrain, trial, search). The grid is configs x terrains x trials x algos;
the default is the paper's: 4x5, 30x5, 2x30, 30x30 on flat, rectangles, spheres, alternator with
random, de and pso, 10 trials. Trial i has seed `--seed + i`: its terrain of each kind is generated
once from that seed, saved as OUT/terrains/<kind>-<seed>.json, and every search and config of the
trial loads that same file (the paper's save-and-reload). The planner's seed is the trial's seed too,
so the searches of a trial start from the same PRNG key.

OUT holds:
  sweep.json      the grid definition; resuming with different grid flags is refused (exit 2),
                  but a cpu sweep ignores MJX's contact caps, which C MuJoCo does not use
  terrains/       the trials' terrain files
  trials.jsonl    one JSON line per ended run, appended, flushed and fsynced the moment it ends; the
                  parent process alone writes it, so rerunning the same command resumes: only runs
                  missing from it are run, a killed sweep loses at most the runs in flight, and a run
                  is never recorded twice (reading also dedupes on the key and skips a torn last line)
  sessions.jsonl  one line per sweep session (machine, workers, start, end): the sweep's wall time
  errors.jsonl    runs that raised (not recorded as runs: a rerun retries them)
  runs/           each run's full record (run.json format, per-move), unless --moves-dir/--no-moves
  table.md, table.csv, stats.json, fig5_pdf.png, boxplots.png, report.md   (written by `report`,
                  which also runs at the end of every sweep)

Unfinished runs (the robot had not crossed the finish line at --max-seconds) are recorded with
finished = false and never counted as finished: the table's mean and median real seconds and the
skewness and density are over finished runs, with the success rate beside them. The U tests are
computed twice: primary, every run with an unfinished run entered at the cap (a censored value; as the
cap is common and every finished time lies below it, the ranks are exact except for ties among the
unfinished), and finished runs only (unfinished excluded, their count reported).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import os
import pathlib
import platform
import signal
import sys
import time
import traceback
import uuid

from mjx_imagine import cli
from mjx_imagine.config import BACKENDS, MJX_ONLY, describe
from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_dir, write_json

FORMAT = "mjx_imagine.trials/1"
PAPER_CONFIGS = ((4, 5), (30, 5), (2, 30), (30, 30))
PAPER_TERRAINS = ("flat", "rectangles", "spheres", "alternator")
PAPER_ALGOS = ("random", "de", "pso")
PAPER_TRIALS = 10
DEFAULT_OUT = "runs/trials"

# Table I of the paper: mean real seconds to the finish over 10 trials, keyed (g x p, terrain, search).
# The extracted table prints its first block as "5 4"; Sect. V-A names it g = 4, p = 5.
PAPER_TABLE = {
    ("4x5", "flat", "random"): 18.43, ("4x5", "flat", "de"): 31.38, ("4x5", "flat", "pso"): 24.8,
    ("4x5", "rectangles", "random"): 143.12,
    ("30x5", "flat", "random"): 13.6, ("30x5", "flat", "de"): 16.77, ("30x5", "flat", "pso"): 17.29,
    ("30x5", "rectangles", "random"): 46.34, ("30x5", "rectangles", "de"): 51.01,
    ("30x5", "rectangles", "pso"): 62.79,
    ("30x5", "spheres", "random"): 28.99, ("30x5", "spheres", "de"): 28.56,
    ("30x5", "spheres", "pso"): 27.42,
    ("2x30", "flat", "random"): 22.17, ("2x30", "flat", "de"): 24.33, ("2x30", "flat", "pso"): 28.4,
    ("2x30", "rectangles", "random"): 115.0, ("2x30", "rectangles", "de"): 90.43,
    ("2x30", "rectangles", "pso"): 144.13,
    ("2x30", "spheres", "random"): 43.0, ("2x30", "spheres", "de"): 38.17,
    ("2x30", "spheres", "pso"): 45.73,
    ("2x30", "alternator", "random"): 210.2, ("2x30", "alternator", "de"): 248.23,
    ("2x30", "alternator", "pso"): 214.9,
    ("30x30", "flat", "random"): 18.08, ("30x30", "flat", "de"): 17.05,
    ("30x30", "flat", "pso"): 17.51,
    ("30x30", "rectangles", "random"): 67.36, ("30x30", "rectangles", "de"): 82.56,
    ("30x30", "rectangles", "pso"): 101.47,
    ("30x30", "spheres", "random"): 36.0, ("30x30", "spheres", "de"): 41.85,
    ("30x30", "spheres", "pso"): 46.95,
    ("30x30", "alternator", "random"): 132.55, ("30x30", "alternator", "de"): 146.5,
    ("30x30", "alternator", "pso"): 130.71,
}
PAPER_P = {"de": 0.378, "pso": 0.241}  # one-sided Mann-Whitney U, random vs each CI search
PAPER_SKEW = {"random": 2.13, "de": 2.16, "pso": 3.77}
ALPHA = 0.05

# A run's cost in the ETA: imagined robot-seconds per move (g x p) plus the real world's and the
# search's fixed share per move, measured on a 2-core CPU as worth about 25 imagined robot-seconds.
FIXED_COST = 25

WALL_FIELDS = ("wall_seconds", "planning_wall_seconds", "session", "ended_at", "device", "load_average")


@dataclasses.dataclass(frozen=True)
class Run:
    """One run of the grid."""

    generations: int
    population: int
    terrain: str
    trial: int
    algo: str

    @property
    def config(self) -> str:
        return f"{self.generations}x{self.population}"

    @property
    def key(self) -> str:
        return f"{self.config}/{self.terrain}/{self.trial}/{self.algo}"

    @property
    def stem(self) -> str:
        return f"{self.config}-{self.terrain}-t{self.trial}-{self.algo}"

    @property
    def cost(self) -> int:
        return self.generations * self.population + FIXED_COST


# ------------------------------------------------------------------------------------------------
# Flags


def parse_configs(text: str) -> tuple[tuple[int, int], ...]:
    """'30x5,2x30' -> ((30, 5), (2, 30)): g x p pairs, each >= 1, no repeats."""
    out = []
    for item in text.split(","):
        g, sep, p = item.strip().lower().partition("x")
        if not sep or not g.isdigit() or not p.isdigit() or int(g) < 1 or int(p) < 1:
            raise argparse.ArgumentTypeError(
                f"{item.strip()!r} is not a config GxP with integers G, P >= 1 (e.g. 30x5)")
        out.append((int(g), int(p)))
    if len(set(out)) != len(out):
        raise argparse.ArgumentTypeError(f"{text!r} repeats a config")
    return tuple(out)


def _names(choices, what):
    def parse(text):
        names = tuple(n.strip() for n in text.split(","))
        for n in names:
            if n not in choices:
                raise argparse.ArgumentTypeError(
                    f"unknown {what} {n!r} (choose from {', '.join(choices)})")
        if len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"{text!r} repeats a {what}")
        return names

    return parse


def _nonnegative_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an int") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 0")
    return v


def build_parser():
    from mjx_imagine import terrain
    from mjx_imagine.cli import plan
    from mjx_imagine.planning import search

    p = cli.Parser(
        prog="python -m mjx_imagine.trials", description=__doc__.split("\n")[0],
        epilog="python -m mjx_imagine.trials report DIR rewrites DIR's tables, tests, figures and "
               "report.md from its trials.jsonl.")
    default_configs = ",".join(f"{g}x{q}" for g, q in PAPER_CONFIGS)
    p.add_argument("--configs", type=parse_configs, default=PAPER_CONFIGS,
                   help=f"generations x population pairs GxP (default {default_configs})")
    p.add_argument("--terrains", type=_names(terrain.KINDS, "terrain kind"), default=PAPER_TERRAINS,
                   help=f"terrain kinds (default {','.join(PAPER_TERRAINS)}; "
                        f"choose from {','.join(terrain.KINDS)})")
    p.add_argument("--algos", type=_names(tuple(search.SEARCHES), "algo"), default=PAPER_ALGOS,
                   help=f"searches (default {','.join(PAPER_ALGOS)})")
    p.add_argument("--trials", type=cli.positive_int, default=PAPER_TRIALS,
                   help=f"trials, each with its own terrains (default {PAPER_TRIALS})")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="trial i uses seed SEED + i for its terrains and its planner (default 0)")
    p.add_argument("--length", type=cli.positive_float, default=None,
                   help="course length L_x in m for every terrain (default: each generator's, 8 m)")
    p.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="imagination backend (default auto: mjx on an accelerator, else cpu)")
    p.add_argument("--max-seconds", type=cli.positive_float, default=300.0,
                   help="time cap of every run in real seconds (default 300)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--workers", type=cli.positive_int, default=1,
                   help="runs in parallel processes (default 1); the CPU threads are shared out")
    p.add_argument("--unbatched", action="store_true",
                   help="mjx backend: run episodes one by one instead of advancing them together")
    p.add_argument("--memory", type=_nonnegative_int, default=0,
                   help="K favourite motions seeded into every planning cycle (default 0: off)")
    p.add_argument("--warm-start", action="store_true",
                   help="seed each planning cycle with the previous cycle's winner")
    moves = p.add_mutually_exclusive_group()
    moves.add_argument("--moves-dir", default=None,
                       help="where each run's full per-move record goes (default OUT/runs)")
    moves.add_argument("--no-moves", action="store_true", help="keep no per-move records")
    p.add_argument("--no-report", action="store_true", help="skip the report at the end")
    plan.physics_arguments(p)
    return p


def build_report_parser():
    p = cli.Parser(prog="python -m mjx_imagine.trials report",
                   description="tables, U tests, figures and report.md of a sweep folder")
    p.add_argument("dir", help="a sweep's output folder (holds trials.jsonl)")
    return p


# ------------------------------------------------------------------------------------------------
# The sweep


@dataclasses.dataclass(frozen=True)
class Sweep:
    """Everything the grid is, as validated flags."""

    configs: tuple[tuple[int, int], ...]
    terrains: tuple[str, ...]
    algos: tuple[str, ...]
    trials: int
    seed: int
    length: float | None
    backend: str
    max_seconds: float
    memory: int
    warm_start: bool
    real_physics: object
    imagined_physics: object

    def definition(self) -> dict:
        """What sweep.json stores: the grid and everything that changes a run's outcome."""

        return {
            "format": FORMAT,
            "configs": [f"{g}x{p}" for g, p in self.configs],
            "terrains": list(self.terrains),
            "algos": list(self.algos),
            "trials": self.trials,
            "seed": self.seed,
            "length": self.length,
            "backend": self.backend,
            "max_seconds": self.max_seconds,
            "memory": self.memory,
            "warm_start": self.warm_start,
            "physics": {"real": describe(self.real_physics),
                        "imagined": describe(self.imagined_physics)},
        }

    def runs(self) -> list[Run]:
        """Trial-major, so a sweep stopped part-way has whole trials across the grid."""
        return [Run(g, p, kind, trial, algo) for trial in range(self.trials)
                for g, p in self.configs for kind in self.terrains for algo in self.algos]

    def terrain_seed(self, trial: int) -> int:
        return self.seed + trial

    def plan_config(self, run: Run):
        from mjx_imagine.config import PlanConfig

        return PlanConfig(
            algo=run.algo, generations=run.generations, population=run.population,
            seed=self.terrain_seed(run.trial), backend=self.backend, max_seconds=self.max_seconds,
            real_physics=self.real_physics, imagined_physics=self.imagined_physics,
            memory=self.memory, warm_start=self.warm_start)


def sweep_from(args) -> Sweep:
    """Validates the flags; raises BadInput naming the first problem."""
    from mjx_imagine import terrain
    from mjx_imagine.cli import plan

    real, imagined = plan.physics_from(args)
    if args.length is not None and not terrain.START_CLEARANCE < args.length <= terrain.MAX_LENGTH:
        raise InputError(f"--length {args.length} is out of range "
                           f"({terrain.START_CLEARANCE}, {terrain.MAX_LENGTH}] m")
    if args.memory:
        try:
            pass  # REWRITE-EMPTY# noqa: F401
        except ImportError as e:
            raise InputError(f"--memory needs mjx_imagine.memory, which cannot be imported: {e}")
    sweep = Sweep(args.configs, args.terrains, args.algos, args.trials, args.seed, args.length,
                  args.backend, args.max_seconds, args.memory, args.warm_start, real, imagined)
    for g, p in sweep.configs:
        for algo in sweep.algos:
            try:
                sweep.plan_config(Run(g, p, sweep.terrains[0], 0, algo))
            except ValueError as e:
                raise InputError(f"config {g}x{p} with {algo}: {e}") from None
    return sweep


def _describe_difference(stored: dict, wanted: dict) -> str:
    keys = [k for k in sorted(set(stored) | set(wanted)) if stored.get(k) != wanted.get(k)]
    k = keys[0]
    return f"{k} is {json.dumps(stored.get(k))} there, {json.dumps(wanted.get(k))} here"


def check_resume(out: pathlib.Path, definition: dict) -> bool:
    """True when OUT already holds this sweep; raises BadInput when it holds another or is not a
    sweep folder (an empty or missing folder starts a new sweep)."""
    spec = out / "sweep.json"
    if not spec.exists():
        if out.is_dir() and any(p.name != ".lock" for p in out.iterdir()):
            raise InputError(f"{str(out)!r} is not empty and holds no sweep.json; "
                               f"give a new or empty --out")
        return False
    try:
        stored = json.loads(spec.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read {spec}: {e}") from None
    if not isinstance(stored, dict) or stored.get("format") != FORMAT:
        raise InputError(f"{spec} is not a {FORMAT} sweep definition")
    stored = {k: v for k, v in stored.items() if k in definition}
    wanted = json.loads(json.dumps(definition))
    if wanted.get("backend") in ("cpu", "warp"):  # MJX's contact caps change nothing C MuJoCo or Warp computes

        for d in (stored, wanted):
            for name in MJX_ONLY:
                d.get("physics", {}).get("imagined", {}).pop(name, None)
    if stored != wanted:
        raise InputError(
            f"{out} holds a different sweep ({_describe_difference(stored, wanted)}); rerun it with "
            f"its own flags to resume, or give another --out")
    return True


def terrain_path(out: pathlib.Path, kind: str, seed: int) -> pathlib.Path:
    return out / "terrains" / f"{kind}-{seed}.json"


def check_terrains(out: pathlib.Path, sweep: Sweep) -> None:
    """Existing terrain files must load (a resumed trial keeps the terrain its runs saw)."""
    from mjx_imagine import terrain

    for trial in range(sweep.trials):
        for kind in sweep.terrains:
            path = terrain_path(out, kind, sweep.terrain_seed(trial))
            if path.exists():
                t = terrain.load(path)
                if t.kind != kind:
                    raise InputError(f"{path} holds a {t.kind} terrain, not {kind}")


def make_terrains(out: pathlib.Path, sweep: Sweep) -> None:
    """Each trial's terrain of each kind, generated once from the trial's seed and saved."""
    from mjx_imagine import terrain

    (out / "terrains").mkdir(parents=True, exist_ok=True)
    params = {} if sweep.length is None else {"length": sweep.length}
    for trial in range(sweep.trials):
        for kind in sweep.terrains:
            seed = sweep.terrain_seed(trial)
            path = terrain_path(out, kind, seed)
            if not path.exists():
                terrain.save(terrain.generate(kind, seed, **params), path)


def sha256(path) -> str:
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


# ------------------------------------------------------------------------------------------------
# trials.jsonl


def read_runs(path) -> tuple[dict[str, dict], dict]:
    """The recorded runs by key (the first line of a key wins) and what was skipped:
    {"lines", "duplicates", "unreadable"}. A missing file holds no runs."""
    runs, info = {}, {"lines": 0, "duplicates": 0, "unreadable": 0}
    try:
        text = pathlib.Path(path).read_text(errors="replace")
    except FileNotFoundError:
        return runs, info
    for line in text.splitlines():
        if not line.strip():
            continue
        info["lines"] += 1
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            info["unreadable"] += 1
            continue
        if not isinstance(row, dict) or not isinstance(row.get("key"), str):
            info["unreadable"] += 1
            continue
        if row["key"] in runs:
            info["duplicates"] += 1
            continue
        runs[row["key"]] = row
    return runs, info


def repair_tail(path: pathlib.Path) -> int:
    """Cuts a torn last line (no newline: the writer died mid-line) so appends start on a fresh line;
    returns the bytes dropped."""
    if not path.exists() or path.stat().st_size == 0:
        return 0
    data = path.read_bytes()
    if data.endswith(b"\n"):
        return 0
    keep = data.rfind(b"\n") + 1
    with open(path, "r+b") as f:
        f.truncate(keep)
        f.flush()
        os.fsync(f.fileno())
    return len(data) - keep


def append_line(f, row: dict) -> None:
    """One JSON line, on disk before this returns."""
    f.write(json.dumps(row, separators=(",", ":")) + "\n")
    f.flush()
    os.fsync(f.fileno())


def _append(path: pathlib.Path, row: dict) -> None:
    with open(path, "a") as f:
        append_line(f, row)


@contextlib.contextmanager
def sweep_lock(out: pathlib.Path):
    """One sweep at a time per folder: a second one would record runs twice."""
    import fcntl

    f = open(out / ".lock", "w")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            cli.fail(f"another sweep is writing {out}; wait for it or stop it first")
        yield
    finally:
        f.close()


# ------------------------------------------------------------------------------------------------
# One run (in a worker process or in the parent)


def _write_compact(path: pathlib.Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, separators=(",", ":")) + "\n")
    os.replace(tmp, path)


def run_task(task: dict) -> dict:
    """Runs one grid run from its terrain file; returns its trials.jsonl row (or {"error": ...})."""
    try:
        from mjx_imagine import terrain
        from mjx_imagine.imagination import imagine
        from mjx_imagine.planning.episode import run_episode

        row = dict(task["row"])
        row["terrain_sha256"] = sha256(task["terrain_path"])  # the file this run loads
        t = terrain.load(task["terrain_path"])
        config = task["config"]
        im = imagine.Imagination(t, config.imagined_physics, config.backend, nthread=task["threads"])
        try:
            rec = run_episode(t, config, imagination=im)
        finally:
            im.close()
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
        _write_compact(path, rec | {"trial_key": row["key"]})
    row["moves_file"] = task["moves_ref"]
    return row


def _execute_batched(tasks: list[dict], on_done) -> None:
    """The mjx backend: every episode of the sweep advanced together, the imagined robots of all of
    them on one axis of one MJX call per generation (see episodes.py); each run is recorded as it
    ends."""
    from mjx_imagine import terrain
    from mjx_imagine.planning import batched as episodes

    jobs = [(terrain.load(t["terrain_path"]), t["config"]) for t in tasks]
    rows = []
    for task in tasks:
        row = dict(task["row"])
        row["terrain_sha256"] = sha256(task["terrain_path"])
        rows.append(row)
    episodes.run_batched(jobs, progress=episodes.stderr_progress,
                         on_record=lambda i, rec: on_done(finish_row(tasks[i], rows[i], rec)))


def _worker_init():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and stops the pool
    # A run's JAX work is a handful of tiny array ops per generation: one XLA thread per worker keeps
    # N workers from oversubscribing the cores (set XLA_FLAGS yourself to override).
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false "
                                       "intra_op_parallelism_threads=1")
    # If the parent dies without stopping the pool (SIGKILL), stop too: nobody would record our run.
    import threading

    parent = os.getppid()

    def watch():
        while True:
            time.sleep(2.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _execute(tasks: list[dict], workers: int, on_done) -> None:
    if workers == 1 or len(tasks) <= 1:
        for task in tasks:
            on_done(run_task(task))
        return
    import multiprocessing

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


def machine() -> dict:
    import jax
    import mujoco

    model = ""
    with contextlib.suppress(OSError):
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return {
        "platform": platform.platform(), "cpu": model or platform.processor(),
        "cpu_count": os.cpu_count(), "python": platform.python_version(),
        "mujoco": mujoco.__version__, "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "git": _git_head(), "source_sha256": source_digest(),
    }


def source_digest() -> str:
    """A digest of the package's sources: which code ran, uncommitted edits included."""
    h = hashlib.sha256()
    for path in sorted(pathlib.Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


def _git_head() -> str | None:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=pathlib.Path(__file__).resolve().parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _hms(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    return f"{seconds // 3600:d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def sweep_main(argv) -> int:
    args = build_parser().parse_args(argv)
    with cli.bad_input():
        from mjx_imagine.imagination import imagine

        sweep = sweep_from(args)
        out = check_out_dir(args.out)
        moves_dir = None if args.no_moves else check_out_dir(args.moves_dir or out / "runs")
        definition = sweep.definition()
        resuming = check_resume(out, definition)
        check_terrains(out, sweep)
        backend = imagine.resolve_backend(sweep.backend)

    out.mkdir(parents=True, exist_ok=True)
    with sweep_lock(out):
        if not resuming:
            from mjx_imagine import __version__

            write_json(out / "sweep.json", definition | {
                "version": __version__, "created_at": time.time(),
                "command": "python -m mjx_imagine.trials " + " ".join(argv)})
        make_terrains(out, sweep)
        log = out / "trials.jsonl"
        dropped = repair_tail(log)
        if dropped:
            print(f"dropped a torn last line ({dropped} bytes) from {log}", file=sys.stderr)
        done, _ = read_runs(log)
        grid = sweep.runs()
        todo = [r for r in grid if r.key not in done]
        threads = max(1, (os.cpu_count() or 1) // max(1, min(args.workers, len(todo) or 1)))
        session = uuid.uuid4().hex[:12]
        started = time.time()
        _append(out / "sessions.jsonl", {
            "session": session, "started_at": started, "workers": args.workers,
            "threads_per_run": threads, "backend": backend, "machine": machine(),
            "argv": list(argv), "runs_done_before": len(set(done) & {r.key for r in grid}),
            "runs_to_run": len(todo)})
        tasks = []
        for r in todo:
            tpath = terrain_path(out, r.terrain, sweep.terrain_seed(r.trial))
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
        total = len(grid)
        print(f"sweep: {total} runs ({total - len(todo)} already recorded, {len(todo)} to run) on "
              f"backend {backend}, {args.workers} worker(s) x {threads} thread(s) -> {out}",
              file=sys.stderr, flush=True)
        state = {"done": total - len(todo), "cost_done": 0, "errors": 0}
        cost_left = sum(r.cost for r in todo)
        costs = {r.key: r.cost for r in todo}
        t0 = time.perf_counter()

        def on_done(row):
            elapsed = time.perf_counter() - t0
            state["cost_done"] += costs[row["key"]]
            if "error" in row:
                state["errors"] += 1
                _append(out / "errors.jsonl", row | {"session": session, "at": time.time()})
                last = row["error"].strip().splitlines()[-1]
                print(f"[{state['done']:>{len(str(total))}}/{total}] {row['key']}: failed ({last}); "
                      f"see errors.jsonl, a rerun retries it", file=sys.stderr, flush=True)
                return
            row["ended_at"] = round(time.time(), 3)
            row["load_average"] = round(os.getloadavg()[0], 2)  # explains slow wall clocks
            with open(log, "a") as f:
                append_line(f, row)
            state["done"] += 1
            eta = elapsed / state["cost_done"] * (cost_left - state["cost_done"])
            verdict = (f"finished in {row['real_seconds']:6.1f} real s" if row["finished"]
                       else f"unfinished at {row['real_seconds']:6.1f} real s")
            print(f"[{state['done']:>{len(str(total))}}/{total}] {row['key']:<28s} {verdict}, "
                  f"{row['wall_seconds']:6.1f} wall s | elapsed {_hms(elapsed)}, ETA {_hms(eta)}",
                  file=sys.stderr, flush=True)

        previous = signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
        try:
            if backend == "mjx" and not args.unbatched and tasks:
                _execute_batched(tasks, on_done)
            else:
                _execute(tasks, args.workers, on_done)
        except (KeyboardInterrupt, SystemExit) as e:
            code = e.code if isinstance(e, SystemExit) else 130
            print(f"stopped: {state['done']}/{total} runs recorded in {log}; rerun the same command "
                  f"to resume", file=sys.stderr, flush=True)
            return code if isinstance(code, int) else 1
        finally:
            signal.signal(signal.SIGTERM, previous)
        _append(out / "sessions.jsonl", {"session": session, "ended_at": time.time(),
                                         "runs_recorded": state["done"] - (total - len(todo))})
    print(f"sweep: {state['done']}/{total} runs recorded in {_hms(time.time() - started)} wall"
          + (f"; {state['errors']} failed (see errors.jsonl; rerun to retry)" if state["errors"] else ""),
          file=sys.stderr, flush=True)
    if not args.no_report:
        written = report(out)
        print(f"report: {', '.join(str(p) for p in written)}", file=sys.stderr, flush=True)
    return 1 if state["errors"] else 0


# ------------------------------------------------------------------------------------------------
# Analysis


def _float(v):
    """JSON-safe float: NaN and inf become None."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def completion_times(rows, at_cap: bool) -> list[float]:
    """Real seconds to the finish; with at_cap, unfinished runs enter at their time cap."""
    return [float(r["real_seconds"]) if r["finished"] else float(r["max_seconds"])
            for r in rows if r["finished"] or at_cap]


def u_test(x, y) -> dict:
    """The paper's one-sided Mann-Whitney U: H1 is that y (a CI search) has lower times than x."""
    from scipy import stats

    out = {"n_random": len(x), "n_other": len(y), "alternative": "greater",
           "U": None, "p": None, "p_two_sided": None, "p_random_faster": None}
    if not x or not y:
        return out
    res = stats.mannwhitneyu(x, y, alternative="greater")
    out.update(U=_float(res.statistic), p=_float(res.pvalue),
               p_two_sided=_float(stats.mannwhitneyu(x, y, alternative="two-sided").pvalue),
               p_random_faster=_float(stats.mannwhitneyu(x, y, alternative="less").pvalue))
    return out


def paired_test(pairs) -> dict:
    """Supplement: Wilcoxon signed-rank on (random, other) times of the same config, terrain and
    trial (the same terrain file), unfinished at the cap; H1: the other search is faster."""
    from scipy import stats

    out = {"pairs": len(pairs), "alternative": "greater", "statistic": None, "p": None}
    diffs = [a - b for a, b in pairs]
    if len(pairs) < 2 or not any(diffs):
        return out
    res = stats.wilcoxon([a for a, _ in pairs], [b for _, b in pairs], alternative="greater")
    out.update(statistic=_float(res.statistic), p=_float(res.pvalue))
    return out


def describe_times(times) -> dict:
    import numpy as np
    from scipy import stats

    if not times:
        return {"n": 0, "mean": None, "median": None, "std": None, "skew": None}
    a = np.asarray(times, float)
    return {"n": int(a.size), "mean": _float(a.mean()), "median": _float(np.median(a)),
            "std": _float(a.std(ddof=1)) if a.size > 1 else None,
            "skew": _float(stats.skew(a)) if a.size > 2 else None}


@dataclasses.dataclass
class Grid:
    rows: list[dict]
    configs: list[str]
    terrains: list[str]
    algos: list[str]
    trials: int
    cap: float | None

    def cell(self, config, terrain, algo) -> list[dict]:
        return [r for r in self.rows if r["config"] == config and r["terrain"] == terrain
                and r["algo"] == algo]


def load_grid(out: pathlib.Path) -> tuple[Grid, dict, dict]:
    runs, info = read_runs(out / "trials.jsonl")
    try:
        spec = json.loads((out / "sweep.json").read_text())
    except (OSError, ValueError):
        spec = {}
    rows = list(runs.values())

    def order(field, declared):
        seen = list(declared or [])
        for r in rows:
            if r[field] not in seen:
                seen.append(r[field])
        return seen

    caps = sorted({float(r["max_seconds"]) for r in rows})
    grid = Grid(rows, order("config", spec.get("configs")), order("terrain", spec.get("terrains")),
                order("algo", spec.get("algos")), spec.get("trials", 0),
                caps[-1] if caps else spec.get("max_seconds"))
    return grid, spec, info


TABLE_FIELDS = ("config", "generations", "population", "terrain", "algo", "runs", "finished",
                "success_rate", "mean_real_seconds", "median_real_seconds", "std_real_seconds",
                "mean_real_seconds_at_cap", "mean_wall_seconds", "mean_stuck_events",
                "paper_mean_real_seconds", "p_vs_random")


def table_rows(grid: Grid) -> list[dict]:
    """One row per config x terrain x search with runs: the Table I analogue."""
    import numpy as np

    out = []
    for config in grid.configs:
        g, p = (int(v) for v in config.split("x"))
        for terrain in grid.terrains:
            reference = completion_times(grid.cell(config, terrain, "random"), at_cap=True)
            for algo in grid.algos:
                rows = grid.cell(config, terrain, algo)
                if not rows:
                    continue
                finished = completion_times(rows, at_cap=False)
                d = describe_times(finished)
                at_cap = completion_times(rows, at_cap=True)
                pv = None
                if algo != "random" and reference:
                    pv = u_test(reference, at_cap)["p"]
                out.append({
                    "config": config, "generations": g, "population": p, "terrain": terrain,
                    "algo": algo, "runs": len(rows), "finished": len(finished),
                    "success_rate": len(finished) / len(rows),
                    "mean_real_seconds": d["mean"], "median_real_seconds": d["median"],
                    "std_real_seconds": d["std"],
                    "mean_real_seconds_at_cap": _float(np.mean(at_cap)),
                    "mean_wall_seconds": _float(np.mean([r["wall_seconds"] for r in rows])),
                    "mean_stuck_events": _float(np.mean([r["stuck_events"] for r in rows])),
                    "paper_mean_real_seconds": PAPER_TABLE.get((config, terrain, algo)),
                    "p_vs_random": pv,
                })
    return out


def statistics(grid: Grid) -> dict:
    """stats.json: the paper's pooled U tests and skews, plus supplements."""
    by_algo = {a: [r for r in grid.rows if r["algo"] == a] for a in grid.algos}
    paper_cells = [r for r in grid.rows if (r["config"], r["terrain"], r["algo"]) in PAPER_TABLE]
    others = [a for a in grid.algos if a != "random"]

    def tests(rows, at_cap):
        x = completion_times([r for r in rows if r["algo"] == "random"], at_cap)
        return {a: u_test(x, completion_times([r for r in rows if r["algo"] == a], at_cap))
                for a in others} if "random" in grid.algos else {}

    index = {(r["config"], r["terrain"], r["trial"], r["algo"]): r for r in grid.rows}

    def time_at_cap(r):
        return completion_times([r], at_cap=True)[0]

    paired = {}
    if "random" in grid.algos:
        for a in others:
            pairs = [(time_at_cap(r), time_at_cap(index[k[:3] + (a,)]))
                     for k, r in index.items() if k[3] == "random" and k[:3] + (a,) in index]
            paired[a] = paired_test(pairs)
    by_terrain = {t: tests([r for r in grid.rows if r["terrain"] == t], True) for t in grid.terrains}
    by_config = {c: tests([r for r in grid.rows if r["config"] == c], True) for c in grid.configs}
    return {
        "format": FORMAT,
        "runs": len(grid.rows),
        "finished": sum(r["finished"] for r in grid.rows),
        "unfinished": sum(not r["finished"] for r in grid.rows),
        "cap_seconds": grid.cap,
        "unfinished_treatment": (
            "skew, density and the table's mean/median: finished runs only (unfinished counted in "
            "the success rate). U tests, primary ('unfinished_at_cap'): every run, an unfinished run "
            "entered at the time cap as a censored value, whose rank is exact because the cap is "
            "common and every finished time lies below it. 'finished_only': unfinished runs "
            "excluded (their number is n_random/n_other's shortfall against 'unfinished_at_cap')."),
        "completion_times": {
            a: describe_times(completion_times(rows, False)) | {
                "runs": len(rows), "unfinished": sum(not r["finished"] for r in rows),
                "success_rate": _float(sum(r["finished"] for r in rows) / len(rows)) if rows else None}
            for a, rows in by_algo.items()},
        "u_tests": {
            "test": "scipy.stats.mannwhitneyu(random, other, alternative='greater') over completion "
                    "times pooled across the grid, as the paper did; H1: the other search's times "
                    "are lower. p_two_sided and p_random_faster (alternative='less') are beside it.",
            "primary": "unfinished_at_cap",
            "unfinished_at_cap": tests(grid.rows, True),
            "finished_only": tests(grid.rows, False),
            "paper_cells_finished_only": tests(paper_cells, False),
            "paper_cells_unfinished_at_cap": tests(paper_cells, True),
        },
        "supplements": {
            "paired_wilcoxon_same_terrain_file": paired,
            "u_tests_by_terrain_at_cap": by_terrain,
            "u_tests_by_config_at_cap": by_config,
        },
        "paper": {"p": PAPER_P, "skew": PAPER_SKEW, "alpha": ALPHA},
    }


def write_tables(out: pathlib.Path, table: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=TABLE_FIELDS, lineterminator="\n")
    w.writeheader()
    for row in table:
        w.writerow({k: ("" if row[k] is None else row[k]) for k in TABLE_FIELDS})
    _atomic_text(out / "table.csv", buf.getvalue())
    _atomic_text(out / "table.md", "# Table I analogue\n\n" + table_markdown(table) + "\n" + TABLE_NOTE)


TABLE_NOTE = ("\nMeans, medians and std over finished runs; 'at cap' counts an unfinished run at the "
              "time cap (a lower bound on its time); wall seconds over all runs; p: one-sided "
              "Mann-Whitney U (H1: this search is faster than random in this cell, unfinished at the "
              "cap). Paper: Table I's mean of 10 trials.\n")


def _fmt(v, spec=".2f", none="-"):
    return none if v is None else format(v, spec)


def table_markdown(table: list[dict]) -> str:
    head = ("| g x p | terrain | search | finished | mean real s | median | std | mean at cap | "
            "mean wall s | stuck | paper mean s | p vs random |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in table:
        lines.append(
            f"| {r['config']} | {r['terrain']} | {r['algo']} | {r['finished']}/{r['runs']} | "
            f"{_fmt(r['mean_real_seconds'])} | {_fmt(r['median_real_seconds'])} | "
            f"{_fmt(r['std_real_seconds'])} | {_fmt(r['mean_real_seconds_at_cap'])} | "
            f"{_fmt(r['mean_wall_seconds'], '.1f')} | {_fmt(r['mean_stuck_events'], '.1f')} | "
            f"{_fmt(r['paper_mean_real_seconds'])} | {_fmt(r['p_vs_random'], '.3f')} |")
    return "\n".join(lines) + "\n"


def _atomic_text(path: pathlib.Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


COLORS = {"random": "tab:blue", "de": "tab:orange", "pso": "tab:green"}


def _savefig(fig, path: pathlib.Path) -> None:
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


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
        label = f"{a} (n = {len(t)}, skew {_fmt(skew)}; paper {PAPER_SKEW.get(a, '-')})"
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
    _savefig(fig, path)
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
    _savefig(fig, path)
    plt.close(fig)


def sessions_summary(out: pathlib.Path, grid: Grid) -> dict:
    """Machine, workers and wall time from sessions.jsonl (a session that was killed ends at its last
    recorded run)."""
    starts, ends = {}, {}
    try:
        lines = (out / "sessions.jsonl").read_text().splitlines()
    except OSError:
        lines = []
    for line in lines:
        try:
            s = json.loads(line)
        except json.JSONDecodeError:
            continue
        if "started_at" in s:
            starts[s["session"]] = s
        elif "ended_at" in s:
            ends[s["session"]] = s["ended_at"]
    for r in grid.rows:
        if r.get("session") in starts and r.get("ended_at"):
            ends[r["session"]] = max(ends.get(r["session"], 0), r["ended_at"])
    used = {k: s for k, s in starts.items() if k in ends}
    wall = sum(ends[k] - s["started_at"] for k, s in used.items())
    last = max(used.values(), key=lambda s: s["started_at"]) if used else None
    loads = [r["load_average"] for r in grid.rows if r.get("load_average") is not None]
    return {"sessions": len(used), "wall_seconds": wall, "last": last,
            "load_average": sum(loads) / len(loads) if loads else None,
            "workers": sorted({s["workers"] for s in used.values()}),
            "run_wall_seconds": sum(r["wall_seconds"] for r in grid.rows)}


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
                         f"{_fmt(finished_only[a]['p'], '.3g')}; paper {PAPER_P.get(a, '-')})")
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
                    f"{finished} of {len(grid.rows)} runs finished within {_fmt(grid.cap, '.0f')} real s "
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
    _atomic_text(out / "report.md", report_markdown(out, grid, spec, table, stats))
    return [out / n for n in ("table.md", "table.csv", "stats.json", "fig5_pdf.png", "boxplots.png",
                              "report.md")]


def report_markdown(out, grid: Grid, spec: dict, table, stats) -> str:
    sess = sessions_summary(out, grid)
    planned = (len(spec.get("configs", [])) * len(spec.get("terrains", [])) * len(spec.get("algos", []))
               * spec.get("trials", 0)) if spec else None
    last = sess["last"] or {}
    m = last.get("machine", {})
    backends = sorted({r.get("backend", "?") for r in grid.rows})
    devices = sorted({r.get("device", "?") for r in grid.rows})
    L = ["# The paper's trials, rerun in MuJoCo", ""]
    if spec.get("command"):
        L += [f"Command: `{spec['command']}`", ""]
    L += [
        f"- Grid: configs {', '.join(grid.configs)}; terrains {', '.join(grid.terrains)}; searches "
        f"{', '.join(grid.algos)}; {grid.trials} trials (terrain and planner seed of trial i: "
        f"{spec.get('seed', 0)} + i). Course length: "
        f"{', '.join(sorted({str(r.get('course_length')) for r in grid.rows})) or '-'} m. "
        f"Time cap: {_fmt(grid.cap, '.0f')} real s.",
        f"- Runs recorded: {len(grid.rows)}" + (f" of {planned}" if planned else "")
        + (" (complete)." if planned and len(grid.rows) >= planned else
           " (**partial**: the sweep has not finished; rerun its command to resume)." if planned else "."),
        f"- Machine: {m.get('cpu', '?')}, {m.get('cpu_count', '?')} cores, {m.get('platform', '?')}; "
        f"python {m.get('python', '?')}, mujoco {m.get('mujoco', '?')}, jax {m.get('jax', '?')} "
        f"({m.get('jax_backend', '?')}).",
        f"- Backend: {', '.join(backends)} (imagination on {', '.join(devices)}); workers: "
        f"{', '.join(map(str, sess['workers'])) or '-'}.",
        f"- Wall time of the sweep: {_hms(sess['wall_seconds'])} over {sess['sessions']} session(s) "
        f"(sum of the runs' own wall times: {_hms(sess['run_wall_seconds'])})"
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
        L.append(f"| random vs {a} | p = {_fmt(t.get('p'), '.3g')} (n {t.get('n_random')} vs "
                 f"{t.get('n_other')}) | p = {_fmt(f.get('p'), '.3g')} (n {f.get('n_random')} vs "
                 f"{f.get('n_other')}) | p = {_fmt(pc.get('p'), '.3g')} | p = {PAPER_P.get(a, '-')} |")
    by_t = stats["supplements"]["u_tests_by_terrain_at_cap"]
    others = [a for a in grid.algos if a != "random"]
    if others and by_t:
        L += ["", "The same test within each terrain (pooled over configs, unfinished at the cap):", "",
              "| terrain | " + " | ".join(f"random vs {a}" for a in others) + " |",
              "|---|" + "---|" * len(others)]
        for t, tests in by_t.items():
            L.append(f"| {t} | " + " | ".join(
                f"p = {_fmt(tests.get(a, {}).get('p'), '.3g')}" for a in others) + " |")
    L += ["", "| search | runs | finished | mean s | median s | skew (ours) | skew (paper) |",
          "|---|---|---|---|---|---|---|"]
    for a, d in stats["completion_times"].items():
        L.append(f"| {a} | {d['runs']} | {d['n']} | {_fmt(d['mean'])} | {_fmt(d['median'])} | "
                 f"{_fmt(d['skew'])} | {PAPER_SKEW.get(a, '-')} |")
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
              f"{stats['read']['unreadable']} unreadable line(s).", ""]
    return "\n".join(L)


def report_main(argv) -> int:
    args = build_report_parser().parse_args(argv)
    with cli.bad_input():
        out = pathlib.Path(args.dir)
        if not (out / "trials.jsonl").is_file():
            raise InputError(f"{str(out)!r} holds no trials.jsonl (not a sweep folder)")
        runs, _ = read_runs(out / "trials.jsonl")
        missing = {"config", "terrain", "algo", "trial", "finished", "real_seconds", "max_seconds",
                   "wall_seconds", "stuck_events"}
        for key, r in runs.items():
            if not missing <= set(r):
                raise InputError(f"run {key!r} in trials.jsonl lacks {', '.join(sorted(missing - set(r)))}")
    for p in report(out):
        print(p)
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "report":
        return report_main(argv[1:])
    return sweep_main(argv)


if __name__ == "__main__":
    sys.exit(main())
