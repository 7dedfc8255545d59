"""The live view's watch (planning/watch.py): a run as the page draws it, served while it plans.

    live = Live(terrain, port=8080)                 # binds now: a port in use raises InputError
    record = run_episode(terrain, config, imagination=im, watch=live.attach(im))
    live.close()

Each real move's record gains "live" (what the page draws of it, so that `view` can draw it again
from run.json): the real robot at 25 poses, the ghosts of the cycle that planned it, and the best
and median fitness of each of its generations; the record gains "live" with the course. On the cpu
backend the ghosts are the cycle's own imagined robots, recorded as it imagines them (no extra
physics); on the backends that run a whole cycle as one program (mjx, warp, fused on a GPU) they
are imagined once more after the cycle, GHOSTS robots from its start (one more small program to
compile, and a call per move), and the median of a generation is not known there.
"""

from __future__ import annotations

import json
import pathlib
import threading

import numpy as np

from mjx_imagine import world
from mjx_imagine.config import REAL
from mjx_imagine.errors import InputError
from mjx_imagine.live import scene
from mjx_imagine.live.server import Server
from mjx_imagine.planning.watch import Watch

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8080
FORMAT = 1  # of run.json's "live" parts: bump when the page can no longer draw older records
GHOSTS = 1 + scene.BEST + scene.REST  # robots re-imagined per cycle where the cycle is one program
PAGE = pathlib.Path(__file__).with_name("page.html")
WAIT_SECONDS = 0.1  # a paused planner looks at Ctrl-C this often


def page() -> bytes:
    return PAGE.read_bytes()


def dumps(message: dict) -> str:
    return json.dumps(message, separators=(",", ":"), allow_nan=False)


