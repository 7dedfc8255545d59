"""python -m mjx_imagine.trials: the paper's trials (Table I, its U tests and Fig. 5) from one command.

    python -m mjx_imagine.trials --out runs/trials --workers 2      # the paper's grid: 480 runs
    python -m mjx_imagine.trials --configs 30x5,2x30 --terrains flat,spheres --algos random,de \\
        --trials 3 --out runs/small
    python -m mjx_imagine.trials report runs/small                  # tables, tests, figures again
    python -m mjx_imagine.trials --robot crawler --terrains flat,runs/my-course.json --out runs/c

A run is one (config g x p, terrain, trial, search). The grid is configs x terrains x trials x algos;
the default is the paper's: 4x5, 30x5, 2x30, 30x30 on flat, rectangles, spheres, alternator with
random, de and pso, 10 trials. Trial i has seed `--seed + i`: its terrain of each kind is generated
once from that seed, saved as OUT/terrains/<kind>-<seed>.json, and every search and config of the
trial loads that same file (the paper's save-and-reload). The planner's seed is the trial's seed too,
so the searches of a trial start from the same PRNG key. A course file among --terrains is copied
once into OUT/terrains/ under its label (its file's stem) and is the same course for every trial:
only the planner's seed changes. --robot and --task (as plan's) hold for every run; sweep.json
names them where they are not the tumblebot and forward, and a resumed sweep refuses others.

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

Executors: --executor local (the default) runs the runs in --workers processes on this machine;
--executor ray runs each as a Ray task (mjx_imagine/studies/trials/ray_executor.py) on the cluster at
--address (`auto`: the cluster this machine belongs to, joined with `ray start`; none: a local Ray
instance), --workers tasks in flight, each declaring its CPU threads (cpu backend) or one GPU (mjx,
warp). The driver alone writes OUT, in the same format, as each result arrives; a task that fails (it
raised, its worker or node was lost) is tried again up to --retries times, then recorded in
errors.jsonl. Every node needs this package and Ray installed: pip install -e ".[ray]".

Before any work, OUT and --moves-dir are probed for writing, and the grid's memory and time are
checked against this machine (mjx_imagine/resources.py): a sweep that cannot fit or could not end
within 30 days exits 2 with one line; one that may take over 10 minutes says so at its start.
`report` reports from trials.jsonl's good lines and names the damaged ones in one line on stderr;
with no good line it exits 2 and writes nothing.

The grid, its folder, its runner, its statistics and its report are mjx_imagine/studies/trials/;
this module is the command line alone: flags, messages, exit statuses.
"""

from __future__ import annotations

import argparse
import contextlib
import pathlib
import signal
import sys
import time
import uuid

from mjx_imagine import cli, resources
from mjx_imagine.cli import cache
from mjx_imagine.config import ALGOS, BACKENDS
from mjx_imagine.errors import InputError
from mjx_imagine.io import append_jsonl, check_out_dir, line_numbers, repair_jsonl_tail, write_json
from mjx_imagine.studies.trials import execute, grid, store
from mjx_imagine.studies.trials.report import report
from mjx_imagine.studies.trials.stats import hms

PROG = "python -m mjx_imagine.trials"  # the command as typed, for its error lines

DEFAULT_OUT = "runs/trials"

EXECUTORS = ("local", "ray")
RETRIES = 2  # ray_executor.RETRIES, not imported: that module is loaded only for --executor ray


