"""The paper's engine as a baseline: the tumblebot in PyMunk beside the cpu and mjx imaginations.

    python benchmarks/pymunk_baseline.py                       # ~3 minutes on a 2-core CPU
    python benchmarks/pymunk_baseline.py --populations 30,256,4096 --mjx-populations 4096,16384 \\
        --json out.json                                         # on a GPU machine

The PyMunk robot is built from models/tumblebot.xml (read through mujoco): the chassis box, the limbs'
lengths, radii and masses, the hip and knee positions, and the motors' torque limit (MJCF forcerange ->
SimpleMotor.max_force). As in the paper: pivot joints and SimpleMotors, friction 20 on every surface
(PyMunk multiplies the two, so 400 in effect), gravity 9, 50 frames per second, each frame stepped in
substeps of the imagination's 5 ms. Lengths are in metres, so PyMunk's pixel-scaled collision slop is
scaled by the project's one pixel scale (constants.PIXELS_PER_METRE); the solver keeps PyMunk's
default 10 iterations, and joint armature and damping (MJCF) have no PyMunk counterpart. The ground is
a static segment and each terrain box a static polygon.

Two ways to hold a population of p imagined robots in PyMunk:
- separate: each robot in its own Space, built afresh for every imagined second (as the paper's
  imagination did: a re-created robot is the only way PyMunk repeats a motion);
- shared: all p robots in one Space, a ShapeFilter keeping them from touching each other; the
  broadphase still meets every robot-robot pair, which is what this layout costs.
PyMunk is single-threaded, so "all cores" spreads the population over one worker process per core
(multiprocessing), the fair match for the cpu backend's mujoco.rollout threads.

In the same run the project's cpu backend (Imagination(..., backend="cpu"), nthread 1 and all cores)
and mjx backend (whatever JAX device exists; on a CPU it is slow: small populations, flat ground only
unless --mjx-terrains says otherwise) imagine the same terrains from the same start. Rows give imagined
robot-seconds per wall second (ISPS), physics steps per second (robot-steps: p x steps per second /
wall) and, for mjx, compile seconds (first call minus a steady call). Wall times are medians of
--repeats calls. Prints the versions and device first, JSON rows as it goes, one table last.

Start: on flat ground the robot's settled start (x = 0); on the rectangles course it is dropped among
the obstacles (--rect-x, default 2.45 m) and settled, in each engine, so its limbs meet the boxes.
"""

from __future__ import annotations

import argparse
import multiprocessing
import pathlib
import sys

import numpy as np
from _common import compile_seconds, cpus, csv, emit, header, isps, steps_per_s, timed, versions, write_json

import mjx_imagine as mi

FRICTION = 20.0  # the paper: every PyMunk surface "assigned a unitless friction of value 20"
GRAVITY = 9.0  # the paper: "an acceleration due to gravity of 9"
FRAMES = 50  # frames per one-second move
SUBSTEP = 0.005  # s: the imagination's timestep (IMAGINED)
SETTLE_SECONDS = 1.0  # as world.start
PYMUNK_SLOP_PX = 0.1  # PyMunk's default collision slop, meant for pixel units
GROUND_RADIUS = 0.01  # m: the ground segment's half thickness (its top lies at z = 0)
ROBOT, TERRAIN = 0b10, 0b01  # collision categories: robots touch the terrain, never each other
SLOW = 5.0  # s: a first call slower than this is timed once more, not --repeats times
ROOT = pathlib.Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "tumblebot.xml"


# ------------------------------------------------------------------------------------------------
# The robot, read from the MJCF


