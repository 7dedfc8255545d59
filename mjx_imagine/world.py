"""The two worlds: robot + terrain + physics knobs -> MjSpec -> the real MjModel and the imagination.

One place builds both, so the imagination is a replica of the real world that differs only where the
knobs ask it to (gravity, viscosity, traction, timestep, solver effort).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import pathlib
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_imagine import constants
from mjx_imagine.terrain import Terrain

MODEL_PATH = pathlib.Path(__file__).resolve().parent.parent / "models" / "tumblebot.xml"
SETTLE_SECONDS = 1.0  # the robot drops onto its legs and comes to rest before the first move
MOTORS = ("front_hip", "front_knee", "rear_hip", "rear_knee")
LIMBS = ("front_L1", "front_L2", "rear_L1", "rear_L2")
FINISH_RGBA = (1.0, 0.85, 0.0, 1.0)
OBSTACLE_RGBA = (0.45, 0.42, 0.38, 1.0)
OBSTACLE_HALF_DEPTH = 0.4  # obstacles span the plane (y) so the robot cannot pass beside them
CHASSIS_COLLIDERS = ("box", "capsule")
# The geom type pairs whose contacts the mjx backend can take from planar.py instead of MJX's functions.
PLANAR_PAIRS = ("box-box", "capsule-box", "plane-box")
PAIR_TYPES = ("sphere", "capsule", "box")  # in MJX's geom type order, which names a pair's group
PLANAR_PREFIX = "planar:"  # the numeric that selects a planar function: "planar:box-box" (pairs.py)
PAIR_CAP_PREFIX = "max_geom_pairs:"  # the numeric of a pair cap: "max_geom_pairs:box-box"
MJX_SOLVER = "mjx_solver"  # the numeric of Physics.mjx_solver: (iterations, ls_iterations)
UNROLLED_PREFIX = "unrolled:"  # the numeric that has linalg.py write a kind out: "unrolled:cholesky"
UNROLLED_KINDS = ("cholesky", "dot")  # linalg.KINDS (linalg.py imports jax: world.py does not)


def import_mjx():
    """mujoco.mjx without the "Failed to import warp" lines it prints when warp-lang is absent."""
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def is_warp(x) -> bool:
    """Whether an mjx.Model or mjx.Data is on MJX's Warp implementation (MuJoCo Warp)."""
    return getattr(getattr(x, "impl", None), "value", None) == "warp"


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

    @property
    def on_mjx(self) -> Physics:
        """These knobs as the mjx backend runs them: its solver effort in iterations/ls_iterations."""
        if not self.mjx_solver:
            return self
        it, ls = self.mjx_solver
        return dataclasses.replace(self, iterations=it, ls_iterations=ls, mjx_solver=())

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
# Its caps (benchmarks/RESULTS.md, sixth session): 4 box-box pairs (chassis-obstacle) and 8 capsule-box
# pairs (limb-obstacle), every other group 16, and the 8 deepest contacts. The same ranking accuracy
# as without them (Spearman 0.986 against 0.987 on rectangles), at twice the throughput on an H100.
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
# products written out too gain nothing more (benchmarks/RESULTS.md, fourteenth session).
IMAGINED = Physics(iterations=4, ls_iterations=4, max_geom_pairs=16, max_contact_points=8,
                   pair_caps=(("box-box", 4), ("capsule-box", 8)), planar=PLANAR_PAIRS, mjx_solver=(3, 1),
                   unrolled=("cholesky",))


def build_spec(terrain: Terrain, physics: Physics) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    spec.option.gravity = [0.0, 0.0, -physics.gravity]
    spec.option.viscosity = physics.viscosity
    spec.option.timestep = physics.timestep
    spec.option.iterations = physics.iterations
    spec.option.ls_iterations = physics.ls_iterations
    for name in ("max_geom_pairs", "max_contact_points"):
        if getattr(physics, name) >= 1:
            spec.add_numeric(name=name, data=[getattr(physics, name)])
    for pair, cap in physics.pair_caps:
        spec.add_numeric(name=PAIR_CAP_PREFIX + pair, data=[cap])
    for pair in physics.planar:
        spec.add_numeric(name=PLANAR_PREFIX + pair, data=[1])
    if physics.mjx_solver:
        spec.add_numeric(name=MJX_SOLVER, data=list(physics.mjx_solver))
    for kind in physics.unrolled:
        spec.add_numeric(name=UNROLLED_PREFIX + kind, data=[1])

    if physics.chassis == "capsule":
        box = spec.geom("chassis")
        hx, hz = box.size[0], box.size[2]
        # The box keeps the mass and inertia and is drawn; the capsule, massless and unseen, collides.
        spec.body("chassis").add_geom(
            name="chassis_collider", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[hz, 0, 0],
            fromto=[-(hx - hz), 0, 0, hx - hz, 0, 0], mass=0, contype=box.contype,
            conaffinity=box.conaffinity, condim=box.condim, solref=box.solref, group=3, rgba=[0, 0, 0, 0])
        box.contype = box.conaffinity = 0
    world = spec.worldbody
    extent = terrain.length + 10.0

    def static(name, **kw):
        return world.add_geom(name=name, contype=0, conaffinity=1, condim=3, **kw)

    static("floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[extent, 1.0, 0.1],
           pos=[0.5 * terrain.length, 0, 0], rgba=[0.8, 0.8, 0.78, 1])
    for i, o in enumerate(terrain.obstacles):
        if o.shape == "box":
            static(f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[o.size[0], OBSTACLE_HALF_DEPTH, o.size[1]],
                   pos=[o.x, 0, o.z], rgba=list(OBSTACLE_RGBA))
        else:
            static(f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[o.size[0], 0, 0],
                   pos=[o.x, 0, o.z], rgba=list(OBSTACLE_RGBA))
    # The finish line: yellow, seen but never touched.
    world.add_geom(name="finish", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.5, 1.5],
                   pos=[terrain.length, 0, 1.5], contype=0, conaffinity=0, rgba=list(FINISH_RGBA))
    return spec


