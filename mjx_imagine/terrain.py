"""Terrains: seeded generators, a small JSON file format, validation and a command line.

A terrain is a frozen description (kind, seed, course length L_x, static obstacles in the x-z plane).
The same description builds the MJCF of both worlds (see world.py). Obstacles are boxes (half sizes in
x and z), spheres (centred on the plane, so they act as circles) and, in a course of kind `custom`
(a hand-written file), capsules lying along x (radius and half-length).

    python -m mjx_imagine.terrain generate --kind rectangles --seed 3 --out runs/x.json
    python -m mjx_imagine.terrain list
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import sys
from typing import Callable

import numpy as np

from mjx_imagine.errors import TerrainError
from mjx_imagine.io import read_json, write_text

KINDS = ("flat", "rectangles", "spheres", "staircase", "alternator")  # the generators
CUSTOM = "custom"  # a hand-written course: any mix of shapes, checked by check_custom
FILE_KINDS = KINDS + (CUSTOM,)
# shape -> number of size values (box: half x, half z; sphere: radius; capsule: radius, half-length)
SHAPES = {"box": 2, "sphere": 1, "capsule": 2}
FORMAT = "mjx_imagine.terrain/1"
TERRAIN_DIR = pathlib.Path(__file__).resolve().parent.parent / "terrains"

MAX_OBSTACLES = 2000
MAX_LENGTH = 1000.0
MAX_SIZE = 20.0
START_CLEARANCE = 1.0  # no obstacle starts within this distance of the robot's start at x = 0
MIN_LENGTH = 1.0  # the shortest course a terrain file may hold
# The shortest course each generator can place its obstacles on, between START_CLEARANCE and 0.3 m
# before the finish (rectangles: posts up to 0.35 m half-wide; spheres: radii up to 0.45 m;
# alternator: each of its 2 walls with its tunnel needs a span of at least 0.5 m). A staircase course
# is lengthened to fit its stairs.
MIN_GENERATED = {"flat": MIN_LENGTH, "rectangles": 2.0, "spheres": 2.0, "staircase": MIN_LENGTH,
                 "alternator": 3.0}


@dataclasses.dataclass(frozen=True)
class Obstacle:
    shape: str  # "box" or "sphere"
    x: float
    z: float
    size: tuple[float, ...]  # box: (half_x, half_z); sphere: (radius,)

    @property
    def x_extent(self) -> tuple[float, float]:
        half = self.size[0] + self.size[1] if self.shape == "capsule" else self.size[0]
        return self.x - half, self.x + half


@dataclasses.dataclass(frozen=True)
class Terrain:
    kind: str
    seed: int
    length: float  # L_x: the finish line's x (m)
    obstacles: tuple[Obstacle, ...] = ()
    name: str = ""

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "name": self.name,
            "kind": self.kind,
            "seed": self.seed,
            "length": self.length,
            "obstacles": [
                {"shape": o.shape, "x": o.x, "z": o.z, "size": list(o.size)} for o in self.obstacles
            ],
        }


# ----------------------------------------------------------------------------------------------
# Generators: pure functions of (seed, parameters).


def _r(v: float) -> float:
    return round(float(v), 4)  # millimetre-scale values keep the files short and readable


def flat(seed: int = 0, length: float = 8.0) -> Terrain:
    return Terrain("flat", seed, length)


def rectangles(seed: int = 0, length: float = 8.0, count: int = 16) -> Terrain:
    """Random boxes; overlapping boxes make notches and steps, and pairs of tall posts make pits and
    concave traps the robot can fall into."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(count):
        hx = rng.uniform(0.05, 0.35)
        hz = rng.uniform(0.04, 0.3)
        x = rng.uniform(START_CLEARANCE + hx, length - 0.3)
        obstacles.append(Obstacle("box", _r(x), _r(hz), (_r(hx), _r(hz))))
        if rng.uniform() < 0.2:  # a pit: a second post a little further on
            gap, hz2 = rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.3)
            x2 = min(x + hx + gap + 0.05, length - 0.3)
            obstacles.append(Obstacle("box", _r(x2), _r(hz2), (0.05, _r(hz2))))
    return Terrain("rectangles", seed, length, tuple(sorted(obstacles, key=lambda o: o.x)))