def robot_spec(path=MODEL) -> dict:
    """The tumblebot's planar geometry and masses from the MJCF, in the x-z plane (z up).

    Returns plain Python data (it travels to worker processes): the chassis (half sizes, mass,
    moment about y, start height), and per limb (in actuator order of the joint it hangs from) its
    parent, the joint's position in the parent's frame, the limb's axis end points in its own frame,
    radius, mass, moment about y, and the motor's torque limit."""
    import mujoco

    m = mujoco.MjModel.from_xml_path(str(path))

    def moment_y(b):  # the body's inertia about the world y axis through its centre of mass
        r = np.empty(9)
        mujoco.mju_quat2Mat(r, m.body_iquat[b])
        r = r.reshape(3, 3)
        return float((r @ np.diag(m.body_inertia[b]) @ r.T)[1, 1])

    chassis = m.body("chassis").id
    g = m.geom("chassis")
    assert np.allclose(m.body_ipos[chassis], 0) and np.allclose(g.pos, 0), "chassis box centred"
    spec = {
        "chassis": {"half": (float(g.size[0]), float(g.size[2])), "mass": float(m.body_mass[chassis]),
                    "moment": moment_y(chassis), "z": float(m.body_pos[chassis][2]),
                    "com": (float(m.body_ipos[chassis][0]), float(m.body_ipos[chassis][2]))},
        "limbs": [],
    }
    # One limb per actuated hinge: the body the joint moves. Body ids run parents before children.
    act = {int(m.jnt_bodyid[m.actuator_trnid[a, 0]]): a for a in range(m.nu)}
    for b in sorted(act):
        assert np.allclose(m.body_quat[b], [1, 0, 0, 0]), "limb frames are not rotated"
        geom = m.geom(m.body_geomadr[b])
        assert geom.type[0] == mujoco.mjtGeom.mjGEOM_CAPSULE, "limbs are capsules"
        radius, half_len = float(geom.size[0]), float(geom.size[1])
        # The capsule's axis in the body frame (MuJoCo capsules lie along the geom's local z).
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, geom.quat)
        axis = rot.reshape(3, 3)[:, 2] * half_len
        a, c = geom.pos - axis, geom.pos + axis
        a_id = act[b]
        spec["limbs"].append({
            "name": m.body(b).name,
            "parent": m.body(m.body_parentid[b]).name,
            "joint_pos": (float(m.body_pos[b][0]), float(m.body_pos[b][2])),
            "ends": ((float(a[0]), float(a[2])), (float(c[0]), float(c[2]))),
            "com": (float(m.body_ipos[b][0]), float(m.body_ipos[b][2])),
            "radius": radius, "mass": float(m.body_mass[b]), "moment": moment_y(b),
            "actuator": int(a_id), "max_torque": float(max(abs(m.actuator_forcerange[a_id]))),
            "rate_limit": float(max(abs(m.actuator_ctrlrange[a_id]))),
        })
    return spec


def terrain_spec(name: str) -> dict:
    t = mi.resolve_terrain(name)
    return {"name": name, "length": t.length, "terrain": t,
            "boxes": [(o.x, o.z, o.size[0], o.size[1]) for o in t.obstacles if o.shape == "box"],
            "spheres": [(o.x, o.z, o.size[0]) for o in t.obstacles if o.shape == "sphere"]}


def drop_height(tspec: dict, x: float) -> float:
    """How far to lift the robot above its standing height so its feet clear the obstacles beneath
    x (world.drop_lift, the same rule as for the MuJoCo robot)."""
    from mjx_imagine import world

    return world.drop_lift(tspec["terrain"], x)


# ------------------------------------------------------------------------------------------------
# PyMunk


def new_space(tspec: dict):
    import pymunk

    from mjx_imagine import constants

    space = pymunk.Space()
    space.gravity = (0.0, -GRAVITY)
    space.collision_slop = PYMUNK_SLOP_PX / constants.PIXELS_PER_METRE
    f = pymunk.ShapeFilter(categories=TERRAIN)
    shapes = [pymunk.Segment(space.static_body, (-10.0, -GROUND_RADIUS),
                             (tspec["length"] + 10.0, -GROUND_RADIUS), GROUND_RADIUS)]
    for bx, bz, hx, hz in tspec["boxes"]:
        shapes.append(pymunk.Poly(space.static_body, [(bx - hx, bz - hz), (bx + hx, bz - hz),
                                                      (bx + hx, bz + hz), (bx - hx, bz + hz)]))
    for sx, sz, r in tspec["spheres"]:
        shapes.append(pymunk.Circle(space.static_body, r, (sx, sz)))
    for s in shapes:
        s.friction = FRICTION
        s.filter = f
    space.add(*shapes)
    return space


