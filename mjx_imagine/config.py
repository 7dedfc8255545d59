"""The settings of both worlds and of a planning run: plain frozen data, no JAX and no MuJoCo at import.

Physics holds one world's knobs (REAL for the real world, IMAGINED for the imagination); PlanConfig
one run of the planner."""

from __future__ import annotations

import dataclasses
import math
import numbers

from mjx_imagine import constants

BACKENDS = ("auto", "mjx", "warp", "cpu", "fused")
ALGOS = ("random", "de", "pso")  # planning.search.SEARCHES, in this order

CHASSIS_COLLIDERS = ("box", "capsule")
CONES = ("pyramidal", "elliptic")  # MuJoCo's friction cones (mjtCone)


# The geom type pairs whose contacts the mjx backend can take from planar.py instead of MJX's functions.
PLANAR_PAIRS = ("box-box", "capsule-box", "plane-box")


PAIR_TYPES = ("sphere", "capsule", "box")  # in MJX's geom type order, which names a pair's group


UNROLLED_KINDS = ("cholesky", "dot")  # linalg.KINDS (linalg.py imports jax: world.py does not)


@dataclasses.dataclass(frozen=True)
class StepOptions:
    """The mjx backend's step beyond MJX's own (physics/pairs.py): caps for single pairs of geom
    types, the pairs whose contacts come from planar.py, and the linear algebra written out. Each
    changes the compiled program's structure, so the kernel takes them as a static argument; the
    MjModel carries only MJX's own numerics (max_geom_pairs, max_contact_points)."""

    pair_caps: tuple[tuple[str, int], ...] = ()
    planar: tuple[str, ...] = ()
    unrolled: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class Physics:
    """The knobs of one world. The paper changes gravity, viscosity and traction "merely by adjusting
    parameters"; timestep and solver effort are how cheap an approximation the imagination is."""

    gravity: float = 9.0  # m/s^2, downwards
    viscosity: float = 0.0  # Pa s of the medium (MuJoCo's fluid model; 0 = none)
    friction: float = 2.0  # traction: sliding friction of every surface (see models/tumblebot.xml)
    timestep: float = 0.005  # s
    iterations: int = 100  # constraint solver iterations
    ls_iterations: int = 50  # line-search iterations
    # MJX's contact caps (C MuJoCo ignores both; -1 = no cap). MJX has no real broadphase: it runs
    # every allowed geom pair's collision function at every step and hands every potential contact
    # to the solver. max_geom_pairs keeps, per pair of geom types, the pairs whose bounding spheres
    # are nearest; max_contact_points keeps the deepest contacts of those.
    max_geom_pairs: int = -1
    max_contact_points: int = -1
    # The chassis's collider: "box" (the robot's own) or "capsule" (radius = the box's half height,
    # spanning its length; mass and inertia stay the box's). MJX's box-box pair is its costliest
    # collision function, and a capsule chassis joins the limbs' cheaper capsule-box group; but its
    # round ends roll over edges the box catches on, so it ranks worse (results/tuning/cpu-capsule).
    chassis: str = "box"
    # Caps for single pairs of geom types ("box-box": the chassis against box obstacles,
    # "capsule-box": the limbs against them), below max_geom_pairs: the mjx backend's own collision
    # stage (pairs.py) keeps the pairs nearest by an exact distance to the box. Needs
    # max_contact_points, which then sets the contacts the solver sees whatever these caps.
    pair_caps: tuple[tuple[str, int], ...] = ()
    # The pairs of PLANAR_PAIRS whose contacts the mjx backend takes from planar.py (C MuJoCo's
    # functions in the x-z plane: the chassis against box obstacles, the limbs against them, the
    # chassis against the floor) rather than from MJX's 3-D functions.
    planar: tuple[str, ...] = ()
    # MJX's solver effort (iterations, ls_iterations) where it differs from C MuJoCo's; () = the
    # same. Under vmap every robot pays for every line-search step the batch may take, and MJX's
    # line search starts from the exact Newton step, so MJX needs fewer of them than C MuJoCo
    # does to rank candidates alike (results/tuning/cpu-solver-iterations). The mjx backend only.
    mjx_solver: tuple[int, ...] = ()
    # The mjx backend's small linear algebra written out as elementwise arithmetic that XLA fuses
    # (linalg.py), rather than a library call or GEMM kernel each: the same numbers but for
    # rounding. Kinds among UNROLLED_KINDS: "cholesky" (factorizations and triangular solves), "dot".
    unrolled: tuple[str, ...] = ()
    # MuJoCo's friction cone: "pyramidal" (MuJoCo's default, the one both worlds use) or "elliptic"
    # (benchmarks/tuning.py compares them). Every backend.
    cone: str = "pyramidal"

    def __post_init__(self):
        checks = {
            "gravity": (self.gravity, 0.0, 100.0),
            "viscosity": (self.viscosity, 0.0, 1000.0),
            "friction": (self.friction, 1e-6, 100.0),
            "timestep": (self.timestep, 1e-5, 0.02),
        }
        for name, (v, lo, hi) in checks.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"{name} = {v!r} is out of range [{lo}, {hi}]")
        if round(constants.MOVE_SECONDS / self.timestep) % constants.FRAME_RATE:
            raise ValueError(
                f"timestep {self.timestep} must divide one {constants.FRAME_RATE} Hz frame evenly"
            )
        if self.iterations < 1 or self.ls_iterations < 1:
            raise ValueError("solver iterations must be >= 1")
        for name in ("max_geom_pairs", "max_contact_points"):
            v = getattr(self, name)
            if not isinstance(v, int) or not (v == -1 or v >= 1):
                raise ValueError(f"{name} = {v!r} must be -1 (no cap) or >= 1")
        caps = []
        for pair, cap in dict(self.pair_caps).items():
            names = pair.split("-")
            if len(names) != 2 or not all(n in PAIR_TYPES for n in names):
                raise ValueError(f"pair cap {pair!r} must name two of {', '.join(PAIR_TYPES)} joined by '-'")
            if not isinstance(cap, int) or cap < 1:
                raise ValueError(f"pair cap {pair} = {cap!r} must be >= 1")
            caps.append(("-".join(sorted(names, key=PAIR_TYPES.index)), cap))
        if caps and self.max_contact_points < 1:
            raise ValueError("pair caps need max_contact_points (the contacts the solver sees)")
        object.__setattr__(self, "pair_caps", tuple(sorted(caps)))
        if self.chassis not in CHASSIS_COLLIDERS:
            raise ValueError(f"chassis = {self.chassis!r} must be one of {', '.join(CHASSIS_COLLIDERS)}")
        if isinstance(self.planar, str):
            raise ValueError(f"planar = {self.planar!r} must be a tuple of pair names, e.g. ('box-box',)")
        unknown = set(self.planar) - set(PLANAR_PAIRS)
        if unknown:
            raise ValueError(f"planar pairs {', '.join(sorted(unknown))} must be among {', '.join(PLANAR_PAIRS)}")
        object.__setattr__(self, "planar", tuple(p for p in PLANAR_PAIRS if p in self.planar))
        solver = self.mjx_solver
        if not isinstance(solver, (tuple, list)) or solver and (
                len(solver) != 2 or not all(isinstance(v, int) and v >= 1 for v in solver)):
            raise ValueError(f"mjx_solver = {solver!r} must be () or (iterations, ls_iterations) >= 1")
        object.__setattr__(self, "mjx_solver", tuple(solver))
        if isinstance(self.unrolled, str) or set(self.unrolled) - set(UNROLLED_KINDS):
            raise ValueError(f"unrolled = {self.unrolled!r} must be a tuple among {', '.join(UNROLLED_KINDS)}")
        object.__setattr__(self, "unrolled", tuple(k for k in UNROLLED_KINDS if k in self.unrolled))
        if self.cone not in CONES:
            raise ValueError(f"cone = {self.cone!r} must be one of {', '.join(CONES)}")

    @property
    def on_mjx(self) -> Physics:
        """These knobs as the mjx backend runs them: its solver effort in iterations/ls_iterations."""
        if not self.mjx_solver:
            return self
        it, ls = self.mjx_solver
        return dataclasses.replace(self, iterations=it, ls_iterations=ls, mjx_solver=())

    @property
    def step_options(self) -> StepOptions:
        """What the mjx backend's step does beyond MJX's own, for the rollout kernel."""
        return StepOptions(self.pair_caps, self.planar, self.unrolled)

    @property
    def steps_per_frame(self) -> int:
        return round(constants.MOVE_SECONDS / self.timestep) // constants.FRAME_RATE


