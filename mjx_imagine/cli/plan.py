"""python -m mjx_imagine.plan: plan by imagination and move the robot to the finish line.

    python -m mjx_imagine.plan --terrain spheres
    python -m mjx_imagine.plan --terrain terrains/rectangles.json --algo de -g 30 -p 5 --out runs/x
    python -m mjx_imagine.plan --terrain spheres --realtime [--time-scale S | --latency L]
    python -m mjx_imagine.plan --terrain spheres --robot crawler --task reach:5

With --realtime the world does not wait while the robot plans (planning/realtime.py). With --live
it serves a page that draws the run as it plans, with pause (mjx_imagine/live/, docs/live.md); its
port is bound before any work, so one in use exits 2 with nothing written. Writes
DIR/run.json and, with --video, an animation of the real robot with its imagined population. With
--memory K or --memory-file PATH the run's favourite motions are saved as DIR/memory.json, which a
later run can load with --memory-file. Progress goes to stderr, one line per move.

Before any work the request is checked against the machine (resources.py) and DIR is made or
checked (cli/run_folder.py): a DIR holding an earlier run is replaced as a whole when this run ends,
one holding anything else, or another run is writing, is refused. Ctrl-C stops within a second with
one line and exit status 130 (cli/interrupt.py); after the first move, DIR/run.json then holds the
moves so far with "finished": false and "interrupted": true. A disk that refuses the output ends
the run with one line and VIDEO_LOST (3: run.json written, the video not) or RUN_LOST (4).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import textwrap
import threading
import time

from mjx_imagine import cli, constants, resources, terrain
from mjx_imagine import task as tasks
from mjx_imagine.cli import cache, interrupt, live_view
from mjx_imagine.cli.run_folder import RunFolder, safe_name
from mjx_imagine.config import ALGOS, BACKENDS, IMAGINED, REAL
from mjx_imagine.errors import InputError
from mjx_imagine.io import write_json
from mjx_imagine.planning import memory as favourites

# JAX (imagination/, planning/search.py) is imported where a run begins, not here: --help and bad
# flags are answered in a fraction of the seconds JAX takes to load.

DEFAULT_OUT = "runs/{terrain}-{algo}-seed{seed}"
PROG = "python -m mjx_imagine.plan"  # the command as typed, for its error lines
BACKEND_HELP = {  # each of config.BACKENDS in a few words, for --help
    "auto": "the cheapest of cpu, mjx and fused for this p and g on this machine, compile "
            "included (README: the rule); cpu without a GPU",
    # The compile as `plan --backend mjx` times it (its "compiling ..." line), no compilation cache.
    "mjx": "the population as one batched JAX program: fast on a GPU, slow on a CPU; compiles "
           "first, one line (p = 32: 25 to 77 s on a shared 2-core CPU, 2026-12-22; the "
           "rollout alone at p = 256 to 16,384: 13 to 19 s on an H100, 2026-12-17)",
    "warp": "the same program on MuJoCo Warp, every contact and no window: a CUDA GPU and "
            "pip install -e '.[warp]'",
    "cpu": "C MuJoCo in mujoco.rollout's threads: the fast choice on a laptop",
    "fused": "the whole population's second as one Warp kernel, MuJoCo's physics for planar "
             "models: a CUDA GPU (else Warp's CPU) and pip install -e '.[warp]'",
}
# Exit statuses besides 0, 2 (bad input) and 130 (Ctrl-C), for scripts: the disk refused part of
# the output (a full disk, mostly), so the run is not all there although it ran.
VIDEO_LOST = 3  # DIR/run.json holds the run; its video was not written
RUN_LOST = 4  # not even run.json could be written: nothing of this run is on disk
LONG_FIRST_MOVE = 30.0  # wall seconds: a request whose first move may take longer says so first
LONG_GENERATION = 10.0  # wall seconds: generations that may take longer get a progress line each


def physics_arguments(parser) -> None:
    k = parser.add_argument_group("physics knobs (both worlds; --imagined-* override the imagination)")
    k.add_argument("--gravity", type=cli.positive_float, metavar="G",
                   help=f"m/s^2, downwards (default {REAL.gravity:g})")
    k.add_argument("--viscosity", type=cli.nonnegative_float, metavar="NU",
                   help=f"Pa s of the medium (default {REAL.viscosity:g}: none)")
    k.add_argument("--friction", type=cli.positive_float, metavar="MU",
                   help=f"traction of every surface (default {REAL.friction:g})")
    k.add_argument("--imagined-gravity", type=cli.positive_float, metavar="G",
                   help="the imagination's alone (default --gravity's)")
    k.add_argument("--imagined-viscosity", type=cli.nonnegative_float, metavar="NU",
                   help="the imagination's alone (default --viscosity's)")
    k.add_argument("--imagined-friction", type=cli.positive_float, metavar="MU",
                   help="the imagination's alone (default --friction's)")


def physics_from(args):
    """(real, imagined) Physics from the knobs; raises BadInput naming a knob out of range."""
    import dataclasses


    both = {k: getattr(args, k) for k in ("gravity", "viscosity", "friction")
            if getattr(args, k) is not None}
    imagined = dict(both)
    imagined.update({k: getattr(args, f"imagined_{k}") for k in ("gravity", "viscosity", "friction")
                     if getattr(args, f"imagined_{k}") is not None})
    try:
        return (dataclasses.replace(REAL, **both),
                dataclasses.replace(IMAGINED, **imagined))
    except ValueError as e:
        raise InputError(str(e)) from None


def realtime_arguments(parser) -> None:
    r = parser.add_argument_group("planning while moving (planning/realtime.py)")
    r.add_argument("--realtime", action="store_true",
                   help="plan the next move while this one executes, from its predicted end state; "
                        "a late plan leaves the robot holding its last rates (default off: the "
                        "world waits while the robot plans)")
    r.add_argument("--time-scale", type=cli.positive_float, default=None, metavar="S",
                   help="with --realtime: real seconds per wall second (default 1; the planning "
                        "budget is 1/S s a move)")
    r.add_argument("--latency", type=cli.nonnegative_float, default=None, metavar="L",
                   help="with --realtime: every plan takes L real seconds instead of its wall time "
                        "(0: always ready), a deterministic twin of the clock (default: the wall "
                        "clock, --time-scale)")


def clock_from(args):
    """The real world's clock of --realtime (None: stop and think); raises InputError."""
    if not args.realtime:
        for flag, value in (("--time-scale", args.time_scale), ("--latency", args.latency)):
            if value is not None:
                raise InputError(f"{flag} needs --realtime")
        return None
    from mjx_imagine.planning import realtime

    if args.latency is not None:
        if args.time_scale is not None:
            raise InputError("--latency replaces the clock: give --time-scale or --latency, not both")
        return realtime.FixedLatency(args.latency)
    return realtime.WallClock(1.0 if args.time_scale is None else args.time_scale)


