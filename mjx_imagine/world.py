"""The two worlds: robot + terrain + physics knobs -> MjSpec -> the real MjModel and the imagination.

The robot is a file that passed the robot contract (robot.py; the tumblebot by default).

One place builds both, so the imagination is a replica of the real world that differs only where the
knobs ask it to (gravity, viscosity, traction, timestep, solver effort).
"""

from __future__ import annotations

import pathlib
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_imagine import robot as robots
from mjx_imagine.config import IMAGINED, REAL, Physics
from mjx_imagine.terrain import Terrain

MODEL_PATH = pathlib.Path(__file__).resolve().parent.parent / "models" / "tumblebot.xml"
# A capsule obstacle lies along x: MuJoCo's capsule axis (local z) turned a quarter about y.
CAPSULE_QUAT = (np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0)
SETTLE_SECONDS = 1.0  # the robot drops onto its legs and comes to rest before the first move
MOTORS = ("front_hip", "front_knee", "rear_hip", "rear_knee")
LIMBS = ("front_L1", "front_L2", "rear_L1", "rear_L2")
FINISH_RGBA = (1.0, 0.85, 0.0, 1.0)
OBSTACLE_RGBA = (0.45, 0.42, 0.38, 1.0)
OBSTACLE_HALF_DEPTH = 0.4  # obstacles span the plane (y) so the robot cannot pass beside them


# The guards' sensors (physics/guards.py reads them): what a real move's mujoco.rollout does not return.
CONTACT_SENSOR = "guard_contact"
FORCE_SENSOR = "guard_force"  # + actuator index
_FOUND, _DIST, _MINDIST = 1, 8, 1  # the contact sensor's data bits and its reduction (mjtConDataField)


def add_sensors(spec: mujoco.MjSpec) -> None:
    """Sensors for what check() reads and mujoco.rollout does not return: the deepest contact (a
    contact sensor matching every contact, its count and the smallest distance) and each motor's
    force. Sensors read the physics without changing it."""
    contact = spec.add_sensor()
    contact.name, contact.type = CONTACT_SENSOR, mujoco.mjtSensor.mjSENS_CONTACT
    contact.intprm = [_FOUND | _DIST, _MINDIST, 1]
    for i, actuator in enumerate(spec.actuators):
        force = spec.add_sensor()
        force.name, force.type = f"{FORCE_SENSOR}{i}", mujoco.mjtSensor.mjSENS_ACTUATORFRC
        force.objtype, force.objname = mujoco.mjtObj.mjOBJ_ACTUATOR, actuator.name


def has_sensors(model: mujoco.MjModel) -> bool:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, CONTACT_SENSOR) >= 0


def build_spec(terrain: Terrain, physics: Physics, robot=None) -> mujoco.MjSpec:
    """robot: a robot.Robot, a shipped robot's name or a robot file (default the tumblebot)."""
    spec = mujoco.MjSpec.from_file(robots.resolve(robot).path)
    # The planar subset integrates with Euler (robot.py); the tumblebot's file already says so.
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.gravity = [0.0, 0.0, -physics.gravity]
    spec.option.viscosity = physics.viscosity
    spec.option.timestep = physics.timestep
    spec.option.iterations = physics.iterations
    spec.option.ls_iterations = physics.ls_iterations
    spec.option.cone = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
                        "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}[physics.cone]
    for name in ("max_geom_pairs", "max_contact_points"):
        if getattr(physics, name) >= 1:
            spec.add_numeric(name=name, data=[getattr(physics, name)])
    # Pair caps, planar pairs, written-out algebra and MJX's solver effort are the step's options
    # (Physics.step_options, Physics.mjx_solver), given to the mjx backend, not stored in the model.

    if physics.chassis == "capsule":
        box = spec.geom("chassis")
        if box is None:
            raise ValueError("a capsule chassis collider needs a box geom named chassis (the tumblebot's)")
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
        elif o.shape == "capsule":  # size: radius, half-length along x
            static(f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[o.size[0], o.size[1], 0],
                   pos=[o.x, 0, o.z], quat=list(CAPSULE_QUAT), rgba=list(OBSTACLE_RGBA))
        else:
            static(f"obstacle{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[o.size[0], 0, 0],
                   pos=[o.x, 0, o.z], rgba=list(OBSTACLE_RGBA))
    # The finish line: yellow, seen but never touched.
    world.add_geom(name="finish", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.5, 1.5],
                   pos=[terrain.length, 0, 1.5], contype=0, conaffinity=0, rgba=list(FINISH_RGBA))
    return spec


def compile_world(terrain: Terrain, physics: Physics, guard_sensors: bool = False, robot=None) -> mujoco.MjModel:
    spec = build_spec(terrain, physics, robot)
    if guard_sensors:
        add_sensors(spec)
    model = spec.compile()
    # Traction: MuJoCo takes the larger of two geoms' friction, so every surface gets the knob's value.
    model.geom_friction[:, 0] = physics.friction
    return model


def real_world(terrain: Terrain, physics: Physics = REAL, guard_sensors: bool = False,
               robot=None) -> mujoco.MjModel:
    """The real world: float64 C MuJoCo on the CPU. guard_sensors: add the sensors with which
    planner.execute runs a move as one mujoco.rollout (guards.add_sensors)."""
    return compile_world(terrain, physics, guard_sensors, robot)


def imagination_model(terrain: Terrain, physics: Physics = IMAGINED, robot=None) -> mujoco.MjModel:
    """The imagination's MjModel (for the cpu backend, and the source of its mjx.Model)."""
    return compile_world(terrain, physics, robot=robot)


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
            top = max(top, o.z + o.size[-1] if o.shape == "box" else o.z + o.size[0])  # sphere, capsule: radius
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