def add_robot(space, spec: dict, origin=(0.0, 0.0), state=None, group: int = 1):
    """Adds one robot (bodies, shapes, pivots, motors) and returns (bodies, motors). With a state
    (from robot_state), every body takes that state's pose and velocity; otherwise the robot hangs
    straight with its chassis at origin + (0, standing height)."""
    import pymunk

    f = pymunk.ShapeFilter(group=group, categories=ROBOT, mask=TERRAIN)
    c = spec["chassis"]
    chassis = pymunk.Body(c["mass"], c["moment"])
    chassis.position = (origin[0], origin[1] + c["z"])
    box = pymunk.Poly.create_box(chassis, (2 * c["half"][0], 2 * c["half"][1]))
    bodies, shapes, joints, motors = {"chassis": chassis}, [box], [], []
    for limb in spec["limbs"]:
        parent = bodies[limb["parent"]]
        body = pymunk.Body(limb["mass"], limb["moment"])
        com = limb["com"]
        (ax, az), (bx, bz) = limb["ends"]
        # Every body sits at its centre of mass; shapes and joint anchors are given relative to it.
        pcom = _com(spec, limb["parent"])
        anchor = (limb["joint_pos"][0] - pcom[0], limb["joint_pos"][1] - pcom[1])  # in the parent
        pivot_world = parent.local_to_world(anchor)
        body.position = (pivot_world[0] + com[0], pivot_world[1] + com[1])
        seg = pymunk.Segment(body, (ax - com[0], az - com[1]), (bx - com[0], bz - com[1]), limb["radius"])
        pivot = pymunk.PivotJoint(parent, body, anchor, (-com[0], -com[1]))
        pivot.collide_bodies = False
        # SimpleMotor drives b.w - a.w to -rate; MuJoCo's hinge about +y turns the other way round
        # (PyMunk's angles are about -y), so SimpleMotor(parent, child, rate) turns the joint at +rate.
        motor = pymunk.SimpleMotor(parent, body, 0.0)
        motor.max_force = limb["max_torque"]
        motor.collide_bodies = False
        bodies[limb["name"]] = body
        shapes.append(seg)
        joints.append(pivot)
        motors.append((limb["actuator"], motor))
    for s in shapes:
        s.friction = FRICTION
        s.filter = f
    space.add(*bodies.values(), *shapes, *joints, *(m for _, m in motors))
    ordered = [m for _, m in sorted(motors, key=lambda am: am[0])]
    if state is not None:
        for name, (pos, angle, vel, w) in state.items():
            b = bodies[name]
            b.position, b.angle, b.velocity, b.angular_velocity = pos, angle, vel, w
    return bodies, ordered


def _com(spec, name):
    """A body's centre of mass in its MJCF frame (PyMunk bodies sit at their centre of mass)."""
    if name == "chassis":
        return spec["chassis"]["com"]
    return next(item for item in spec["limbs"] if item["name"] == name)["com"]


def robot_state(bodies) -> dict:
    return {n: (tuple(b.position), float(b.angle), tuple(b.velocity), float(b.angular_velocity))
            for n, b in bodies.items()}


def settle(spec: dict, tspec: dict, x: float) -> dict:
    """The robot dropped at chassis x (lifted clear of the boxes below) and settled for one second
    with its motors holding still, as world.start does."""
    space = new_space(tspec)
    bodies, _ = add_robot(space, spec, origin=(x, drop_height(tspec, x)))
    for _ in range(round(SETTLE_SECONDS / SUBSTEP)):
        space.step(SUBSTEP)
    return robot_state(bodies)


def set_rates(motors, rates, limit: float = 6.0):
    for motor, r in zip(motors, rates):
        motor.rate = float(np.clip(r, -limit, limit))


def run_second(space, substeps: int):
    for _ in range(FRAMES):
        for _ in range(substeps):
            space.step(SUBSTEP)


def imagine_separate(spec, tspec, state, rates, substeps: int) -> np.ndarray:
    """Each candidate in a Space of its own, built afresh: chassis dx after one second."""
    x0 = state["chassis"][0][0]
    out = np.empty(len(rates))
    for i, r in enumerate(rates):
        space = new_space(tspec)
        bodies, motors = add_robot(space, spec, state=state)
        set_rates(motors, r)
        run_second(space, substeps)
        out[i] = bodies["chassis"].position[0] - x0
    return out