def robot_arguments(parser) -> None:
    """--robot and --task, for every command that plans (docs/robots.md)."""
    from mjx_imagine import robot as robots  # MuJoCo, but not JAX: --help stays quick

    parser.add_argument("--robot", default=robots.DEFAULT, metavar="NAME|FILE",
                        help=f"the robot: a shipped one ({', '.join(robots.available())}) or a planar "
                             f"MJCF file within the robot contract, docs/robots.md (default {robots.DEFAULT})")
    parser.add_argument("--task", default="forward", metavar="TASK",
                        help="what a move's fitness is: forward (progress in +x), reach:X (get to "
                             "x = X m and stay: the run ends there) or effort[:W] (progress less W "
                             f"times the sum of squared rates, default W {tasks.EFFORT_WEIGHT:g}) "
                             "(default forward)")


def check_robot(args, length: float | None = None):
    """(robot, task) from --robot and --task; raises InputError naming the first problem (a
    reach task's X beyond a course of `length` m among them)."""
    from mjx_imagine import robot as robots

    robot = robots.resolve(args.robot)
    task = tasks.parse(args.task)
    if length is not None:
        tasks.check_course(task, length)
    return robot, task


def build_parser():
    shipped = terrain.available()
    epilog = "\n".join([
        textwrap.fill(f"terrains shipped (--terrain NAME): {', '.join(shipped)}; or a terrain file "
                      f"(python -m mjx_imagine.terrain generate --kind KIND --seed N --out FILE)",
                      79, subsequent_indent="  "),
        "backends (--backend):",
        *(textwrap.fill(f"{name:<5} {BACKEND_HELP[name]}", 79, initial_indent="  ",
                        subsequent_indent=" " * 8) for name in BACKENDS),
    ])
    p = cli.Parser(prog=PROG, description=__doc__.split("\n")[0], epilog=epilog,
                   formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--terrain", default="flat", metavar="NAME|FILE",
                   help=f"a shipped terrain ({', '.join(shipped)}) or a terrain file (default flat)")
    p.add_argument("--algo", default="random", choices=ALGOS,
                   help="the search: uniform random, the paper's Differential Evolution or Particle "
                        "Swarm Optimisation (default random)")
    p.add_argument("-g", "--generations", type=cli.positive_int, default=4, metavar="G",
                   help="generations of each planning cycle (default 4)")
    p.add_argument("-p", "--population", type=cli.positive_int, default=32, metavar="P",
                   help="imagined robots of each generation (default 32)")
    p.add_argument("--seed", type=cli.seed, default=0,
                   help="the run's random seed, an integer in [0, 2**63): the same seed, the same "
                        "run on the cpu backend (default 0)")
    p.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="where the imagination runs, see below (default auto)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help=f"output directory, new or an earlier run's, which this run replaces "
                        f"(default {DEFAULT_OUT})")
    p.add_argument("--max-seconds", type=cli.time_cap, default=300.0, metavar="S",
                   help="time cap in real seconds, at least one move's 1 s (default 300)")
    p.add_argument("--reverse-and-repeat", action="store_true",
                   help="reverse a planned move that did not advance (the paper's early behaviour; "
                        "default off)")
    p.add_argument("--video", action="store_true",
                   help="write run.mp4 (or run.gif without ffmpeg) beside run.json (default off)")
    p.add_argument("--video-every", type=cli.positive_int, default=1, metavar="N",
                   help="keep every N-th move in the video (default 1: every move)")
    p.add_argument("--quiet", action="store_true",
                   help="print nothing but errors (default: a line per move)")
    p.add_argument("--calibrate", action="store_true",
                   help="estimate gravity, traction and viscosity from every real move and update "
                        "the imagination before the next cycle (default off)")
    m = p.add_argument_group("favourite motions (off by default: the paper's searches as published)")
    m.add_argument("--memory", type=cli.positive_int, default=None, metavar="K",
                   help="keep the K best real moves and seed them into every planning cycle "
                        "(default off)")
    m.add_argument("--memory-file", default=None, metavar="PATH",
                   help="start from the favourite motions of an earlier run (its DIR/memory.json); "
                        "keeps the file's K unless --memory K is given (default none)")
    m.add_argument("--warm-start", action="store_true",
                   help="seed each planning cycle with the previous winner (DE/PSO: its population; "
                        "default off)")
    robot_arguments(p)
    physics_arguments(p)
    realtime_arguments(p)
    live_view.arguments(p, paused=True)
    return p


