"""python -m mjx_imagine.plan: plan by imagination and move the robot to the finish line.

    python -m mjx_imagine.plan --terrain spheres
    python -m mjx_imagine.plan --terrain terrains/rectangles.json --algo de -g 30 -p 5 --out runs/x
    python -m mjx_imagine.plan --terrain spheres --realtime [--time-scale S | --latency L]

With --realtime the world does not wait while the robot plans (planning/realtime.py). Writes
DIR/run.json (atomically, at the end) and, with --video, an animation of the real robot with
its imagined population. With --memory K or --memory-file PATH the run's favourite motions are saved
as DIR/memory.json, which a later run can load with --memory-file. Progress goes to stderr, one line
per move.
"""

from __future__ import annotations

import pathlib
import sys

from mjx_imagine import cli
from mjx_imagine.config import BACKENDS, IMAGINED, REAL
from mjx_imagine.errors import InputError
from mjx_imagine.imagination import imagine
from mjx_imagine.io import check_out_dir, write_json
from mjx_imagine.planning import memory as favourites
from mjx_imagine.planning import search

DEFAULT_OUT = "runs/{terrain}-{algo}-seed{seed}"
PROG = "python -m mjx_imagine.plan"  # the command as typed, for its error lines


def physics_arguments(parser) -> None:
    k = parser.add_argument_group("physics knobs (both worlds; --imagined-* override the imagination)")
    k.add_argument("--gravity", type=cli.positive_float, help="m/s^2 (default 9)")
    k.add_argument("--viscosity", type=cli.nonnegative_float, help="Pa s of the medium (default 0)")
    k.add_argument("--friction", type=cli.positive_float, help="traction of every surface (default 2)")
    k.add_argument("--imagined-gravity", type=cli.positive_float)
    k.add_argument("--imagined-viscosity", type=cli.nonnegative_float)
    k.add_argument("--imagined-friction", type=cli.positive_float)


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
                        "a late plan leaves the robot holding its last rates")
    r.add_argument("--time-scale", type=cli.positive_float, default=None, metavar="S",
                   help="with --realtime: real seconds per wall second (default 1; the planning "
                        "budget is 1/S s a move)")
    r.add_argument("--latency", type=cli.nonnegative_float, default=None, metavar="L",
                   help="with --realtime: every plan takes L real seconds instead of its wall time "
                        "(0: always ready), a deterministic twin of the clock")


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


def build_parser():
    p = cli.Parser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--terrain", default="flat", help="shipped terrain name or terrain file (default flat)")
    p.add_argument("--algo", default="random", choices=tuple(search.SEARCHES))
    p.add_argument("-g", "--generations", type=cli.positive_int, default=4)
    p.add_argument("-p", "--population", type=cli.positive_int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=BACKENDS,
                   help="mjx (batched JAX), cpu (mujoco.rollout threads), auto: mjx on an accelerator")
    p.add_argument("--out", default=None, help=f"output directory (default {DEFAULT_OUT})")
    p.add_argument("--max-seconds", type=cli.positive_float, default=300.0,
                   help="time cap in real seconds (default 300)")
    p.add_argument("--reverse-and-repeat", action="store_true",
                   help="reverse a planned move that did not advance (the paper's early behaviour)")
    p.add_argument("--video", action="store_true", help="write run.mp4 (or run.gif) beside run.json")
    p.add_argument("--video-every", type=cli.positive_int, default=1,
                   help="keep every N-th move in the video")
    p.add_argument("--quiet", action="store_true", help="no per-move progress")
    p.add_argument("--calibrate", action="store_true",
                   help="estimate gravity, traction and viscosity from every real move and update "
                        "the imagination before the next cycle")
    m = p.add_argument_group("favourite motions (off by default: the paper's searches as published)")
    m.add_argument("--memory", type=cli.positive_int, default=None, metavar="K",
                   help="keep the K best real moves and seed them into every planning cycle")
    m.add_argument("--memory-file", default=None, metavar="PATH",
                   help="start from the favourite motions of an earlier run (its DIR/memory.json); "
                        "keeps the file's K unless --memory K is given")
    m.add_argument("--warm-start", action="store_true",
                   help="seed each planning cycle with the previous winner (DE/PSO: its population)")
    physics_arguments(p)
    realtime_arguments(p)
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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    with cli.bad_input(PROG):
        from mjx_imagine import terrain
        from mjx_imagine.config import PlanConfig
        from mjx_imagine.planning.episode import run_episode, stderr_progress

        t = terrain.resolve(args.terrain)
        real, imagined = physics_from(args)
        out = check_out_dir(args.out or DEFAULT_OUT.format(
            terrain=t.name or t.kind, algo=args.algo, seed=args.seed))
        check_memory(args)  # a malformed memory file exits 2 here, before anything is written
        imagine.resolve_backend(args.backend)  # so does warp without warp-lang
        clock = clock_from(args)
        config = PlanConfig(
            algo=args.algo, generations=args.generations, population=args.population,
            seed=args.seed, backend=args.backend, max_seconds=args.max_seconds,
            real_physics=real, imagined_physics=imagined,
            reverse_and_repeat=args.reverse_and_repeat, memory=args.memory or 0,
            memory_file=args.memory_file, warm_start=args.warm_start, calibrate=args.calibrate)
    progress = None if args.quiet else stderr_progress
    im = imagine.Imagination(t, config.imagined_physics, config.backend)
    print(f"planning on {t.name or t.kind} (L_x = {t.length} m) with {args.algo}, g = {args.generations}, "
          f"p = {args.population}, backend {im.backend} on {im.device}", file=sys.stderr, flush=True)
    recorder, on_move = None, None
    if args.video:
        from mjx_imagine import world
        from mjx_imagine.render.video import VideoRecorder

        out.mkdir(parents=True, exist_ok=True)
        # A windowed imagination moves its obstacle slots every cycle, while the recorder draws at
        # the end: draw the imagination from the whole course's replica instead.
        drawn = im.model if im.window is None else world.imagination_model(t, imagined)
        recorder = VideoRecorder(world.real_world(t, real), drawn, out / "run.mp4",
                                 every=args.video_every)
        on_move = lambda move, frames, ghosts, fittest: recorder.add_move(  # noqa: E731
            frames, ghosts, fittest, t0=move["t"] - 1.0)
    if clock is None:
        record = run_episode(t, config, progress=progress, on_move=on_move, imagination=im)
    else:
        from mjx_imagine.planning.realtime import run_pipelined

        record = run_pipelined(t, config, clock, progress=progress, on_move=on_move, imagination=im)
    out.mkdir(parents=True, exist_ok=True)
    if recorder is not None:
        video = recorder.close()
        if video is not None:
            record["video"] = pathlib.Path(video).name
    if "memory" in record:  # favourite motions for a later run's --memory-file
        favourites.Memory.from_dict(record["memory"]).save(out / "memory.json")
    write_json(out / "run.json", record)
    verdict = "finished" if record["finished"] else "did not finish (time cap)"
    print(f"{verdict} in {record['real_seconds']:.2f} real s, {record['wall_seconds']:.1f} wall s, "
          f"{record['stuck_events']} stuck events -> {out / 'run.json'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