def imagine_shared(spec, tspec, state, rates, substeps: int) -> np.ndarray:
    """All candidates in one Space (built afresh), filtered so robots never touch each other."""
    x0 = state["chassis"][0][0]
    space = new_space(tspec)
    robots = []
    for i, r in enumerate(rates):
        bodies, motors = add_robot(space, spec, state=state, group=i + 1)
        set_rates(motors, r)
        robots.append(bodies["chassis"])
    run_second(space, substeps)
    return np.array([b.position[0] - x0 for b in robots])


LAYOUTS = {"separate": imagine_separate, "shared": imagine_shared}

_WORKER = {}


def _init_worker(spec, tspec, state, substeps):
    _WORKER.update(spec=spec, tspec=tspec, state=state, substeps=substeps)


def _work(job):
    layout, rates = job
    w = _WORKER
    return LAYOUTS[layout](w["spec"], w["tspec"], w["state"], rates, w["substeps"])


class PymunkImagination:
    """p imagined PyMunk robots from one start, on 1 core (in process) or over a process pool."""

    def __init__(self, spec, tspec, state, substeps: int, layout: str, processes: int):
        self.spec, self.tspec, self.state, self.substeps = spec, tspec, state, substeps
        self.layout, self.processes = layout, processes
        self.pool = None
        if processes > 1:
            ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold JAX threads
            self.pool = ctx.Pool(processes, _init_worker, (spec, tspec, state, substeps))

    def imagine(self, rates) -> np.ndarray:
        if self.pool is None:
            return LAYOUTS[self.layout](self.spec, self.tspec, self.state, rates, self.substeps)
        chunks = np.array_split(rates, self.processes)
        return np.concatenate(self.pool.map(_work, [(self.layout, c) for c in chunks if len(c)]))

    def close(self):
        if self.pool is not None:
            self.pool.close()
            self.pool.join()


# ------------------------------------------------------------------------------------------------
# MuJoCo start states (the same drop as the PyMunk robot's)


def mujoco_start(model, tspec: dict, x: float):
    """world.start's settled robot, dropped at chassis x (and lifted clear of the boxes below)."""
    return mi.capture(mi.start(model, x, drop_height(tspec, x)))


# ------------------------------------------------------------------------------------------------