def _flag(parse):
    """A library parser as an argparse type: its InputError becomes argparse's one-line usage error."""

    def flag(text):
        try:
            return parse(text)
        except InputError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    return flag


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
    # Imported here, not at the top: these load JAX and MuJoCo, which `report` and the spawned
    # workers (each imports the main module, and with it this one, again) must not pay for on import.
    from mjx_imagine import terrain
    from mjx_imagine.cli import plan

    p = cli.Parser(
        prog=PROG, description=__doc__.split("\n")[0],
        epilog="python -m mjx_imagine.trials report DIR rewrites DIR's tables, tests, figures and "
               "report.md from its trials.jsonl.")
    default_configs = ",".join(f"{g}x{q}" for g, q in grid.PAPER_CONFIGS)
    p.add_argument("--configs", type=_flag(grid.parse_configs), default=grid.PAPER_CONFIGS,
                   help=f"generations x population pairs GxP (default {default_configs})")
    p.add_argument("--terrains", type=_terrain_names, default=grid.PAPER_TERRAINS,
                   help=f"terrain kinds and course files, comma-separated (default "
                        f"{','.join(grid.PAPER_TERRAINS)}; kinds: {','.join(terrain.KINDS)}; a file "
                        f"is the same course in every trial)")
    p.add_argument("--algos", type=_names(ALGOS, "algo"), default=grid.PAPER_ALGOS,
                   help=f"searches (default {','.join(grid.PAPER_ALGOS)})")
    p.add_argument("--trials", type=cli.positive_int, default=grid.PAPER_TRIALS,
                   help=f"trials, each with its own terrains (default {grid.PAPER_TRIALS})")
    p.add_argument("--seed", type=cli.seed, default=0,
                   help="trial i uses seed SEED + i for its terrains and its planner (default 0)")
    p.add_argument("--length", type=cli.positive_float, default=None,
                   help="course length L_x in m for every generated terrain; a course file keeps its own "
                        "(default: each generator's, 8 m)")
    p.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="imagination backend (default auto: mjx on an accelerator, else cpu)")
    p.add_argument("--max-seconds", type=cli.time_cap, default=300.0,
                   help="time cap of every run in real seconds (default 300)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--workers", type=cli.positive_int, default=1,
                   help="runs in parallel processes (default 1), or on Ray the tasks in flight; the "
                        "CPU threads are shared out")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local: worker processes on this machine (default); ray: tasks on a Ray "
                        "cluster (needs .[ray])")
    p.add_argument("--address", default=None,
                   help="--executor ray: the cluster's head, host:port, or auto for the cluster this "
                        "machine joined (default: a local Ray instance)")
    p.add_argument("--retries", type=_nonnegative_int, default=None,
                   help=f"--executor ray: times a failed task is tried again before its runs go to "
                        f"errors.jsonl (default {RETRIES})")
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
    plan.robot_arguments(p)
    plan.physics_arguments(p)
    return p


def _terrain_names(text):
    """--terrains: names without repeats (kinds or course files, checked in sweep_from)."""
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r} names no terrain")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r} repeats a terrain")
    return names


def build_report_parser():
    p = cli.Parser(prog=f"{PROG} report",
                   description="tables, U tests, figures and report.md of a sweep folder")
    p.add_argument("dir", help="a sweep's output folder (holds trials.jsonl)")
    return p


def sweep_from(args) -> grid.Sweep:
    """Validates the flags; raises InputError naming the first problem."""
    from mjx_imagine.cli import plan

    real, imagined = plan.physics_from(args)
    cli.check_seeds(args.seed, args.trials)
    labels, courses = grid.course_labels(args.terrains)
    robot, task = plan.check_robot(args)
    return grid.Sweep(args.configs, labels, args.algos, args.trials, args.seed, args.length,
                      args.backend, args.max_seconds, args.memory, args.warm_start, real,
                      imagined, args.robot, task.spec, courses).check()


LONG_SECONDS = 600  # a sweep that may take longer says how long at its start


def batched(backend: str, unbatched: bool) -> bool:
    """Whether the sweep advances every run together (execute.execute's rule)."""
    return backend == "mjx" and not unbatched


def steps(sweep: grid.Sweep) -> int:
    """Physics steps in one imagined second."""
    from mjx_imagine import constants

    return sweep.imagined_physics.steps_per_frame * constants.FRAME_RATE


def check_resources(sweep: grid.Sweep, backend: str, workers: int, unbatched: bool,
                    threads: int | None = None):
    """Raises InputError when the sweep cannot fit this machine's memory or would take absurdly
    long (resources.check); returns the estimate. On a cluster, `workers` is the runs in flight on
    one node and `threads` each one's threads."""
    runs = sweep.trials * len(sweep.terrains) * len(sweep.algos)
    total = runs * len(sweep.configs)
    return resources.check(resources.estimate(
        backend, sweep.configs, runs, workers, batched=batched(backend, unbatched),
        max_seconds=sweep.max_seconds, steps=steps(sweep),
        threads=execute.threads_per_run(workers, total) if threads is None else threads))


def check_executor(args) -> None:
    """--address and --retries belong to --executor ray; raises InputError otherwise."""
    if args.executor != "ray":
        for flag, value in (("--address", args.address), ("--retries", args.retries)):
            if value is not None:
                raise InputError(f"{flag} is for --executor ray")


