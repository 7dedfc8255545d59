"""python -m mjx_imagine.view RUN_DIR: a finished run in the live page, a slider over its moves.

    python -m mjx_imagine.view runs/spheres [--port N] [--host ADDRESS]

The run must have been planned with --live (its run.json then holds what the page draws: the
robot's poses, the ghosts and the fitness of every move). Prints the page's address on one line
and serves it until Ctrl-C (exit status 130, as every command here).
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys
import time

from mjx_imagine import cli
from mjx_imagine.cli import interrupt
from mjx_imagine.errors import InputError
from mjx_imagine.io import read_json

PROG = "python -m mjx_imagine.view"
POLL_SECONDS = 0.2


def build_parser():
    p = cli.Parser(prog=PROG, description=cli.description(__doc__))
    p.add_argument("run", metavar="RUN_DIR", help="a run's folder (plan --out), or its run.json")
    p.add_argument("--port", type=cli.port, default=None, metavar="N",
                   help="the page's port (default 8080; 0: any free port)")
    p.add_argument("--host", default=None, metavar="ADDRESS",
                   help="the address to serve on (default 127.0.0.1: this machine alone)")
    return p


def main(argv=None) -> int:
    with interrupt.handled(PROG) as stop:
        args = build_parser().parse_args(argv)
        with cli.bad_input(PROG):
            if importlib.util.find_spec("websockets") is None:
                raise InputError("the view needs the websockets package: pip install -e '.[live]' "
                                 "in the project")
            from mjx_imagine.live import watcher

            run = pathlib.Path(args.run)
            path = run / "run.json" if run.is_dir() else run
            record = read_json(path, "run")
            if not isinstance(record, dict):
                raise InputError(f"run file {str(path)!r} holds no run record")
            title = (f"{record.get('terrain', '?')}, {record.get('algo', '?')}, g = "
                     f"{record.get('generations', '?')}, p = {record.get('population', '?')}, seed "
                     f"{record.get('seed', '?')} ({path.parent.name or path.name})")
            server = watcher.replay(record, watcher.DEFAULT_HOST if args.host is None else args.host,
                                    watcher.DEFAULT_PORT if args.port is None else args.port, title)
        stop.mode = "hold"  # Ctrl-C: the loop below ends, the server closes
        stop.message = f"stopped serving {path}"
        print(f"view of {path} on {server.address} (Ctrl-C ends it)", file=sys.stderr, flush=True)
        while not stop.requested:
            time.sleep(POLL_SECONDS)
        server.close(wait=0.0)
        stop.say(stop.message)
        return stop.status