class Live(Watch):
    """Serves the page on host:port and tells it the run as it happens (the module docstring).
    paused: the planner waits before its first move until a browser says go (or the last browser
    closes: a planner is never left waiting for a page nobody is looking at). terrain None: no run
    yet; next_run names each run of a study in turn."""

    def __init__(self, terrain=None, physics=REAL, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 paused: bool = False, title: str = "", robot=None):
        self.imagination = self.pending = None
        self._cv = threading.Condition()
        self.paused, self.steps, self.moves, self.clients = paused, 0, 0, 0
        self.server = Server(host, port, page(), self._command, self._clients)
        if terrain is not None:
            self.next_run(terrain, physics, title, robot)

    def next_run(self, terrain, physics=REAL, title: str = "", robot=None) -> Live:
        """The page starts again with a new run of `robot` (default the tumblebot) on `terrain` (what
        it kept of the last is dropped, in the browsers and here); returns the watch."""
        self._flush()
        self.model = world.real_world(terrain, physics, robot=robot)
        self.poser = scene.Poser(self.model)
        self.course = scene.course(terrain)
        self.start = self.poser.pose(world.start(self.model).qpos)
        self.ghosts = scene.Ghosts()
        self.drawn: dict[int, dict] = {}  # id(cycle) -> its ghosts and generations
        self.cycles, self.moves = 0, 0
        self.pending = None  # the last move, told once its record is complete (between, ended)
        self.server.reset(dumps({"type": "course", "course": self.course, "start": self.start,
                                 "title": title, "replay": False}))
        self._status()
        return self

    @property
    def address(self) -> str:
        return self.server.address

    def attach(self, imagination) -> Live:
        """Tells the watch the imagination it watches (needed for the re-imagined ghosts of the
        one-program backends); returns the watch."""
        self.imagination = imagination
        return self

    def close(self) -> None:
        self.server.close()

    # -- the planner's thread --------------------------------------------------------------------

    def between(self, moves: int) -> None:
        self._flush()
        with self._cv:
            self.moves = moves
            if self.paused and self.steps == 0:
                self._status()
                while self.paused and self.steps == 0:
                    self._cv.wait(WAIT_SECONDS)  # Ctrl-C raises here, between moves
            if self.paused:
                self.steps -= 1
            self._status(running=True)

    def imagined(self, rates, result) -> None:
        self.ghosts.add(rates, result.fitness, result.frames)

    def cycled(self, cycle, state) -> None:
        ghosts, self.ghosts = self.ghosts, scene.Ghosts()
        generations = ghosts.generations
        if not ghosts.rates and self.imagination is not None:
            # one program per cycle: its winner and some of its last generation, imagined again
            pool = np.vstack([cycle.rates[None], cycle.last_rates])[:GHOSTS]
            pool = np.vstack([pool, np.repeat(pool[:1], GHOSTS - len(pool), 0)])  # one size, one compile
            robot = self.imagination.robot
            pool = np.clip(pool, robot.low, robot.high)
            seen = self.imagination.imagine(state, pool, record=True)
            ghosts.add(pool, seen.fitness, seen.frames)
            generations = [(round(float(b), scene.DIGITS), None) for b in cycle.history]
        self.cycles += 1
        self.drawn[id(cycle)] = {
            "ghosts": ghosts.draw(self.poser, state.qpos, cycle.rates, self.cycles),
            "generations": [list(g) for g in generations]}
        while len(self.drawn) > 4:  # plans discarded by the pipelined loop
            self.drawn.pop(next(iter(self.drawn)))

    def moved(self, move: dict, frames, cycle) -> None:
        self._flush()
        drawn = self.drawn.pop(id(cycle), None) if cycle is not None else None
        move["live"] = {
            "robot": self.poser.poses(frames[scene.ROBOT_EVERY - 1::scene.ROBOT_EVERY]),
            "ghosts": [] if drawn is None else drawn["ghosts"],
            "generations": [] if drawn is None else drawn["generations"]}
        self.pending = move

    def ended(self, record: dict) -> None:
        self._flush()
        record["live"] = {"format": FORMAT, "course": self.course, "start": self.start}
        self.server.publish(dumps({"type": "end", "finished": record["finished"],
                                   "real_seconds": record["real_seconds"],
                                   "interrupted": bool(record.get("interrupted")),
                                   "moves": len(record["moves"])}))

    def _flush(self) -> None:
        if self.pending is not None:
            self.server.publish(dumps({"type": "move", "move": self.pending}))
            self.pending = None

    # -- the server's thread ---------------------------------------------------------------------

    def _status(self, running: bool = False) -> None:
        """Tells the browsers whether the planner is paused (call holding self._cv)."""
        self.server.publish(dumps({"type": "status", "paused": self.paused and not running,
                                   "moves": self.moves}))

    def _command(self, message: dict) -> None:
        with self._cv:
            if message.get("type") == "pause":
                self.paused, self.steps = bool(message.get("paused")), 0
            elif message.get("type") == "step":  # one more move, then paused again
                self.paused, self.steps = True, self.steps + 1
            else:
                return
            self._cv.notify_all()

    def _clients(self, n: int) -> None:
        with self._cv:
            self.clients = n
            if n == 0 and self.paused:  # nobody can press resume any more
                self.paused, self.steps = False, 0
                self._cv.notify_all()


def replay(record: dict, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, title: str = "") -> Server:
    """Serves a finished run (a run.json recorded with a live watch) to the same page, every move
    at once, the page's slider over them; raises InputError for a run without its live record."""
    live = record.get("live")
    if not isinstance(live, dict) or live.get("format") != FORMAT or any(
            not isinstance(m, dict) or "live" not in m for m in record.get("moves", [])):
        raise InputError("the run holds no live record to draw: plan it with --live "
                         "(python -m mjx_imagine.plan ... --live) to view it")
    server = Server(host, port, page())
    server.publish(dumps({"type": "course", "course": live["course"], "start": live["start"],
                          "title": title, "replay": True}))
    for move in record["moves"]:
        server.publish(dumps({"type": "move", "move": move}))
    server.publish(dumps({"type": "end", "finished": record.get("finished", False),
                          "real_seconds": record.get("real_seconds", 0.0),
                          "interrupted": bool(record.get("interrupted")),
                          "moves": len(record["moves"])}))
    return server
