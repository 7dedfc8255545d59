"""python -m mjx_imagine.realtime: planning while moving against stopping to think; the study is
mjx_imagine/studies/realtime.py. Bad input exits 2 with one line. With --live the live page shows
each run in turn (cli/live_view.py)."""

from __future__ import annotations

import sys

from mjx_imagine import cli
from mjx_imagine.cli import cache, interrupt, live_view
from mjx_imagine.config import ALGOS, BACKENDS, PlanConfig
from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_dir
from mjx_imagine.studies import realtime
from mjx_imagine.terrain import KINDS, check_length

PROG = "python -m mjx_imagine.realtime"  # the command as typed, for its error lines


def populations(text: str, what: str) -> list[int]:
    try:
        ps = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        ps = []
    if not ps or min(ps) < 1:
        raise InputError(f"{what} must be comma-separated integers >= 1, got {text!r}")
    return sorted(set(ps))


def build_parser():
    p = cli.Parser(prog=PROG, description=cli.description(realtime.__doc__))
    p.add_argument("--out", required=True, help="output directory (resumes the runs already there)")
    p.add_argument("--parts", default=",".join(realtime.PARTS),
                   help=f"comma-separated subset of {','.join(realtime.PARTS)} (default all)")
    p.add_argument("--terrains", default=",".join(realtime.TERRAINS), help=f"terrain kinds of the loops part (default {','.join(realtime.TERRAINS)})")
    p.add_argument("--algos", default=",".join(realtime.ALGOS),
                   help=f"searches of the loops part (default {','.join(realtime.ALGOS)})")
    p.add_argument("--trials", type=cli.positive_int, default=6,
                   help="trials per cell of the loops part (default 6)")
    p.add_argument("-g", "--generations", type=cli.positive_int, default=4, metavar="G",
                   help="generations of each planning cycle (default 4)")
    p.add_argument("-p", "--population", type=cli.positive_int, default=32, metavar="P",
                   help="the loops part's population (default 32)")
    p.add_argument("--length", type=cli.positive_float, default=4.0,
                   help="course length L_x in m (default 4: short courses)")
    p.add_argument("--max-seconds", type=cli.time_cap, default=30.0,
                   help="time cap per run in real seconds (default 30)")
    p.add_argument("--populations", default="8,16,32,64,128,256",
                   help="the population part's p (default 8,16,32,64,128,256)")
    p.add_argument("--budget-populations", default="8,16,32,64,128,256,512",
                   help="the budget part's p grid (default 8,...,512; refined around the budget)")
    p.add_argument("--budget-cycles", type=cli.positive_int, default=3,
                   help="timed cycles per p in the budget part (default 3)")
    p.add_argument("--figure-terrain", default="spheres", choices=KINDS,
                   help="the population part's terrain kind (default spheres)")
    p.add_argument("--figure-algo", default="pso", choices=ALGOS,
                   help="the population part's search (default pso)")
    p.add_argument("--figure-trials", type=cli.positive_int, default=3,
                   help="trials per population and loop in the population part (default 3)")
    p.add_argument("--backend", default="cpu", choices=BACKENDS,
                   help="where the imagination runs, as plan's --backend (default cpu)")
    p.add_argument("--robot", default="tumblebot", metavar="NAME|FILE",
                   help="the robot of every run, as plan's --robot (default tumblebot)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    live_view.arguments(p)
    return p


def main(argv=None) -> int:
    """The realtime command; returns its exit status (0; 130 after Ctrl-C)."""
    with interrupt.handled(PROG) as stop:
        return _main(build_parser().parse_args(argv), stop)


def _main(args, stop: interrupt.Interrupt) -> int:
    with cli.bad_input(PROG):
        out = check_out_dir(args.out)
        parts = cli.choices(args.parts, realtime.PARTS, "part")
        kinds = cli.choices(args.terrains, KINDS, "terrain kind")
        algos = cli.choices(args.algos, ALGOS, "search")
        pops = populations(args.populations, "--populations")
        budget_pops = populations(args.budget_populations, "--budget-populations")
        PlanConfig(generations=args.generations, population=args.population, backend=args.backend,
                   max_seconds=args.max_seconds)  # validates
        from mjx_imagine import robot as robots

        robots.resolve(args.robot)  # a file outside the robot contract: exit 2 here
        for kind in kinds:
            check_length(kind, args.length, what="--length: ")
        from mjx_imagine.imagination import imagine  # JAX: loaded only for a run

        cli.check_jax_platforms()
        backend = imagine.resolve_backend(args.backend, args.population, args.generations,
                                          cached=cache.holds_programs())
        live = live_view.from_args(args)  # each run is shown in turn; a port in use exits 2 here
    cache.configure(PROG)
    live_view.announce(live)
    from mjx_imagine.physics import guards
    from mjx_imagine.planning.episode import stderr_progress

    say = None if args.quiet else stderr_progress
    with guards.counted() as warned:  # C MuJoCo's warnings: one line at the end, not among the runs'
        done = interrupt.study(stop, lambda: realtime.study(
            out, terrains_=kinds, algos=algos, trials=args.trials, population=args.population,
            generations=args.generations, length=args.length, max_seconds=args.max_seconds,
            populations=pops, budget_populations=budget_pops, budget_cycles=args.budget_cycles,
            figure_terrain=args.figure_terrain, figure_algo=args.figure_algo,
            figure_trials=args.figure_trials, parts=parts, backend=backend, say=say, robot=args.robot,
            live=live),
            f"interrupted: {out} keeps the runs finished so far; the same command goes on from them")
    if live is not None:
        live.close()
    if done is None:
        return stop.status
    if say and warned.total:
        say(warned.explain())
    if say:
        say(f"wrote {out / done['files'][0]}, {', '.join(done['files'][1:])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