def compile_world(terrain: Terrain, physics: Physics, guard_sensors: bool = False) -> mujoco.MjModel:
    spec = build_spec(terrain, physics)
    if guard_sensors:
        from mjx_imagine import guards  # guards imports jax: only where a real world runs

        guards.add_sensors(spec)
    model = spec.compile()
    # Traction: MuJoCo takes the larger of two geoms' friction, so every surface gets the knob's value.
    model.geom_friction[:, 0] = physics.friction
    return model


def real_world(terrain: Terrain, physics: Physics = REAL, guard_sensors: bool = False) -> mujoco.MjModel:
    """The real world: float64 C MuJoCo on the CPU. guard_sensors: add the sensors with which
    planner.execute runs a move as one mujoco.rollout (guards.add_sensors)."""
    return compile_world(terrain, physics, guard_sensors)


def imagination_model(terrain: Terrain, physics: Physics = IMAGINED) -> mujoco.MjModel:
    """The imagination's MjModel (for the cpu backend, and the source of its mjx.Model)."""
    return compile_world(terrain, physics)


def put_model(model: mujoco.MjModel):
    """The imagination on the accelerator: mjx.Model (float32 unless jax_enable_x64), with MJX's own
    solver effort if the model names one (Physics.mjx_solver)."""
    mx = import_mjx().put_model(model, impl="jax")
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, MJX_SOLVER)
    if i >= 0:
        it, ls = (int(v) for v in model.numeric_data[model.numeric_adr[i]:][:2])
        mx = mx.replace(opt=mx.opt.replace(iterations=it, ls_iterations=ls))
    return mx


class State(NamedTuple):
    """A world's full physics state, enough to start an identical copy (time, qpos, qvel, act and the
    solver's warm start)."""

    time: float
    qpos: np.ndarray  # (nq,)
    qvel: np.ndarray  # (nv,)
    act: np.ndarray  # (na,)
    qacc_warmstart: np.ndarray  # (nv,)

    @property
    def chassis(self) -> np.ndarray:
        """(x, z, pitch) of the chassis."""
        return np.asarray(self.qpos[:3])


def capture(data: mujoco.MjData) -> State:
    return State(float(data.time), data.qpos.copy(), data.qvel.copy(), data.act.copy(),
                 data.qacc_warmstart.copy())


def restore(model: mujoco.MjModel, data: mujoco.MjData, state: State) -> None:
    mujoco.mj_resetData(model, data)
    data.time = state.time
    data.qpos[:] = state.qpos
    data.qvel[:] = state.qvel
    data.act[:] = state.act
    data.qacc_warmstart[:] = state.qacc_warmstart
    mujoco.mj_forward(model, data)


def drop_lift(terrain: Terrain, x: float, half_span: float = 0.3, clearance: float = 0.12) -> float:
    """How far (m) to lift the robot above its standing height at chassis x so that its hanging feet
    clear the obstacles beneath: the legs hang 0.6 m below the chassis, the feet (with their radius)
    `clearance` above the floor."""
    top = 0.0
    for o in terrain.obstacles:
        lo, hi = o.x_extent
        if hi >= x - half_span and lo <= x + half_span:
            top = max(top, o.z + o.size[-1] if o.shape == "box" else o.z + o.size[0])
    return max(0.0, top + 0.05 - clearance)


def start(model: mujoco.MjModel, x: float = 0.0, lift: float = 0.0) -> mujoco.MjData:
    """The robot settled on its legs with its motors holding still: at the start line, or set down
    at chassis x from `lift` m above its standing height (see drop_lift)."""
    data = mujoco.MjData(model)
    data.qpos[0] = x
    data.qpos[1] = lift
    data.ctrl[:] = 0.0
    for _ in range(round(SETTLE_SECONDS / model.opt.timestep)):
        mujoco.mj_step(model, data)
    data.time = 0.0
    return data


# The knobs C MuJoCo ignores.
MJX_ONLY = ("max_geom_pairs", "max_contact_points", "pair_caps", "planar", "mjx_solver", "unrolled")


def describe(physics: Physics) -> dict:
    d = dataclasses.asdict(physics) | {"integrator": "euler", "cone": "pyramidal"}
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
