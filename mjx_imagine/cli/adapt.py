"""python -m mjx_imagine.adapt: mismatched physics and online calibration; the study is
mjx_imagine/studies/adapt.py. Bad input exits 2 with one line."""

from __future__ import annotations

import sys

from mjx_imagine import cli, terrain
from mjx_imagine.cli import cache, interrupt
from mjx_imagine.config import ALGOS, BACKENDS, PlanConfig
from mjx_imagine.io import check_out_dir
from mjx_imagine.studies import adapt
from mjx_imagine.studies.adapt import MISMATCHES

PROG = "python -m mjx_imagine.adapt"  # the command as typed, for its error lines


def resolve_terrain(name):
    """The --terrain flag's terrain (a seam: tests put a small one here)."""
    return terrain.resolve(name)


def build_parser():
    p = cli.Parser(prog=PROG, description=cli.description(adapt.__doc__))
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--trials", type=cli.positive_int, default=3, help="trials per cell (default 3)")
    p.add_argument("--terrain", default="flat", help="shipped terrain name or file (default flat)")
    p.add_argument("--algo", default="random", choices=ALGOS,
                   help="the search (default random)")
    p.add_argument("-g", "--generations", type=cli.positive_int, default=4, metavar="G",
                   help="generations of each planning cycle (default 4)")
    p.add_argument("-p", "--population", type=cli.positive_int, default=32, metavar="P",
                   help="imagined robots of each generation (default 32)")
    p.add_argument("--seed", type=cli.seed, default=0, help="first trial's search seed (default 0)")
    p.add_argument("--backend", default="cpu", choices=BACKENDS,
                   help="where the imagination runs, as plan's --backend (default cpu)")
    p.add_argument("--max-seconds", type=cli.time_cap, default=120.0,
                   help="time cap per trial in real seconds (default 120)")
    p.add_argument("--mismatch", default=",".join(MISMATCHES),
                   help=f"comma-separated subset of {','.join(MISMATCHES)} (default all)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv=None) -> int:
    """The adapt command; returns its exit status (0; 130 after Ctrl-C)."""
    with interrupt.handled(PROG) as stop:
        return _main(build_parser().parse_args(argv), stop)


def _main(args, stop: interrupt.Interrupt) -> int:
    with cli.bad_input(PROG):
        mismatches = cli.choices(args.mismatch, MISMATCHES, "mismatch")
        cli.check_seeds(args.seed, args.trials)
        t = resolve_terrain(args.terrain)
        out = check_out_dir(args.out)
        PlanConfig(algo=args.algo, generations=args.generations, population=args.population,
                   backend=args.backend, max_seconds=args.max_seconds)  # validates
        from mjx_imagine.imagination import imagine  # JAX: loaded only for a run

        cli.check_jax_platforms()
        backend = imagine.resolve_backend(args.backend, args.population, args.generations,
                                          cached=cache.holds_programs())
    cache.configure(PROG)
    from mjx_imagine.physics import guards
    from mjx_imagine.planning.episode import stderr_progress

    say = None if args.quiet else stderr_progress
    with guards.counted() as warned:  # mismatched worlds diverge now and then: one line, at the end
        done = interrupt.study(stop, lambda: adapt.study(
            t, out, mismatches, trials=args.trials, algo=args.algo, generations=args.generations,
            population=args.population, seed=args.seed, backend=backend,
            max_seconds=args.max_seconds, say=say) or True,
            f"interrupted: {out} keeps the runs finished so far; the same command goes on from them")
    if done is None:
        return stop.status
    if say and warned.total:
        say(warned.explain())
    if say:
        say(f"wrote {out / 'table.md'}, table.csv, summary.json, adaptation.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