def spheres(seed: int = 0, length: float = 8.0, count: int = 12) -> Terrain:
    """Random circles of varying size, some half buried."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(count):
        r = rng.uniform(0.1, 0.45)
        x = rng.uniform(START_CLEARANCE + r, length - 0.3)
        z = rng.uniform(-0.5 * r, 0.6 * r)
        obstacles.append(Obstacle("sphere", _r(x), _r(z), (_r(r),)))
    return Terrain("spheres", seed, length, tuple(sorted(obstacles, key=lambda o: o.x)))


def staircase(seed: int = 0, length: float = 8.0, steps: int = 5) -> Terrain:
    """A staircase up to a landing and down again; the seed varies rise and run slightly."""
    rng = np.random.default_rng(seed)
    rise = rng.uniform(0.07, 0.1)
    run = rng.uniform(0.35, 0.5)
    landing = 0.8
    x0 = START_CLEARANCE + 0.5
    obstacles = []
    # Each step is a box from the ground up to its tread, so there are no gaps beneath.
    for i in range(steps):
        hz = 0.5 * rise * (i + 1)
        xs = x0 + run * (i + 0.5)
        obstacles.append(Obstacle("box", _r(xs), _r(hz), (_r(0.5 * run), _r(hz))))
    top = x0 + run * steps + 0.5 * landing
    obstacles.append(Obstacle("box", _r(top), _r(0.5 * rise * steps), (_r(0.5 * landing), _r(0.5 * rise * steps))))
    down0 = x0 + run * steps + landing
    for i in range(steps):
        hz = 0.5 * rise * (steps - i)
        xs = down0 + run * (i + 0.5)
        obstacles.append(Obstacle("box", _r(xs), _r(hz), (_r(0.5 * run), _r(hz))))
    end = down0 + run * steps
    return Terrain("staircase", seed, max(length, _r(end + 1.0)), tuple(obstacles))


def alternator(seed: int = 0, length: float = 8.0, pairs: int = 2) -> Terrain:
    """High obstacles to climb, alternating with tunnels (a low ceiling) to squeeze through."""
    rng = np.random.default_rng(seed)
    obstacles = []
    x = START_CLEARANCE + 0.4
    span = (length - 0.5 - x) / pairs
    for _ in range(pairs):
        # The wall: about as tall as the chassis is long (0.5 m), so the robot must tumble over it.
        hx, hz = rng.uniform(0.15, 0.25), rng.uniform(0.2, 0.25)
        obstacles.append(Obstacle("box", _r(x + hx), _r(hz), (_r(hx), _r(hz))))
        # The tunnel: a ceiling slab whose underside is lower than the robot standing on its legs
        # (0.73 m) but above the chassis lying on folded legs.
        # It sits midway between this wall and the next, so there is room to rear up and climb on
        # either side of it.
        gap = rng.uniform(0.45, 0.55)
        cx, chz = 0.5, 0.1
        tx = x + 2 * hx + 0.5 * (span - 2 * hx)
        obstacles.append(Obstacle("box", _r(tx), _r(gap + chz), (_r(cx), _r(chz))))
        x += span
    return Terrain("alternator", seed, length, tuple(obstacles))


GENERATORS: dict[str, Callable[..., Terrain]] = {
    "flat": flat,
    "rectangles": rectangles,
    "spheres": spheres,
    "staircase": staircase,
    "alternator": alternator,
}


def check_length(kind: str, length: float, what: str = "") -> float:
    """Raises TerrainError (its line begun with `what`, e.g. the flag that set the length) unless a
    `kind` course can be generated `length` m long."""
    lo = MIN_GENERATED[kind]
    if not lo <= length <= MAX_LENGTH:  # NaN fails too
        article = "an" if kind[0] in "aeiou" else "a"
        raise TerrainError(f"{what}{article} {kind} course must be {lo:g} to {MAX_LENGTH:g} m long, got {length:g} m"
                           + (" (its obstacles lie between 1 m and 0.3 m before the finish)"
                              if lo > MIN_LENGTH and length < lo else ""))
    return length


def generate(kind: str, seed: int = 0, **params) -> Terrain:
    if kind not in GENERATORS:
        raise TerrainError(f"unknown terrain kind {kind!r} (choose from {', '.join(KINDS)})")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise TerrainError(f"a terrain's seed must be an integer in [0, 2**63), got {seed!r:.40}")
    if "length" in params:
        check_length(kind, params["length"])
    return dataclasses.replace(GENERATORS[kind](seed, **params), name=f"{kind}-{seed}")


# ----------------------------------------------------------------------------------------------
# Files.


def _number(value, what: str, lo: float, hi: float) -> float:
    # An int is finite however long (math.isfinite would overflow on a huge one); compared first.
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            isinstance(value, float) and not math.isfinite(value):
        raise TerrainError(f"{what} must be a finite number, got {value!r:.60}")
    if not lo <= value <= hi:
        raise TerrainError(f"{what} = {value!r:.40} is out of range [{lo}, {hi}]")
    return float(value)


def from_dict(d) -> Terrain:
    """Validates a parsed terrain file; raises TerrainError naming the first problem."""
    if not isinstance(d, dict):
        raise TerrainError("a terrain file must hold a JSON object")
    if d.get("format", FORMAT) != FORMAT:
        raise TerrainError(f"unknown terrain format {d.get('format')!r:.60} (expected {FORMAT!r})")
    missing = [k for k in ("kind", "seed", "length", "obstacles") if k not in d]
    if missing:
        raise TerrainError(f"terrain is missing {', '.join(missing)}")
    if not isinstance(d["kind"], str) or d["kind"] not in FILE_KINDS:
        raise TerrainError(f"unknown terrain kind {d['kind']!r:.60} (choose from {', '.join(FILE_KINDS)})")
    if isinstance(d["seed"], bool) or not isinstance(d["seed"], int):
        raise TerrainError(f"seed must be an integer, got {d['seed']!r:.60}")
    length = _number(d["length"], "length", MIN_LENGTH, MAX_LENGTH)
    obs = d["obstacles"]
    if not isinstance(obs, list):
        raise TerrainError("obstacles must be a list")
    if len(obs) > MAX_OBSTACLES:
        # resources.py's memory check and the obstacle window are sized for courses up to this
        raise TerrainError(f"too many obstacles ({len(obs):,}): a course holds at most {MAX_OBSTACLES:,} "
                           "(the bound the memory check assumes)")
    custom = d["kind"] == CUSTOM
    shapes = SHAPES if custom else {k: v for k, v in SHAPES.items() if k != "capsule"}
    obstacles = []
    for i, o in enumerate(obs):
        if not isinstance(o, dict) or not isinstance(o.get("shape"), str) or o["shape"] not in shapes:
            raise TerrainError(f"obstacle {i}: shape must be one of {', '.join(shapes)}"
                               + ("" if custom else " (capsules: in a course of kind custom)"))
        size = o.get("size")
        if not isinstance(size, list) or len(size) != SHAPES[o["shape"]]:
            raise TerrainError(f"obstacle {i}: a {o['shape']} needs {SHAPES[o['shape']]} size values")
        for s in size:
            if isinstance(s, (int, float)) and not isinstance(s, bool) and s < 0:
                raise TerrainError(f"obstacle {i}: size {s!r:.40} is negative (out of range [1e-3, {MAX_SIZE}])")
        size = tuple(_number(s, f"obstacle {i} size", 1e-3, MAX_SIZE) for s in size)
        x = _number(o.get("x"), f"obstacle {i} x", -MAX_SIZE, length + MAX_SIZE)
        z = _number(o.get("z"), f"obstacle {i} z", -MAX_SIZE, MAX_SIZE)
        obstacles.append(Obstacle(o["shape"], x, z, size))
    name = d.get("name", "")
    if not isinstance(name, str):
        raise TerrainError("name must be a string")
    if custom:
        check_custom(obstacles, length)
    return Terrain(d["kind"], d["seed"], length, tuple(obstacles), name)


def check_custom(obstacles, length: float) -> None:
    """A hand-written course's rules beyond every file's: the start area clear (the generators keep
    it so by construction) and every obstacle on the course, before the finish line's x. Raises
    TerrainError naming the first obstacle that breaks one."""
    for i, o in enumerate(obstacles):
        lo, hi = o.x_extent
        top = o.z + (o.size[1] if o.shape == "box" else o.size[0])
        if top > 0 and hi > -START_CLEARANCE and lo < START_CLEARANCE:
            raise TerrainError(f"obstacle {i} ({o.shape} from x = {lo:g} to {hi:g} m) overlaps the start "
                               f"area: keep it {START_CLEARANCE:g} m or more from the start at x = 0")
        if hi > length:
            raise TerrainError(f"obstacle {i} ({o.shape} reaching x = {hi:g} m) lies beyond the course "
                               f"length {length:g} m")


def dumps(terrain: Terrain) -> str:
    return json.dumps(terrain.to_dict(), indent=1) + "\n"


def save(terrain: Terrain, path) -> pathlib.Path:
    """Writes atomically, so an interrupted save never leaves a truncated terrain behind."""
    path = pathlib.Path(path)
    write_text(path, dumps(terrain))
    return path


def load(path) -> Terrain:
    path = pathlib.Path(path)
    d = read_json(path, "terrain", TerrainError)
    try:
        return from_dict(d)
    except TerrainError as e:
        raise TerrainError(f"terrain file {str(path)!r}: {e}") from None


def loads(data: bytes | str, source: str) -> Terrain:
    """A terrain from its file's contents (what load reads from disk), e.g. sent to another machine;
    `source` names the file in the error."""
    from mjx_imagine.io import parse_json

    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        d = parse_json(text)
    except ValueError as e:  # UnicodeDecodeError among them
        raise TerrainError(f"terrain file {source!r} is not valid JSON: {e}") from None
    try:
        return from_dict(d)
    except TerrainError as e:
        raise TerrainError(f"terrain file {source!r}: {e}") from None


def available() -> list[str]:
    """Names of the shipped terrains under terrains/."""
    return sorted(p.stem for p in TERRAIN_DIR.glob("*.json"))


def _looks_like_path(name_or_path: str) -> bool:
    return os.sep in name_or_path or name_or_path.endswith(".json")


def is_shipped(name_or_path: str) -> bool:
    """Whether `name_or_path` (as resolve takes it) names one of the shipped terrains: by its name,
    or by a path to its file under terrains/."""
    if not _looks_like_path(name_or_path):
        return (TERRAIN_DIR / f"{name_or_path}.json").exists()
    path = pathlib.Path(name_or_path)
    try:
        return path.resolve().parent == TERRAIN_DIR and path.stem in available()
    except (OSError, RuntimeError):  # a path that cannot be resolved is no shipped file
        return False


def resolve(name_or_path: str) -> Terrain:
    """A shipped terrain by name (e.g. "spheres"), or a terrain file by path."""
    candidate = TERRAIN_DIR / f"{name_or_path}.json"
    looks_like_path = _looks_like_path(name_or_path)
    if not looks_like_path and candidate.exists():
        return load(candidate)
    if looks_like_path or os.path.exists(name_or_path):
        return load(name_or_path)
    raise TerrainError(
        f"unknown terrain {name_or_path!r}: not a shipped terrain ({', '.join(available())}) nor a file"
    )


if __name__ == "__main__":
    from mjx_imagine.cli.terrain import main

    sys.exit(main())