def check_memory(args) -> None:
    """Validates --memory K and --memory-file; raises BadInput naming the problem."""
    if args.memory_file is not None:
        favourites.Memory.load(args.memory_file, args.memory)  # MemoryFileError is a BadInput
    elif args.memory is not None:
        try:
            favourites.Memory(args.memory)
        except ValueError as e:
            raise InputError(f"--memory: {e}") from None


def course_name(given: str, t) -> tuple[str, str | None]:
    """The course's part of the default folder's name (DEFAULT_OUT's {terrain}), and a notice when
    it is not the course's own name. A shipped terrain gives its name; a terrain file its file's
    stem, never the "name" inside it: that is the user's text, which may climb out of runs/
    ("../x") or be a shipped terrain's name, whose folder the quick start's runs use."""
    if terrain.is_shipped(given):
        return safe_name(t.name or t.kind), None
    shipped = terrain.available()
    stem = safe_name(pathlib.Path(given).stem)
    if stem in shipped:
        stem += "-file"
    if t.name in shipped or (t.name and safe_name(t.name) != t.name):
        why = "as a shipped terrain is" if t.name in shipped else "which is no folder name"
        return stem, (f"the course in {given} is named {t.name!r:.60}, {why}: its default folder "
                      f"is named after the file")
    return stem, None


def main(argv=None) -> int:
    """The plan command; returns its exit status (0; 130 after Ctrl-C). Bad input exits 2 with one
    line (SystemExit), before anything is written."""
    with interrupt.handled(PROG) as stop:
        return plan(build_parser().parse_args(argv), stop)


