"""python -m mjx_imagine.terrain: generate, list and draw terrains."""

from __future__ import annotations

import pathlib
import sys

from mjx_imagine import cli
from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_file
from mjx_imagine.terrain import KINDS, TERRAIN_DIR, available, generate, load, resolve, save

PROG = "python -m mjx_imagine.terrain"  # the command as typed, for its error lines


def main(argv=None) -> int:

    parser = cli.Parser(prog=PROG, description="generate, list and draw terrains")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=cli.Parser)
    g = sub.add_parser("generate", help="generate a terrain file from a kind and a seed")
    g.add_argument("--kind", required=True, choices=KINDS)
    g.add_argument("--seed", type=cli.seed, default=0, help="an integer in [0, 2**63) (default 0)")
    g.add_argument("--length", type=cli.positive_float, default=None, help="course length L_x (m)")
    g.add_argument("--out", required=True, help="terrain file to write (.json)")
    g.add_argument("--force", action="store_true", help="overwrite an existing file")
    sub.add_parser("list", help="list the shipped terrains")
    s = sub.add_parser("show", help="draw a terrain (or --all five kinds) to a PNG")
    s.add_argument("terrain", nargs="?", help="shipped terrain name or terrain file")
    s.add_argument("--all", action="store_true", help="draw the five shipped kinds side by side")
    s.add_argument("--out", required=True, help="PNG file to write")
    args = parser.parse_args(argv)

    with cli.bad_input(PROG):
        if args.command == "generate":
            out = pathlib.Path(args.out)
            if out.exists() and not args.force:
                raise InputError(f"{out} exists; pass --force to overwrite it")
            check_out_file(out, (".json",), what="terrain file")  # before generating
            params = {} if args.length is None else {"length": args.length}
            t = generate(args.kind, args.seed, **params)
            save(t, out)
            print(f"{out}: {t.kind}, seed {t.seed}, L_x = {t.length} m, {len(t.obstacles)} obstacles")
        elif args.command == "list":
            for name in available():
                t = load(TERRAIN_DIR / f"{name}.json")
                print(f"{name:12s} {t.kind:11s} seed {t.seed:<4d} L_x {t.length:6.2f} m  "
                      f"{len(t.obstacles):3d} obstacles")
        else:
            from mjx_imagine.render.figures import check_figure_out, terrain_figure

            check_figure_out(args.out)  # before loading or drawing anything
            if args.all == bool(args.terrain):
                raise InputError("give either a terrain or --all")
            terrains = [resolve(k) for k in KINDS] if args.all else [resolve(args.terrain)]
            terrain_figure(terrains, args.out)
            print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
