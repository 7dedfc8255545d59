"""python -m mjx_imagine.consistency: the paper's repeatability study (Sect. IV); see
mjx_imagine/studies/consistency/. Bad input exits 2 with one line; results are printed here."""

from __future__ import annotations

import sys

from mjx_imagine import cli
from mjx_imagine.cli import cache, interrupt
from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_dir
from mjx_imagine.studies import consistency
from mjx_imagine.studies.consistency.options import BACKENDS, MODES, PHYSICS_NAMES, SOLVER_NAMES

PROG = "python -m mjx_imagine.consistency"  # the command as typed, for its error lines


def build_parser():
    p = cli.Parser(prog=PROG, description=cli.description(consistency.__doc__))
    p.add_argument("--out", required=True, help="directory for summary.json, summary.md and the figures")
    p.add_argument("--trials", type=cli.positive_int, default=20, help="rate vectors (default 20)")
    p.add_argument("--repeats", type=cli.positive_int, default=100,
                   help="repeats of each trial (default 100, at least 2)")
    p.add_argument("--mjx-repeats", type=cli.positive_int, default=None,
                   help="repeats on the mjx backend (default: --repeats)")
    p.add_argument("--backends", default="cpu,mjx", help="comma-separated: cpu, mjx (default both)")
    p.add_argument("--modes", default=",".join(MODES),
                   help="comma-separated reset modes: " + ", ".join(MODES) + " (default all)")
    p.add_argument("--mjx-modes", default=None, help="reset modes on the mjx backend (default: --modes)")
    p.add_argument("--cpu-solvers", default="newton,pgs",
                   help="constraint solvers run on the cpu backend: newton (the model's), cg, pgs "
                        "(an iterative impulse solver like PyMunk's); default newton,pgs")
    p.add_argument("--physics", default="real", choices=PHYSICS_NAMES,
                   help="the real world's or the imagination's settings (default real)")
    p.add_argument("--seed", type=cli.seed, default=0, help="seeds the rates and the start state, an integer in [0, 2**63) (default 0)")
    p.add_argument("--terrain", default="rectangles", help="shipped terrain, terrain file or kind (default rectangles)")
    p.add_argument("--sweep-moves", type=int, default=200,
                   help="random moves per force range in the force range sweep (0: no sweep; default 200)")
    p.add_argument("--gpu-runs", default=None, metavar="DIR[,DIR...]",
                   help="run nothing: add the GPU run-to-run results of these earlier GPU studies "
                        "(their summary.json) to --out's summary and rewrite its summary.md (default: "
                        "none, run the study)")
    return p


def parse(argv=None):
    return build_parser().parse_args(argv)


def main(argv=None) -> int:
    """The consistency command; returns its exit status (0; 130 after Ctrl-C)."""
    with interrupt.handled(PROG) as stop:
        return _main(argv, parse(argv), stop)


def _main(argv, args, stop: interrupt.Interrupt) -> int:
    with cli.bad_input(PROG):
        out = check_out_dir(args.out)
        backends = tuple(cli.choices(args.backends, BACKENDS, "backend"))
        modes = tuple(cli.choices(args.modes, MODES, "mode"))
        mjx_modes = modes if args.mjx_modes is None else tuple(cli.choices(args.mjx_modes, MODES, "mode"))
        solvers = tuple(cli.choices(args.cpu_solvers, SOLVER_NAMES, "solver"))
        if "newton" not in solvers:
            raise InputError("--cpu-solvers must include newton (the model's own solver)")
        if args.repeats < 2 or (args.mjx_repeats is not None and args.mjx_repeats < 2):
            raise InputError("--repeats must be at least 2: a spread needs repeats")
        if args.trials > 1000 or args.repeats > 100_000 or (args.mjx_repeats or 0) > 100_000:
            raise InputError("--trials must be <= 1000 and --repeats <= 100000")
        if not 0 <= args.sweep_moves <= 100_000:
            raise InputError("--sweep-moves must lie in [0, 100000]")
        # The study's modules load JAX and MuJoCo: only once the flags are known to be good.
        from mjx_imagine.studies.consistency.scene import study_terrain
        from mjx_imagine.studies.consistency.study import StudyConfig, merge_gpu_runs, study

        if args.gpu_runs is not None:
            summary = merge_gpu_runs(out, [d for d in args.gpu_runs.split(",") if d])
            print(out / "summary.md")
            print(f"gpu_run_to_run: {summary['answers']['gpu_run_to_run']}")
            return 0
        cli.check_jax_platforms()
        whole = study_terrain(args.terrain)
        command = " ".join(["python -m mjx_imagine.consistency"] + list(sys.argv[1:] if argv is None
                                                                         else argv))
        config = StudyConfig(args.trials, args.repeats, args.mjx_repeats or args.repeats, backends,
                             modes, mjx_modes, solvers, args.physics, args.seed, args.sweep_moves)
        out.mkdir(parents=True, exist_ok=True)
        cache.configure(PROG)
        # Written once, at the end: a stopped study leaves its folder as it was.
        summary = interrupt.study(stop, lambda: study(whole, config, out, command),
                                  f"interrupted: nothing written to {out}")
    if summary is None:
        return stop.status
    print(out / "summary.md")
    for k, v in summary["answers"].items():
        print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