def row(engine, layout, tname, start_x, p, cores, device, wall, steps_per_second, compile_s=None,
        dx=None):
    r = {"engine": engine, "layout": layout, "terrain": tname, "start_x": start_x, "population": p,
         "cores": cores, "device": device, "wall_s": wall, "isps": isps(p, wall),
         "steps_per_s": steps_per_s(p, steps_per_second, wall), "compile_s": compile_s}
    if dx is not None:
        dx = np.asarray(dx, float)
        finite = dx[np.isfinite(dx)]
        r |= {"dx_median": float(np.median(finite)) if len(finite) else None,
              "dx_max": float(np.max(finite)) if len(finite) else None}
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--terrains", type=csv(str), default=["flat", "rectangles"])
    ap.add_argument("--rect-x", type=float, default=2.45,
                    help="chassis x where the robot is dropped on non-flat terrains (m)")
    ap.add_argument("--populations", type=csv(int), default=[30, 256],
                    help="p for pymunk and the cpu backend (30 is the paper's largest)")
    ap.add_argument("--shared-populations", type=csv(int), default=[30, 100],
                    help="p for the one-space pymunk layout (its broadphase meets p^2 robot pairs)")
    ap.add_argument("--mjx-populations", type=csv(int), default=None,
                    help="p for the mjx backend (default: 16 on a CPU, else --populations)")
    ap.add_argument("--mjx-terrains", type=csv(str), default=None,
                    help="terrains for mjx (default: flat only on a CPU, else --terrains)")
    ap.add_argument("--engines", type=csv(str), default=["pymunk", "cpu", "mjx"])
    ap.add_argument("--cores", type=csv(int), default=None, help="core counts (default: 1 and all)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the rows to this file")
    args = ap.parse_args(argv)
    for e in args.engines:
        if e not in ("pymunk", "cpu", "mjx"):
            ap.error(f"unknown engine {e!r} (choose from pymunk, cpu, mjx)")

    ncpu = cpus()
    cores = args.cores or sorted({1, ncpu})
    extra = {}
    try:
        import pymunk

        extra["pymunk"] = pymunk.version
    except ImportError:
        if "pymunk" in args.engines:
            print("pymunk is not installed (pip install 'mjx_imagine[baseline]'); skipping it", flush=True)
            args.engines = [e for e in args.engines if e != "pymunk"]
    # JAX only after the pymunk pools exist would be tidier, but the device belongs in the header.
    import jax

    extra["jax_devices"] = len(jax.devices())
    header(**extra)
    on_cpu = jax.default_backend() == "cpu"
    mjx_pops = args.mjx_populations or ([16] if on_cpu else args.populations)
    mjx_terrains = args.mjx_terrains or (["flat"] if on_cpu else args.terrains)
    if "mjx" in args.engines and on_cpu and not args.mjx_terrains:
        print("note: JAX sees only a CPU, where MJX is slow: mjx rows are flat ground at small p "
              "(pass --mjx-terrains / --mjx-populations for more)", flush=True)

    spec = robot_spec()
    rng = np.random.default_rng(0)
    rows = []
    for tname in args.terrains:
        tspec = terrain_spec(tname)
        start_x = 0.0 if not (tspec["boxes"] or tspec["spheres"]) else args.rect_x
        pmax = max(args.populations + args.shared_populations + (mjx_pops if tname in mjx_terrains else []))
        rates_all = rng.uniform(-6, 6, (pmax, 4))
        if "pymunk" in args.engines:
            substeps = round(1.0 / FRAMES / SUBSTEP)
            state = settle(spec, tspec, start_x)
            for layout in ("separate", "shared"):
                for n in cores:
                    pops = args.populations if layout == "separate" else args.shared_populations
                    if not pops:
                        continue
                    im = PymunkImagination(spec, tspec, state, substeps, layout, n)
                    try:
                        for p in pops:
                            _, wall, dx = timed(lambda: im.imagine(rates_all[:p]), args.repeats, SLOW)
                            emit(rows, row("pymunk", layout, tname, start_x, p, n, "cpu", wall,
                                           FRAMES * substeps, dx=dx))
                    finally:
                        im.close()
        t = tspec["terrain"]
        if "cpu" in args.engines:
            for n in cores:
                im = mi.Imagination(t, mi.IMAGINED, "cpu", nthread=n)
                state = mujoco_start(mi.real_world(t), tspec, start_x)
                try:
                    for p in args.populations:
                        _, wall, res = timed(lambda: im.imagine(state, rates_all[:p]), args.repeats, SLOW)
                        emit(rows, row("mujoco-cpu", "rollout", tname, start_x, p, n, "cpu", wall,
                                       im.nstep, dx=res.dx))
                finally:
                    im.close()
        if "mjx" in args.engines and tname in mjx_terrains:
            im = mi.Imagination(t, mi.IMAGINED, "mjx")
            state = mujoco_start(mi.real_world(t), tspec, start_x)
            for p in mjx_pops:
                first, wall, res = timed(lambda: im.imagine(state, rates_all[:p]), args.repeats, SLOW)
                where = "all" if on_cpu else jax.default_backend()
                emit(rows, row("mjx", "vmap", tname, start_x, p, where, im.device, wall, im.nstep,
                               compile_s=compile_seconds(first, wall), dx=res.dx))
    print_table(rows)
    write_json(args.json, {"versions": versions(**extra), "rows": rows})


def print_table(rows):
    print()
    print(f"{'engine':10s} {'layout':8s} {'terrain':11s} {'p':>6s} {'cores':>5s} {'ISPS':>10s} "
          f"{'steps/s':>10s} {'compile s':>9s} {'median dx':>9s}")
    for r in rows:
        c = "" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        dx = "" if r.get("dx_median") is None else f"{r['dx_median']:+.3f}"
        print(f"{r['engine']:10s} {r['layout']:8s} {r['terrain']:11s} {r['population']:6d} "
              f"{str(r['cores']):>5s} {r['isps']:10.4g} {r['steps_per_s']:10.3g} {c:>9s} {dx:>9s}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
