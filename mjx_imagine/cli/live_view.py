"""--live, --port, --host (and plan's --paused) for the commands that plan: the live view's flags,
checked before any work (a port in use exits 2 with one line), and its address line."""

from __future__ import annotations

import importlib.util
import sys

from mjx_imagine import cli
from mjx_imagine.errors import InputError


def arguments(parser, paused: bool = False) -> None:
    v = parser.add_argument_group("the live view in a browser (mjx_imagine/live/; the live extra)")
    v.add_argument("--live", action="store_true",
                   help="serve a page that draws the run as it plans: the robot, its imagined "
                        "robots, the fitness and the moves, with pause (default off)")
    v.add_argument("--port", type=cli.port, default=None, metavar="N",
                   help="with --live: the page's port (default 8080; 0: any free port)")
    v.add_argument("--host", default=None, metavar="ADDRESS",
                   help="with --live: the address to serve on (default 127.0.0.1: this machine "
                        "alone; 0.0.0.0 lets every machine that reaches this one watch and pause)")
    if paused:
        v.add_argument("--paused", action="store_true",
                       help="with --live: wait for the page's resume (or one move) before the first "
                            "move (default off)")


def from_args(args, terrain=None, physics=None, title: str = "", robot=None):
    """The live view's watch, its port bound (None without --live); raises InputError for a port
    in use, a host not of this machine, the live extra missing, or its flags without --live."""
    paused = getattr(args, "paused", False)
    if not args.live:
        for flag, value in (("--port", args.port), ("--host", args.host), ("--paused", paused)):
            if value not in (None, False):
                raise InputError(f"{flag} needs --live")
        return None
    if importlib.util.find_spec("websockets") is None:
        raise InputError("--live needs the websockets package: pip install -e '.[live]' in the project")
    from mjx_imagine.config import REAL
    from mjx_imagine.live.watcher import DEFAULT_HOST, DEFAULT_PORT, Live

    return Live(terrain, REAL if physics is None else physics,
                DEFAULT_HOST if args.host is None else args.host,
                DEFAULT_PORT if args.port is None else args.port, paused=paused, title=title,
                robot=robot)


def announce(live) -> None:
    """The page's address, on one line of stderr, even with --quiet: the page is what was asked for."""
    if live is not None:
        print(f"live view on {live.address}", file=sys.stderr, flush=True)