def plan(args, stop: interrupt.Interrupt) -> int:
    """Checks everything a run needs, then runs it into its folder (run)."""
    quiet = args.quiet

    def say(text: str = "", end: str = "\n") -> None:
        if not quiet:
            print(text, end=end, file=sys.stderr, flush=True)

    with cli.bad_input(PROG):
        from mjx_imagine.config import PlanConfig
        from mjx_imagine.imagination import imagine

        t = terrain.resolve(args.terrain)
        robot, task = check_robot(args, t.length)
        if robot.name != "tumblebot" and (args.memory or args.memory_file or args.calibrate):
            raise InputError("--memory, --memory-file and --calibrate are the tumblebot's: give them without --robot")
        real, imagined = physics_from(args)
        check_memory(args)  # a malformed memory file exits 2 here, before anything is written
        cli.check_jax_platforms()
        # auto: the cheapest backend for this run on this machine (imagination/cost.py); warp and
        # fused without warp-lang exit 2 here.
        backend = imagine.backend_for_run(args.backend, args.population, args.generations,
                                          args.max_seconds, cached=cache.holds_programs())
        if backend == "fused":  # a course or robot outside its planar subset: refused here, in one line
            from mjx_imagine import world
            from mjx_imagine.imagination import fused

            fused.check(world.imagination_model(t, imagined, robot))
        clock = clock_from(args)
        config = PlanConfig(
            algo=args.algo, generations=args.generations, population=args.population,
            seed=args.seed, backend=args.backend, max_seconds=args.max_seconds,
            real_physics=real, imagined_physics=imagined,
            reverse_and_repeat=args.reverse_and_repeat, memory=args.memory or 0,
            memory_file=args.memory_file, warm_start=args.warm_start, calibrate=args.calibrate,
            robot=args.robot, task=task.spec)
        need = resources.check_request(
            backend, config.population, config.generations, max_seconds=config.max_seconds,
            steps=imagined.steps_per_frame * constants.FRAME_RATE)
        course, notice = course_name(args.terrain, t)
        # the port is bound here, so that one in use ends the command before any planning
        live = live_view.from_args(args, t, real, f"{t.name or t.kind}, {args.algo}, g = "
                                                  f"{args.generations}, p = {args.population}, seed {args.seed}",
                                     robot=args.robot)
        folder = RunFolder(DEFAULT_OUT.format(  # last: it makes the folder
            terrain=course, algo=args.algo, seed=args.seed) if args.out is None else args.out)
    cache.configure(PROG)
    if notice and args.out is None:
        say(f"{notice} ({folder.path})")
    live_view.announce(live)
    # A Ctrl-C before the first move leaves the disk as it was.
    stop.cleanups.append(folder.abandon)
    stop.message = "interrupted before the first move; nothing written" + (
        f", the earlier run in {folder.path} kept" if folder.replaces else "")
    try:
        return run(args, stop, say, t, config, backend, clock, need, folder, live)
    except BaseException:
        stop.mode = "hold"
        folder.abandon()
        raise
    finally:
        if live is not None:
            live.close()


def compile_first(imagination, config, stop: interrupt.Interrupt, say, quiet: bool,
                  realtime: bool = False) -> None:
    """The mjx, warp and fused backends' planning cycle compiled (and run once from the start line,
    with a key of its own: the run's keys are untouched) before the first move, on a thread so that
    Ctrl-C still ends the command at once; one line: "compiling the imagination for p = 4,096 ... 23 s",
    "... 3 s (from the cache)" when every program was read back from the persistent cache."""
    from mjx_imagine.planning.realtime import warm_up

    say(f"compiling the imagination for p = {config.population:,} ...", end="")
    stop.line_open = not quiet
    failed = []

    def work():
        try:
            warm_up(imagination, config, prediction=realtime)
        except BaseException as e:  # noqa: BLE001 - raised again on the main thread
            failed.append(e)

    t0, counted = time.perf_counter(), cache.counts()
    with cache.deferred():  # a cache's warning line waits for the end of this one
        thread = threading.Thread(target=work, name="compile", daemon=True)
        thread.start()
        while thread.is_alive():
            thread.join(0.1)  # Ctrl-C meanwhile: the handler ends the process ("exit" mode)
        say(f" {time.perf_counter() - t0:.0f} s{cache.describe(counted, cache.counts())}" if not failed else "")
        stop.line_open = False
    if failed:
        raise failed[0]


def _episode(t, config, clock, progress, on_move, im, stop, on_generation, watch=None):
    """The run itself: stop-and-think (clock None) or pipelined on `clock`; returns its record."""
    if clock is None:
        from mjx_imagine.planning.episode import run_episode

        return run_episode(t, config, progress=progress, on_move=on_move, imagination=im,
                           stop=stop, on_generation=on_generation, watch=watch)
    from mjx_imagine.planning.realtime import run_pipelined

    return run_pipelined(t, config, clock, progress=progress, on_move=on_move, imagination=im,
                         stop=stop, watch=watch)


