"""Robots: planar MJCF files the planner drives, and the contract each is checked against on load.

A robot is an MJCF file: a shipped one by name (models/NAME.xml, `tumblebot` the default) or any
path. Its root body, the chassis, moves on slide x, slide z and hinge pitch (about y), in that order;
every other joint is a hinge about y; its actuators act on those hinges and are what the searches set,
within their ctrlrange. docs/robots.md states the whole contract.

`structure_problem` is the one check of a model's joints, actuators and robot geoms: `load` applies
it to a robot, and the fused kernel's model check (physics/fused/model.py) to every model it runs.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import pathlib
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_imagine import constants
from mjx_imagine.errors import RobotError

ROBOT_DIR = pathlib.Path(__file__).resolve().parent.parent / "models"
DEFAULT = "tumblebot"
# The reach (below) is rounded up to this, so that a robot's obstacle window has a round width.
REACH_STEP = 0.05
_TOL = 1e-6
_SLIDE, _HINGE = int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE)
ROBOT_GEOMS = {int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere", int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
               int(mujoco.mjtGeom.mjGEOM_BOX): "box"}


def _name(model, obj, i) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"#{i}"


def _collides(m, g1: int, g2: int) -> bool:
    """MuJoCo's contype/conaffinity rule, and no contacts within a body or with its parent."""
    b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
    if b1 == b2:
        return False
    if not (m.geom_contype[g1] & m.geom_conaffinity[g2] or m.geom_contype[g2] & m.geom_conaffinity[g1]):
        return False
    filterparent = not (m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    weld1, weld2 = m.body_weldid[b1], m.body_weldid[b2]
    if filterparent and weld1 and weld2 and (m.body_weldid[m.body_parentid[weld1]] == weld2
                                           or m.body_weldid[m.body_parentid[weld2]] == weld1):
        return False
    return weld1 != weld2


def structure_problem(model: mujoco.MjModel) -> str | None:
    """The first thing about `model`'s joints, actuators and moving geoms outside the planar subset,
    in one line, or None. The subset: slide joints along an axis in the x-z plane and hinges about
    +-y, without range limits, springs or friction loss; at least one actuator, each on a joint,
    with a fixed gain, an affine bias and no dynamics; moving geoms that collide are spheres,
    capsules or boxes of contact dimension 3 that never touch each other."""
    m = model
    if m.nq != m.nv:
        return "a ball or free joint is outside the planar subset (nq != nv)"
    for j in range(m.njnt):
        jname = f"joint {_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)}"
        kind, axis = int(m.jnt_type[j]), m.jnt_axis[j]
        if kind not in (_SLIDE, _HINGE):
            return f"{jname} is a ball or free joint"
        if kind == _SLIDE and abs(axis[1]) > _TOL:
            return f"{jname} slides out of the x-z plane"
        if kind == _HINGE and (abs(axis[0]) > _TOL or abs(axis[2]) > _TOL):
            return f"{jname} turns out of the x-z plane (its axis is not y)"
        if m.jnt_limited[j]:
            return f"{jname} has a range limit (joint limits are outside the planar subset)"
        if m.jnt_stiffness[j] or m.dof_frictionloss[m.jnt_dofadr[j]]:
            return f"{jname} has a spring or friction loss"
        if m.jnt_qposadr[j] != m.jnt_dofadr[j]:
            return f"{jname}: qpos and qvel addresses differ"
    if m.nu == 0:
        return "the model has no actuators"
    for a in range(m.nu):
        aname = f"actuator {_name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)}"
        if m.actuator_trntype[a] != int(mujoco.mjtTrn.mjTRN_JOINT):
            return f"{aname} does not act on a joint"
        if m.actuator_dyntype[a] != int(mujoco.mjtDyn.mjDYN_NONE) or \
                m.actuator_gaintype[a] != int(mujoco.mjtGain.mjGAIN_FIXED) or \
                m.actuator_biastype[a] not in (int(mujoco.mjtBias.mjBIAS_NONE), int(mujoco.mjtBias.mjBIAS_AFFINE)):
            return f"{aname} has dynamics or a gain other than fixed and affine bias"
    robot = []
    for g in range(m.ngeom):
        if not m.geom_bodyid[g] or not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue  # the world's, or seen and never touched
        gname = f"geom {_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
        if int(m.geom_type[g]) not in ROBOT_GEOMS:
            return (f"{gname} is a {mujoco.mjtGeom(m.geom_type[g]).name[7:].lower()}: moving bodies "
                    f"collide as {', '.join(ROBOT_GEOMS.values())}")
        if m.geom_condim[g] != 3:
            return f"{gname} has condim {m.geom_condim[g]}: the planar subset takes condim 3 only"
        robot.append(g)
    if not robot:
        return "no geom of a moving body collides"
    for i, g1 in enumerate(robot):
        for g2 in robot[i + 1:]:
            if _collides(m, g1, g2):
                return (f"geoms {_name(m, mujoco.mjtObj.mjOBJ_GEOM, g1)} and "
                        f"{_name(m, mujoco.mjtObj.mjOBJ_GEOM, g2)} can touch: self-collision is "
                        "outside the planar subset")
    return None


def _root_problem(m: mujoco.MjModel) -> str | None:
    """What the planner reads of the root body (the chassis): one tree on the world, its first
    three joints slide x, slide z and hinge y (qpos[:3] is then the chassis's x, z and pitch), and
    no other body slides."""
    roots = [b for b in range(1, m.nbody) if m.body_parentid[b] == 0]
    if len(roots) != 1:
        return f"the robot must be one tree of bodies on the world, found {len(roots)} root bodies"
    root = roots[0]
    first = m.body_jntadr[root]
    want = ((_SLIDE, (1, 0, 0)), (_SLIDE, (0, 0, 1)), (_HINGE, (0, 1, 0)))
    name = _name(m, mujoco.mjtObj.mjOBJ_BODY, root)
    if first != 0 or m.body_jntnum[root] != 3 or any(
            m.jnt_type[first + k] != kind or not np.allclose(m.jnt_axis[first + k], axis, atol=_TOL)
            for k, (kind, axis) in enumerate(want)):
        return (f"no root slide joints: the root body {name} must move on slide x (axis 1 0 0), "
                f"slide z (0 0 1) and hinge pitch (0 1 0), those three joints in that order")
    for j in range(3, m.njnt):
        if m.jnt_type[j] == _SLIDE:
            return f"joint {_name(m, mujoco.mjtObj.mjOBJ_JOINT, j)} is a slide: only the root slides"
    return None


def _actuator_problem(m: mujoco.MjModel) -> str | None:
    """The searches set velocities: each actuator a velocity servo or motor on a hinge of a limb
    (the guards' saturation check, guards.servo_saturation, reads them so)."""
    for a in range(m.nu):
        aname = f"actuator {_name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, a)}"
        j = m.actuator_trnid[a, 0]
        if j < 3:
            return f"{aname} drives a root joint: actuators act on the limbs' hinges"
        if m.actuator_biasprm[a, 1]:
            return f"{aname} has a position term (a position servo): actuators are velocity servos or motors"
        low, high = m.actuator_ctrlrange[a]
        if m.actuator_ctrllimited[a] and not low < high:
            return f"{aname} has an empty ctrlrange"
    return None


def contract_problem(model: mujoco.MjModel) -> str | None:
    """The first thing about a robot's compiled model (its file alone, no course) outside the
    robot contract, or None."""
    m = model
    if m.nbody < 2:
        return "the file has no body"
    if any(m.geom_bodyid[g] == 0 for g in range(m.ngeom)):
        return "the file has geoms on the worldbody: the course supplies the world's geoms"
    for count, what in ((m.nsensor, "sensors (the guards add their own)"), (m.neq, "equality constraints"),
                        (m.ntendon, "tendons"), (m.na, "actuator activations"), (m.nmocap, "mocap bodies"),
                        (m.nflex, "flexes"), (m.npair, "explicit contact pairs"), (m.nexclude, "contact excludes")):
        if count:
            return f"the file has {what}, which the contract leaves out"
    for check in (structure_problem, _root_problem, _actuator_problem):
        problem = check(m)
        if problem is not None:
            return problem
    return None


class Bounds(NamedTuple):
    """The rates a search may set: `motors` of them, each in [low, high]. low and high are floats
    when every motor shares them (the same arithmetic as one constant), else tuples, one a motor."""

    motors: int = constants.N_MOTORS
    low: float | tuple = -constants.RATE_LIMIT
    high: float | tuple = constants.RATE_LIMIT

    @classmethod
    def of(cls, low, high) -> Bounds:
        """Bounds from per-motor lows and highs (sequences of equal length)."""
        low, high = tuple(float(v) for v in low), tuple(float(v) for v in high)
        if len(set(low)) == 1 and len(set(high)) == 1:
            return cls(len(low), low[0], high[0])
        return cls(len(low), low, high)

    def arrays(self):
        """(low, high) as jax values that broadcast against (p, motors)."""
        import jax.numpy as jnp

        return (jnp.asarray(self.low) if isinstance(self.low, tuple) else self.low,
                jnp.asarray(self.high) if isinstance(self.high, tuple) else self.high)

    @property
    def half_range(self):
        """Half of each motor's range (PSO's velocity clamp)."""
        low, high = self.arrays()
        return 0.5 * (high - low) if isinstance(self.low, tuple) or self.low != -self.high else self.high

    def clip(self, rates):
        import jax.numpy as jnp

        low, high = self.arrays()
        return jnp.clip(rates, low, high)

    def inside(self, rates):
        """(p,) bool: rows of rates (p, motors) within the bounds."""
        import jax.numpy as jnp

        low, high = self.arrays()
        if not isinstance(self.low, tuple) and self.low == -self.high:
            return jnp.all(jnp.abs(rates) <= high, axis=1)  # the paper's |rate| <= 6, as before
        return jnp.all((rates >= low) & (rates <= high), axis=1)


@dataclasses.dataclass(frozen=True)
class Robot:
    """A robot that passed the contract: its file and what the planner reads of it."""

    name: str  # a shipped robot's name, else the file's stem
    path: str  # the MJCF file
    chassis: str  # the root body's name
    motors: tuple[str, ...]  # the actuators, in ctrl order
    low: tuple[float, ...]  # each motor's lowest rate (its ctrlrange, else -RATE_LIMIT)
    high: tuple[float, ...]  # its highest
    reach: float  # m: how far from the chassis origin the robot's geoms can reach, rounded up
    # The mjx backend's contact caps for this robot (caps_for): (max_geom_pairs, max_contact_points,
    # pair_caps).
    caps: tuple = ()

    @property
    def motor_count(self) -> int:
        return len(self.motors)

    @property
    def bounds(self) -> Bounds:
        """The rates the searches may set (planning/search.py)."""
        return Bounds.of(self.low, self.high)

    @property
    def shipped(self) -> bool:
        return pathlib.Path(self.path).resolve() == (ROBOT_DIR / f"{self.name}.xml").resolve()

    def describe(self) -> str:
        """The robot as run.json and sweep.json name it: a shipped robot's name, else its path."""
        return self.name if self.shipped else self.path


# The tumblebot's caps (config.IMAGINED, results/tuning/cpu-pair-caps) per robot geom, so that
# another robot's come from its own geoms: 4 obstacle boxes each for a root geom (the chassis lying
# across a step), 2 for every other geom (a limb between two boxes), 4 nearest pairs per group and
# 2 contacts for each geom off the root, and never fewer than the tumblebot's 16 and 8.
ROOT_BOXES, LIMB_BOXES, PAIRS_PER_LIMB, CONTACTS_PER_LIMB = 4, 2, 4, 2
MIN_GEOM_PAIRS, MIN_CONTACTS = 16, 8


def caps_for(m: mujoco.MjModel, root: int) -> tuple:
    """(max_geom_pairs, max_contact_points, pair_caps) for the robot's colliding geoms (the
    tumblebot's: 16, 8, (("box-box", 4), ("capsule-box", 8)), config.IMAGINED's)."""
    per_type, limbs = {}, 0
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        if not b or not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue
        kind = ROBOT_GEOMS[int(m.geom_type[g])]
        per_type[kind] = per_type.get(kind, 0) + (ROOT_BOXES if b == root else LIMB_BOXES)
        limbs += int(b != root)
    pair_caps = tuple(sorted((f"{kind}-box" if kind != "box" else "box-box", n) for kind, n in per_type.items()))
    return (max(MIN_GEOM_PAIRS, PAIRS_PER_LIMB * limbs), max(MIN_CONTACTS, CONTACTS_PER_LIMB * limbs), pair_caps)


def fit_caps(physics, robot: Robot):
    """physics (config.Physics) with the mjx backend's contact caps made the robot's own, where they
    are the defaults (config.IMAGINED's, the tumblebot's); caps set by hand are kept. The tumblebot
    gets back physics unchanged."""
    from mjx_imagine.config import IMAGINED

    mine = (physics.max_geom_pairs, physics.max_contact_points, physics.pair_caps)
    if mine != (IMAGINED.max_geom_pairs, IMAGINED.max_contact_points, IMAGINED.pair_caps) or mine == robot.caps:
        return physics
    pairs, contacts, pair_caps = robot.caps
    return dataclasses.replace(physics, max_geom_pairs=pairs, max_contact_points=contacts, pair_caps=pair_caps)


def _reach(m: mujoco.MjModel, root: int) -> float:
    """The farthest any colliding geom of the robot can get from the root body's origin in the x-z
    plane, however the hinges turn: the bodies' offsets along each chain, plus the geom's offset
    and bounding radius."""
    chain = np.zeros(m.nbody)
    far = 0.0
    for b in range(root + 1, m.nbody):
        chain[b] = chain[m.body_parentid[b]] + math.hypot(m.body_pos[b, 0], m.body_pos[b, 2])
    for g in range(m.ngeom):
        b = m.geom_bodyid[g]
        if b and (m.geom_contype[g] or m.geom_conaffinity[g]):
            far = max(far, chain[b] + math.hypot(m.geom_pos[g, 0], m.geom_pos[g, 2]) + m.geom_rbound[g])
    return round(math.ceil(far / REACH_STEP - 1e-9) * REACH_STEP, 6)


def available() -> list[str]:
    """The shipped robots' names (models/*.xml)."""
    return sorted(p.stem for p in ROBOT_DIR.glob("*.xml"))


def _looks_like_path(name_or_path: str) -> bool:
    return os.sep in name_or_path or name_or_path.endswith(".xml")


def resolve(name_or_path: str | Robot | None = None) -> Robot:
    """A shipped robot by name (None: the tumblebot), a robot file by path, or `name_or_path`
    itself when it is a Robot; raises RobotError naming the first breach of the contract."""
    if isinstance(name_or_path, Robot):
        return name_or_path
    given = DEFAULT if name_or_path is None else name_or_path
    if not isinstance(given, str) or not given:
        raise RobotError(f"a robot is a shipped name ({', '.join(available())}) or an MJCF file, got {given!r:.60}")
    shipped = ROBOT_DIR / f"{given}.xml"
    if not _looks_like_path(given) and shipped.exists():
        return _load(str(shipped), given)
    if _looks_like_path(given) or os.path.exists(given):
        return _load(given, None)
    raise RobotError(f"unknown robot {given!r}: not a shipped robot ({', '.join(available())}) nor a file")


def load(path) -> Robot:
    """A robot file by path (RobotError on a breach)."""
    return _load(str(path), None)


@functools.lru_cache(maxsize=32)
def _load(path: str, name: str | None) -> Robot:
    what = f"robot {name}" if name else f"robot file {path!r}"
    if not os.path.isfile(path):
        raise RobotError(f"{what} cannot be read: no such file")
    try:
        model = mujoco.MjSpec.from_file(path).compile()
    except (ValueError, OSError) as e:  # unreadable, not MJCF, or MuJoCo's compiler refused it
        said = " ".join(str(e).split())[:200]
        raise RobotError(f"{what} cannot be read: {said}") from None
    problem = contract_problem(model)
    if problem is not None:
        raise RobotError(f"{what}: {problem}")
    root = int(next(b for b in range(1, model.nbody) if model.body_parentid[b] == 0))
    low, high = [], []
    for a in range(model.nu):
        lo, hi = model.actuator_ctrlrange[a] if model.actuator_ctrllimited[a] else \
            (-constants.RATE_LIMIT, constants.RATE_LIMIT)
        low.append(float(lo))
        high.append(float(hi))
    return Robot(name or pathlib.Path(path).stem, path, _name(model, mujoco.mjtObj.mjOBJ_BODY, root),
                 tuple(_name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, a) for a in range(model.nu)),
                 tuple(low), tuple(high), _reach(model, root), caps_for(model, root))