def parse_pair_caps(text: str) -> tuple[tuple[str, int], ...]:
    """"box-box=4+capsule-box=8" -> Physics.pair_caps (ValueError on a malformed entry)."""
    caps = {}
    for item in filter(None, text.split("+")):
        pair, sep, cap = item.partition("=")
        if not sep or not cap.strip().lstrip("-").isdigit():
            raise ValueError(f"a pair cap is TYPE-TYPE=N, e.g. box-box=4, got {item!r}")
        caps[pair.strip()] = int(cap)
    return tuple(caps.items())


# The real world stands for reality: full solver effort. The imagination is a cheaper approximation.
REAL = Physics(timestep=0.0025)


# Its caps (results/tuning/cpu-pair-caps, 2026-12-15): 4 box-box pairs (chassis-obstacle) and 8
# capsule-box pairs (limb-obstacle), every other group 16, and the 8 deepest contacts. The same
# ranking accuracy as without them (Spearman 0.986 against 0.987 on rectangles), at twice the
# throughput on an H100 (1.94x at p = 16,384, 2026-12-15, benchmarks/RESULTS.md).
# Its contacts of boxes (box-box, capsule-box, plane-box) are planar.py's, C MuJoCo's own: MJX's
# box-box counts a digging corner twice, its capsule-box misses a second contact on some poses, and
# its plane-box rests a tilted chassis on one corner. Ranked against the cpu backend from starts
# among the obstacles: Spearman 0.9998-1.0000 against 0.986-0.9998 with MJX's functions, and the
# mean dx error 0.3 mm or less, against 3.5-11.5 mm (results/tuning/cpu-planar-contacts).
# C MuJoCo takes 4 Newton iterations and 4 line-search steps (with 1 or 2 steps it ranks 0.04 worse);
# MJX takes 3 and 1, which rank as its 4/4 on all four courses (Spearman within 0.0004, the same
# regret) at 8% (rectangles) to 29% (flat) more throughput on a CPU (results/tuning/cpu-solver-iterations).
# MJX's Cholesky factors and solves are written out (linalg.py): fitness within rounding of jax's
# library calls, at 1.08-1.17x their throughput on a CPU and 1.27-1.45x on an H100; the dot
# products written out too gain nothing more (benchmarks/RESULTS.md; the H100, 2026-12-17).
IMAGINED = Physics(iterations=4, ls_iterations=4, max_geom_pairs=16, max_contact_points=8,
                   pair_caps=(("box-box", 4), ("capsule-box", 8)), planar=PLANAR_PAIRS, mjx_solver=(3, 1),
                   unrolled=("cholesky",))