def run(args, stop: interrupt.Interrupt, say, t, config, backend: str, clock, need,
        folder: RunFolder, live=None) -> int:
    """Plans into folder.work, then makes it the run at folder.path; returns the exit status."""
    from mjx_imagine.imagination import imagine
    from mjx_imagine.physics import guards
    from mjx_imagine.planning.episode import stderr_progress

    im = imagine.Imagination(t, config.imagined_physics, backend, robot=config.robot, task=config.task)
    who = "" if config.robot == "tumblebot" and config.task == "forward" else \
        f"the {im.robot.name} ({im.robot.motor_count} motors, task {im.task.spec}) "
    say(f"planning {who}on {t.name or t.kind} (L_x = {t.length} m) with {config.algo}, "
        f"g = {config.generations}, p = {config.population}, backend {im.backend} on {im.device}")
    if need.seconds_min > LONG_FIRST_MOVE:
        say(f"{need.work} is a large request: {need.describe()}")
    if folder.replaces:
        say(f"{folder.path} holds an earlier run ({', '.join(folder.replaces)}): this run replaces "
            f"it as a whole when it ends")
    if im.backend in ("mjx", "warp", "fused"):
        compile_first(im, config, stop, say, args.quiet, realtime=clock is not None)
    recorder, on_move = None, None
    if args.video:
        from mjx_imagine import world
        from mjx_imagine.render.video import VideoRecorder

        # A windowed imagination moves its obstacle slots every cycle, while the recorder draws at
        # the end: draw the imagination from the whole course's replica instead.
        drawn = im.model if im.window is None else world.imagination_model(t, config.imagined_physics, im.robot)
        recorder = VideoRecorder(world.real_world(t, config.real_physics, robot=im.robot), drawn, folder.work,
                                 every=args.video_every, progress=not args.quiet)
        on_move = lambda move, frames, ghosts, fittest: recorder.add_move(  # noqa: E731
            frames, ghosts, fittest, t0=move["t"] - 1.0)
    progress = None if args.quiet else stderr_progress
    on_generation = None
    if not args.quiet and need.seconds_min / config.generations > LONG_GENERATION:
        cycle = {"n": 1, "t0": time.perf_counter()}  # the planning cycle under way, its start

        def on_generation(done: int, generations: int) -> None:
            say(f"  generation {done}/{generations} of planning cycle {cycle['n']}: "
                f"{time.perf_counter() - cycle['t0']:.0f} s")
            if done == generations:
                cycle.update(n=cycle["n"] + 1, t0=time.perf_counter())
    record = None
    stop.mode = "raise"  # from here Ctrl-C stops the run cleanly, between or during moves
    try:
        with guards.counted() as warned:
            record = _episode(t, config, clock, progress, on_move, im, stop, on_generation,
                              None if live is None else live.attach(im))
        stop.mode = "hold"
    except KeyboardInterrupt:  # before the first move began
        stop.mode = "hold"
    if record is None or (record.get("interrupted") and not record["moves"]):
        folder.abandon()
        stop.say(stop.message)
        return stop.status
    record["mujoco_warnings"] = warned.kinds  # C MuJoCo's, by kind: guard events (guards.counted)
    if warned.total:
        say(warned.explain())
    interrupted = bool(record.get("interrupted"))
    record["interrupted"] = interrupted
    video_lost, no_video = False, None  # no_video: why the disk refused the video
    if recorder is not None:
        if stop.requested:
            video_lost = True
        else:
            stop.mode = "raise"
            try:
                video = recorder.close()
                stop.mode = "hold"
                if video is not None:
                    record["video"] = pathlib.Path(video).name
            except KeyboardInterrupt:
                stop.mode = "hold"
                video_lost = True
            except OSError as e:  # the record is small and may still fit: keep it
                stop.mode = "hold"
                no_video = e.strerror or str(e)
    try:
        if "memory" in record:  # favourite motions for a later run's --memory-file
            favourites.Memory.from_dict(record["memory"]).save(folder.work / "memory.json")
        write_json(folder.work / "run.json", record)
    except OSError as e:
        folder.abandon()
        kept = ", the earlier run kept" if folder.replaces else ""
        stop.say(f"cannot write the run into {folder.path} ({e.strerror or e}): nothing written{kept}")
        return RUN_LOST
    folder.commit()
    written = folder.path / "run.json"
    if stop.requested:
        n = len(record["moves"])
        what = (f"after {n} move{'s' * (n != 1)} ({record['real_seconds']:.2f} real s): {written} "
                f"holds {'them' if n != 1 else 'it'}, unfinished" if interrupted
                else f"as the run ended: {written} holds the whole run")
        stop.say(f"interrupted {what}" + ("; no video" if video_lost else ""))
        return stop.status
    verdict = "finished" if record["finished"] else "did not finish (time cap)"
    say(f"{verdict} in {record['real_seconds']:.2f} real s, {record['wall_seconds']:.1f} wall s, "
        f"{record['stuck_events']} stuck events -> {written}")
    if no_video is not None:
        stop.say(f"the video was not written ({no_video}); {written} holds the run")
        return VIDEO_LOST
    return 0


if __name__ == "__main__":
    sys.exit(main())
