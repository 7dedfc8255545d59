"""python -m mjx_imagine.render: plots of a run, and stills of its video."""

from __future__ import annotations

import pathlib
import sys

import numpy as np

from mjx_imagine import cli, constants
from mjx_imagine.errors import InputError
from mjx_imagine.io import check_out_file
from mjx_imagine.render.figures import check_figure_out, load_run, run_plot

PROG = "python -m mjx_imagine.render"  # the command as typed, for its error lines


def _load_run(path) -> dict:
    """run.json read and checked (render.figures.load_run); raises InputError."""
    return load_run(path)


# The still's formats: the common ones Pillow writes (checked against Pillow's list when it runs).
STILL_FORMATS = (".png", ".jpg", ".jpeg", ".bmp", ".gif", ".tif", ".tiff", ".webp")


def still_formats() -> tuple[str, ...]:
    from PIL import Image

    Image.init()
    saves = {ext for ext, fmt in Image.registered_extensions().items() if fmt in Image.SAVE}
    return tuple(ext for ext in STILL_FORMATS if ext in saves)


def main(argv=None) -> int:
    parser = cli.Parser(prog=PROG,
                        description="plots of a run, and stills of its video")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=cli.Parser)
    p = sub.add_parser("plot", help="chassis x over time and imagined vs real dx, from a run.json")
    p.add_argument("run", help="run.json, or the directory holding it")
    p.add_argument("--out", required=True, help="PNG file to write")
    s = sub.add_parser("still", help="one frame of a run's video as a PNG")
    s.add_argument("video", help="run.mp4 / run.gif, or the directory holding it")
    s.add_argument("--time", type=cli.nonnegative_float, default=None,
                   help="simulated seconds into the video (default: the middle)")
    s.add_argument("--out", required=True, help="PNG file to write")
    args = parser.parse_args(argv)

    with cli.bad_input(PROG):  # the output first: nothing is read or drawn for a file not writable
        out = check_figure_out(args.out) if args.command == "plot" else \
            check_out_file(args.out, still_formats(), what="still")
        if args.command == "plot":
            run = pathlib.Path(args.run)
            info = run_plot(_load_run(run / "run.json" if run.is_dir() else run), out)
            print(f"{out}: {info['moves']} moves, mean |imagined - real| dx "
                  f"{info['mean_abs_error']:.3f} m over {info['planned']} planned moves"
                  + (f" ({info['flagged']} more with every imagined robot flagged by the guards, "
                     f"left out)" if info["flagged"] else ""))
        else:
            import imageio.v3 as iio

            video = pathlib.Path(args.video)
            if video.is_dir():
                found = [video / n for n in ("run.mp4", "run.gif") if (video / n).exists()]
                if not found:
                    raise InputError(f"no run.mp4 or run.gif in {str(video)!r}")
                video = found[0]
            try:
                n = iio.improps(video, index=None).shape[0]
                index = n // 2 if args.time is None else round(args.time * constants.FRAME_RATE) - 1
                if not 0 <= index < n:
                    raise InputError(f"--time {args.time} is beyond the video's "
                                       f"{n / constants.FRAME_RATE:g} s")
                frame = iio.imread(video, index=index)
            except InputError:
                raise
            except Exception as e:  # imageio raises many kinds for unreadable files
                raise InputError(f"cannot read video {str(video)!r}: {e}") from None
            iio.imwrite(out, np.asarray(frame)[..., :3])
            print(f"{out}: frame {index + 1} of {n} from {video}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