# The knobs C MuJoCo ignores.
MJX_ONLY = ("max_geom_pairs", "max_contact_points", "pair_caps", "planar", "mjx_solver", "unrolled")


def describe(physics: Physics) -> dict:
    d = dataclasses.asdict(physics)
    d |= {"integrator": "euler", "cone": d.pop("cone")}  # in the order recorded before cone was a knob
    # As recorded before these knobs existed, so stored sweeps still resume.
    if d["chassis"] == "box":
        del d["chassis"]
    if d["planar"]:
        d["planar"] = list(d["planar"])  # the same after a trip through JSON
    else:
        del d["planar"]
    if d["pair_caps"]:
        d["pair_caps"] = dict(d["pair_caps"])  # the same after a trip through JSON
    else:
        del d["pair_caps"]
    if d["mjx_solver"]:
        d["mjx_solver"] = list(d["mjx_solver"])
    else:
        del d["mjx_solver"]
    if d["unrolled"]:
        d["unrolled"] = list(d["unrolled"])
    else:
        del d["unrolled"]
    return d


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    algo: str = "random"
    generations: int = 4
    population: int = 32
    seed: int = 0
    backend: str = "auto"
    max_seconds: float = 300.0  # the time cap in real seconds
    real_physics: Physics = REAL
    imagined_physics: Physics = IMAGINED
    reverse_and_repeat: bool = False  # the paper's early behaviour, off for its trials
    memory: int = 0  # K favourite motions seeded into every cycle's first generation (0 = off)
    memory_file: str | None = None  # favourite motions carried over from an earlier run
    warm_start: bool = False  # seed the previous cycle's winner (and DE/PSO: its population)
    calibrate: bool = False  # estimate the imagination's physics from every real move
    robot: str = "tumblebot"  # a shipped robot's name or a robot file (robot.py, docs/robots.md)
    task: str = "forward"  # what a move's fitness is: forward, reach:X or effort[:W] (task.py)

    def __post_init__(self):
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r} (choose from {', '.join(ALGOS)})")
        if self.generations < 1 or self.population < 1:
            raise ValueError("generations and population must be >= 1")
        if self.backend not in BACKENDS:  # warp without warp-lang is refused by the Imagination
            raise ValueError(f"unknown backend {self.backend!r} (choose from {', '.join(BACKENDS)})")
        from mjx_imagine import task as tasks  # plain data too: no JAX until a score is computed

        object.__setattr__(self, "task", tasks.parse(self.task).spec)  # TaskError, a ValueError
        if not isinstance(self.robot, str) or not self.robot:
            raise ValueError(f"robot must be a shipped robot's name or a robot file, got {self.robot!r:.60}")
        if not (self.max_seconds > 0 and math.isfinite(self.max_seconds)):
            raise ValueError("max_seconds must be a positive number")
        # the range every command takes (cli.seed): jax.random.key's signed 64 bits, numpy's >= 0
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or \
                not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an integer in [0, 2**63), got {self.seed!r:.40}")