def sweep_main(argv) -> int:
    args = build_parser().parse_args(argv)
    with contextlib.ExitStack() as leave:  # leaves the Ray cluster, if one was joined, at the end
        return _sweep(args, argv, leave)


def _sweep(args, argv, leave: contextlib.ExitStack) -> int:
    with cli.bad_input(PROG):
        from mjx_imagine.imagination import imagine

        check_executor(args)
        sweep = sweep_from(args)
        # Both folders are probed for writing (and left as found) before anything is computed.
        out = check_out_dir(args.out)
        moves_dir = None if args.no_moves else check_out_dir(args.moves_dir or out / "runs")
        definition = sweep.definition()
        resuming = store.check_resume(out, definition)
        cluster = None
        if args.executor == "ray":  # Ray missing, a cluster out of reach: exit 2 here, before any work
            from mjx_imagine.studies.trials import ray_executor

            cluster = ray_executor.connect(args.address)
            leave.callback(ray_executor.disconnect, cluster)
        if cluster is None:
            cli.check_jax_platforms()
            backend = imagine.resolve_backend(sweep.backend)
            check_resources(sweep, backend, args.workers, args.unbatched)  # before any loop over trials
        else:
            backend = ray_executor.resolve_backend(sweep.backend, cluster)
            # What one node holds, checked against this machine: a node like the driver.
            threads = ray_executor.threads_per_run(cluster, args.workers, len(sweep.runs()))
            check_resources(sweep, backend, ray_executor.in_flight_per_node(cluster, args.workers,
                                                                            threads),
                            args.unbatched, threads)
        grid.check_terrains(out, sweep)

    out.mkdir(parents=True, exist_ok=True)
    cache.configure(PROG)
    with contextlib.ExitStack() as held:
        with cli.bad_input(PROG):  # another sweep holds the folder: exit 2, as for any bad input
            held.enter_context(store.sweep_lock(out))
        if not resuming:
            from mjx_imagine import __version__

            write_json(out / "sweep.json", definition | {
                "version": __version__, "created_at": time.time(),
                "command": "python -m mjx_imagine.trials " + " ".join(argv)})
        grid.make_terrains(out, sweep)
        log = out / "trials.jsonl"
        dropped = repair_jsonl_tail(log)
        if dropped:
            print(f"dropped a torn last line ({dropped} bytes) from {log}", file=sys.stderr)
        done, _ = store.read_runs(log)
        every = sweep.runs()
        todo = [r for r in every if r.key not in done]
        if cluster is None:
            threads = execute.threads_per_run(args.workers, len(todo))
            where = ""
        else:
            threads = ray_executor.threads_per_run(cluster, args.workers, len(todo))
            where = (f" on Ray ({cluster.nodes} node(s), {cluster.cpus} CPU(s), {cluster.gpus} "
                     f"GPU(s) at {cluster.address})")
        session = uuid.uuid4().hex[:12]
        started = time.time()
        append_jsonl(out / "sessions.jsonl", {
            "session": session, "started_at": started, "workers": args.workers,
            "threads_per_run": threads, "backend": backend, "machine": store.machine(),
            "executor": args.executor, "cluster": None if cluster is None else cluster.describe(),
            "argv": list(argv), "runs_done_before": len(set(done) & {r.key for r in every}),
            "runs_to_run": len(todo)})
        tasks = execute.make_tasks(out, sweep, todo, moves_dir, threads, session)
        total = len(every)
        print(f"sweep: {total} runs ({total - len(todo)} already recorded, {len(todo)} to run) on "
              f"backend {backend}, {args.workers} worker(s) x {threads} thread(s){where} -> {out}",
              file=sys.stderr, flush=True)
        if todo:
            need = resources.estimate(backend, [(r.generations, r.population) for r in todo],
                                      workers=args.workers, batched=batched(backend, args.unbatched),
                                      max_seconds=sweep.max_seconds, steps=steps(sweep),
                                      threads=threads)
            if need.seconds_max > LONG_SECONDS:  # a long request says so before it goes quiet
                print(f"sweep: this may take {resources.duration(need.seconds_min)} to "
                      f"{resources.duration(need.seconds_max)} (every run ending after one move, or "
                      f"at its cap, at up to {need.rate_source}); a line as each run ends",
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
                store.record_error(out, row, session)
                last = row["error"].strip().splitlines()[-1]
                tries = f" {len(row['attempts'])} times" if len(row.get("attempts", ())) > 1 else ""
                print(f"[{state['done']:>{len(str(total))}}/{total}] {row['key']}: failed{tries} ({last}); "
                      f"see errors.jsonl, a rerun retries it", file=sys.stderr, flush=True)
                return
            store.record_run(log, row)
            state["done"] += 1
            eta = elapsed / state["cost_done"] * (cost_left - state["cost_done"])
            verdict = (f"finished in {row['real_seconds']:6.1f} real s" if row["finished"]
                       else f"unfinished at {row['real_seconds']:6.1f} real s")
            print(f"[{state['done']:>{len(str(total))}}/{total}] {row['key']:<28s} {verdict}, "
                  f"{row['wall_seconds']:6.1f} wall s | elapsed {hms(elapsed)}, ETA {hms(eta)}",
                  file=sys.stderr, flush=True)

        retries = RETRIES if args.retries is None else args.retries

        def on_retry(keys, attempt, failure):
            where = f" on {failure['node']}" if failure["node"] else ""
            runs = keys[0] if len(keys) == 1 else f"{len(keys)} runs ({keys[0]}, ...)"
            print(f"{runs}: attempt {attempt} failed{where} ({failure['error']}); trying again "
                  f"({attempt} of {retries} retries)", file=sys.stderr, flush=True)

        def on_sigterm(*_):
            state["sigterm"] = True
            sys.exit(143)

        # SIGTERM stops the sweep as Ctrl-C does: the pool is stopped and the recorded runs are kept.
        previous = signal.signal(signal.SIGTERM, on_sigterm)
        try:
            if cluster is None:
                execute.execute(tasks, backend, args.workers, args.unbatched, on_done)
            else:
                ray_executor.execute(tasks, backend, args.workers, args.unbatched, on_done, cluster,
                                     retries=retries, on_retry=on_retry)
        except (KeyboardInterrupt, SystemExit) as e:
            # Ray's wait turns the SystemExit our handler raised into its own, with status 1.
            code = 143 if state.get("sigterm") else e.code if isinstance(e, SystemExit) else 130
            print(f"stopped: {state['done']}/{total} runs recorded in {log}; rerun the same command "
                  f"to resume", file=sys.stderr, flush=True)
            return code if isinstance(code, int) else 1
        finally:
            signal.signal(signal.SIGTERM, previous)
        append_jsonl(out / "sessions.jsonl", {"session": session, "ended_at": time.time(),
                                              "runs_recorded": state["done"] - (total - len(todo))})
    print(f"sweep: {state['done']}/{total} runs recorded in {hms(time.time() - started)} wall"
          + (f"; {state['errors']} failed (see errors.jsonl; rerun to retry)" if state["errors"] else ""),
          file=sys.stderr, flush=True)
    if not args.no_report:
        try:
            written = report(out)
        except InputError as e:  # no run recorded yet (every one failed): nothing to report
            print(f"report: not written: {e}", file=sys.stderr, flush=True)
        else:
            print(f"report: {', '.join(str(p) for p in written)}", file=sys.stderr, flush=True)
            _say_damaged(out)
    return 1 if state["errors"] else 0


def _say_damaged(out: pathlib.Path) -> None:
    """One line on stderr naming trials.jsonl's damaged lines, if it has any, and one naming a
    missing or damaged sweep.json."""
    damage = store.spec_damage(out)
    if damage:
        print(f"{PROG} report: warning: {damage}: the report's grid and run count come from "
              f"trials.jsonl alone", file=sys.stderr, flush=True)
    _, info = store.read_report_rows(out / "trials.jsonl")
    bad = info["unreadable_lines"]
    if bad:
        print(f"{PROG} report: warning: {out / 'trials.jsonl'}: {len(bad)} damaged "
              f"line{'s' * (len(bad) > 1)} left out of the report (line {line_numbers(bad)})",
              file=sys.stderr, flush=True)


def report_main(argv) -> int:
    args = build_report_parser().parse_args(argv)
    with cli.bad_input(PROG):
        out = pathlib.Path(args.dir)
        store.check_folder(out)  # no good line: exit 2 here, before anything is written
        written = report(out)
    _say_damaged(out)
    for p in written:
        print(p)
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "report":
        return report_main(argv[1:])
    return sweep_main(argv)


if __name__ == "__main__":
    sys.exit(main())
