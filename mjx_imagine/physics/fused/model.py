"""A compiled MjModel read as a planar world, for the fused kernel (kernel.py), and the check that it
is one.

The fused kernel runs MuJoCo's physics for one family of models only: every moving body turns about
y and moves in the x-z plane. `read(model)` returns what the kernel needs as plain numpy data, or
raises NotPlanar naming the first thing outside that subset (the joints, actuators and moving geoms
by robot.structure_problem, the robot contract's own check, so that a robot that loads runs here):

- joints: slide joints along an axis in the x-z plane and hinge joints about +-y, nothing else (no
  ball or free joints, no joint limits, springs or friction loss);
- bodies and geoms turned about y only; geoms of the moving bodies are spheres, capsules and boxes,
  geoms of the world are planes, spheres and boxes; a capsule lies in the x-z plane; contacts between
  moving bodies (self-collision) are outside the subset;
- contacts of dimension 3 with the pyramidal cone, MuJoCo's default contact parameters mixed as the
  compiler mixes them (priority, max friction, solmix-weighted solref and solimp);
- actuators on joints, with fixed gain and affine bias, no dynamics (motors, position and velocity
  servos);
- the Euler integrator, the Newton solver, no fluid (viscosity and density 0), no equality constraints
  and no tendons; gravity in the x-z plane.

Sizes (bodies, dofs, robot geoms) are the kernel's compile-time constants; everything else is data,
so a course, a gravity or a friction changes no compiled code.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_imagine.robot import _collides, structure_problem

SLIDE, HINGE = 0, 1  # joint kinds
PLANE, SPHERE, CAPSULE, BOX = 0, 1, 2, 3  # geom kinds (MuJoCo's order: a pair's first geom has the lower)
_KIND = {int(mujoco.mjtGeom.mjGEOM_PLANE): PLANE, int(mujoco.mjtGeom.mjGEOM_SPHERE): SPHERE,
         int(mujoco.mjtGeom.mjGEOM_CAPSULE): CAPSULE, int(mujoco.mjtGeom.mjGEOM_BOX): BOX}
KIND_NAMES = ("plane", "sphere", "capsule", "box")
ROBOT_KINDS = (SPHERE, CAPSULE, BOX)
WORLD_KINDS = (PLANE, SPHERE, BOX)
# A pair parameter row (PARAMS floats): friction, solref (2), solimp (5), MJX's includemargin, margin,
# and the pair's bounding distance (the two bounding radii plus the margin; negative for a pair that
# never collides).
PARAMS = 11
MARGIN = 9  # the margin's column
WORLD_COLUMNS = 11  # a world geom's row (Planar.world)
# A robot geom's row (Planar.robot): kind, body, x, y, z in the body's frame, cos and sin of its turn
# about y, size (3), bounding radius, the body's invweight, and the dofs that move it (bit d for dof
# d: a float32 holds MAX_DOFS bits exactly).
ROBOT_COLUMNS = 13
MAX_DOFS = 24
BEYOND = 1e30  # a plane's x range: every x (a float32 number)
_TOL = 1e-6


class NotPlanar(ValueError):
    """A model outside the fused kernel's subset; the message names the first thing wrong."""


@dataclasses.dataclass(frozen=True)
class Planar:
    """A planar MjModel as the fused kernel reads it (numpy, float64; nb moving bodies, nv dofs).

    The moving bodies are MuJoCo's bodies 1..nb in tree order; their joints act in order, and each
    joint has one dof (nq == nv)."""

    nv: int
    parent: tuple  # (nb,) index of each body's parent among the moving bodies, -1 for the world
    body_pos: np.ndarray  # (nb, 2) x, z of the body in its parent's frame
    body_angle: np.ndarray  # (nb,) its turn about y in its parent's frame
    body_mass: np.ndarray  # (nb,)
    body_com: np.ndarray  # (nb, 2) centre of mass in the body's frame
    body_inertia: np.ndarray  # (nb,) moment of inertia about y through the centre of mass
    body_invweight: np.ndarray  # (nb,) MuJoCo's body_invweight0 (translation)
    joints: tuple  # per body, a tuple of (kind, dof, axis or anchor (2,), sign, qpos0)
    chain: tuple  # per body, the dofs that move it (its own and its ancestors'), ascending
    armature: np.ndarray  # (nv,)
    damping: np.ndarray  # (nv,)
    geom_body: tuple  # (ng,) body of each robot geom that collides
    geom_kind: tuple  # (ng,) SPHERE, CAPSULE or BOX
    geom_pos: np.ndarray  # (ng, 3) in its body's frame (y is the plane offset, fixed)
    geom_angle: np.ndarray  # (ng,)
    geom_size: np.ndarray  # (ng, 3)
    geom_rbound: np.ndarray  # (ng,)
    # (nw, 11) world geoms: kind, x, y, z, cos and sin of the turn about y, size (3), and the x range
    # within which a robot geom's bounding sphere can reach it (its own extent along x widened by
    # the largest margin of its pairs; all x for a plane)
    world: np.ndarray
    world_rbound: np.ndarray  # (nw,) (inf for planes)
    pair: np.ndarray  # (ng, nw, PARAMS) each pair's contact parameters, see PARAMS
    actuator_dof: tuple  # (nu,)
    actuator: np.ndarray  # (nu, 9) gear, gain, bias (3), ctrl low, high, force low, high
    actuator_limited: np.ndarray  # (nu, 2) bool: ctrl limited, force limited
    timestep: float
    gravity: np.ndarray  # (2,) x, z
    impratio: float
    tolerance: float
    ls_tolerance: float
    iterations: int
    ls_iterations: int
    qpos_chassis: int = 0  # the dof whose displacement is the fitness

    @property
    def nb(self) -> int:
        return len(self.parent)

    @property
    def ng(self) -> int:
        return len(self.geom_kind)

    @property
    def nu(self) -> int:
        return len(self.actuator_dof)

    @property
    def robot(self) -> np.ndarray:
        """(ng, ROBOT_COLUMNS) the robot geoms, as the kernel reads them at run time."""
        rows = np.zeros((self.ng, ROBOT_COLUMNS))
        for g, b in enumerate(self.geom_body):
            rows[g] = [self.geom_kind[g], b, *self.geom_pos[g], np.cos(self.geom_angle[g]),
                       np.sin(self.geom_angle[g]), *self.geom_size[g], self.geom_rbound[g],
                       self.body_invweight[b], sum(1 << d for d in self.chain[b])]
        return rows

    @property
    def structure(self) -> tuple:
        """What the compiled kernel depends on (two models alike here share one kernel); not the
        robot geoms, which it reads at run time (Planar.robot)."""
        joints = tuple(tuple((k, d, s) for k, d, _, s, _ in js) for js in self.joints)
        return (self.nv, self.parent, joints, self.actuator_dof)


def _about_y(quat, what: str) -> float:
    """The angle of a rotation about +y given as a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(quat, np.float64)
    if abs(x) > _TOL or abs(z) > _TOL:
        raise NotPlanar(f"{what} turns about an axis other than y")
    return 2.0 * np.arctan2(y, w)


def _name(model, obj, i) -> str:
    return mujoco.mj_id2name(model, obj, i) or f"#{i}"


def _mix(model, g1: int, g2: int) -> np.ndarray:
    """A pair's contact parameters as MJX 4.1 mixes two geoms' (collision_driver._contact_groups):
    the higher priority's, else friction by opt.fricmix and solref and solimp averaged (direct
    solrefs: the smaller); margins add. (PARAMS row, less the bound.)"""
    m = model
    p1, p2 = m.geom_priority[g1], m.geom_priority[g2]
    f1, f2 = m.geom_friction[g1, 0], m.geom_friction[g2, 0]
    if p1 != p2:
        g = g1 if p1 > p2 else g2
        friction, solref, solimp = m.geom_friction[g, 0], m.geom_solref[g], m.geom_solimp[g]
    else:
        if m.opt.fricmix == int(mujoco.mjtFricMix.mjFRICMIX_GEOMETRIC):
            friction = np.sqrt(max(f1, 0.0) * max(f2, 0.0))
        elif m.opt.fricmix == int(mujoco.mjtFricMix.mjFRICMIX_MIN):
            friction = min(f1, f2)
        else:
            friction = max(f1, f2)
        r1, r2 = m.geom_solref[g1], m.geom_solref[g2]
        solref = 0.5 * (r1 + r2) if r1[0] > 0 and r2[0] > 0 else np.minimum(r1, r2)
        solimp = 0.5 * (m.geom_solimp[g1] + m.geom_solimp[g2])
    margin = m.geom_margin[g1] + m.geom_margin[g2]
    return np.r_[max(friction, mujoco.mjMINVAL), solref, solimp, margin, margin]


def read(model: mujoco.MjModel, chassis: str | None = None) -> Planar:
    """model as the fused kernel runs it; NotPlanar if it is outside the subset (module docstring).

    chassis: the body whose first dof's displacement is the fitness (the root's x slide); default
    the robot's root body."""
    m = model
    if chassis is None:
        roots = [b for b in range(1, m.nbody) if m.body_parentid[b] == 0]
        chassis = _name(m, mujoco.mjtObj.mjOBJ_BODY, roots[0]) if roots else "chassis"
    if m.opt.integrator != int(mujoco.mjtIntegrator.mjINT_EULER):
        raise NotPlanar("the fused kernel integrates with Euler only")
    if m.opt.solver != int(mujoco.mjtSolver.mjSOL_NEWTON):
        raise NotPlanar("the fused kernel solves constraints with Newton only")
    if m.opt.cone != int(mujoco.mjtCone.mjCONE_PYRAMIDAL):
        raise NotPlanar("the fused kernel has the pyramidal friction cone only (the elliptic is outside it)")
    if m.opt.viscosity > 0 or m.opt.density > 0:
        raise NotPlanar("fluid forces (viscosity, density) are outside the fused kernel")
    allowed = int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)  # a broadphase setting only
    if m.opt.disableflags & ~allowed or m.opt.enableflags:
        raise NotPlanar("MuJoCo's disable and enable flags are outside the fused kernel")
    if m.opt.solmix != int(mujoco.mjtSolMix.mjSOLMIX_AVERAGE):
        raise NotPlanar("the series solmix is outside the fused kernel (it averages solref and solimp)")
    if np.any(m.geom_gap) or np.any(m.geom_adhesion):
        raise NotPlanar("geom gaps and adhesion are outside the fused kernel")
    if abs(m.opt.gravity[1]) > _TOL:
        raise NotPlanar("gravity has a y component")
    for count, what in ((m.neq, "equality constraints"), (m.ntendon, "tendons"), (m.na, "actuator activations"),
                        (m.nmocap, "mocap bodies"), (m.nflex, "flexes"), (m.npair, "explicit contact pairs"),
                        (m.nexclude, "contact excludes")):
        if count:
            raise NotPlanar(f"{what} are outside the fused kernel")
    # Joints, actuators and the moving geoms: the robot contract's own check (robot.py), one check
    # for both.
    problem = structure_problem(m)
    if problem is not None:
        raise NotPlanar(problem)
    if m.nv > MAX_DOFS:
        raise NotPlanar(f"the model has {m.nv} dofs: the fused kernel takes {MAX_DOFS} at most")
    nb = m.nbody - 1
    parent, pos, angle, joints, chain = [], np.zeros((nb, 2)), np.zeros(nb), [], []
    for b in range(1, m.nbody):
        name = f"body {_name(m, mujoco.mjtObj.mjOBJ_BODY, b)}"
        p = m.body_parentid[b] - 1
        parent.append(int(p))
        pos[b - 1] = m.body_pos[b, [0, 2]]
        angle[b - 1] = _about_y(m.body_quat[b], name)
        if abs(m.body_ipos[b, 1]) > _TOL:
            raise NotPlanar(f"{name} has its centre of mass off its plane (ipos y)")
        js = []
        for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
            kind, axis = m.jnt_type[j], m.jnt_axis[j]
            dof, q0 = int(m.jnt_dofadr[j]), float(m.qpos0[m.jnt_qposadr[j]])
            if kind == int(mujoco.mjtJoint.mjJNT_SLIDE):
                js.append((SLIDE, dof, np.array(axis[[0, 2]]), 1.0, q0))
            else:
                js.append((HINGE, dof, np.array(m.jnt_pos[j][[0, 2]]), float(np.sign(axis[1])), q0))
        joints.append(tuple(js))
        own = [d for _, d, _, _, _ in js]
        chain.append(tuple(sorted(own + (list(chain[p]) if p >= 0 else []))))
    bodies_y = np.zeros(m.nbody)
    for b in range(1, m.nbody):
        bodies_y[b] = bodies_y[m.body_parentid[b]] + m.body_pos[b, 1]
    inertia = np.zeros(nb)
    for b in range(1, m.nbody):
        # The inertia about y, whatever the principal axes: R diag(I) R^T, entry (y, y).
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.body_iquat[b])
        rot = rot.reshape(3, 3)
        inertia[b - 1] = (rot @ np.diag(m.body_inertia[b]) @ rot.T)[1, 1]
    robot, world_geoms = [], []
    for g in range(m.ngeom):
        if not (m.geom_contype[g] or m.geom_conaffinity[g]):
            continue  # seen, never touched
        gname = f"geom {_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}"
        kind = _KIND.get(int(m.geom_type[g]))
        b = m.geom_bodyid[g]
        if not b and kind not in WORLD_KINDS:  # the moving bodies' geoms: structure_problem
            raise NotPlanar(f"{gname} is a {mujoco.mjtGeom(m.geom_type[g]).name[7:].lower()}: the fused kernel "
                            f"takes {', '.join(KIND_NAMES[k] for k in WORLD_KINDS)} on the world")
        if m.geom_condim[g] != 3:
            raise NotPlanar(f"{gname} has condim {m.geom_condim[g]}: the fused kernel takes condim 3 only")
        (robot if b else world_geoms).append(g)
    gpos, gangle = np.zeros((len(robot), 3)), np.zeros(len(robot))
    for i, g in enumerate(robot):
        gangle[i] = _about_y(m.geom_quat[g], f"geom {_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}")
        gpos[i] = m.geom_pos[g]
        gpos[i, 1] += bodies_y[m.geom_bodyid[g]]
    world = np.zeros((len(world_geoms), WORLD_COLUMNS))
    for i, g in enumerate(world_geoms):
        a = _about_y(m.geom_quat[g], f"geom {_name(m, mujoco.mjtObj.mjOBJ_GEOM, g)}")
        world[i, :9] = [_KIND[int(m.geom_type[g])], *m.geom_pos[g], np.cos(a), np.sin(a), *m.geom_size[g]]
    world_rbound = np.where(world[:, 0] == PLANE, np.inf, m.geom_rbound[world_geoms])
    pair = np.zeros((len(robot), len(world_geoms), PARAMS))
    for i, g1 in enumerate(robot):
        for k, g2 in enumerate(world_geoms):
            mixed = _mix(m, g1, g2)
            collides = _collides(m, g1, g2)
            bound = m.geom_rbound[g1] + world_rbound[k] + mixed[-1] if collides else -np.inf
            pair[i, k] = np.r_[mixed, bound]
    # A world geom's x range: its own half-width along x (a box's turned extent, a sphere's radius,
    # not the bounding sphere, which a long flat obstacle makes wide), widened by its pairs' largest
    # margin: a robot geom whose bounding circle stays outside it cannot touch the geom.
    half_x = np.where(world[:, 0] == BOX, np.abs(world[:, 4]) * world[:, 6] + np.abs(world[:, 5]) * world[:, 8],
                      world[:, 6])
    half_x = np.where(world[:, 0] == PLANE, np.inf, half_x)
    reach = half_x + (pair[:, :, MARGIN].max(0) if len(robot) else 0.0) + 1e-4  # (+ float32's rounding)
    world[:, 9] = np.where(np.isinf(reach), -BEYOND, world[:, 1] - reach)
    world[:, 10] = np.where(np.isinf(reach), BEYOND, world[:, 1] + reach)
    acts = []
    for a in range(m.nu):
        acts.append(int(m.jnt_dofadr[m.actuator_trnid[a, 0]]))
    bias = np.where((m.actuator_biastype == int(mujoco.mjtBias.mjBIAS_AFFINE))[:, None], m.actuator_biasprm[:, :3], 0.0)
    actuator = np.c_[m.actuator_gear[:, 0], m.actuator_gainprm[:, 0], bias, m.actuator_ctrlrange,
                     m.actuator_forcerange]
    if np.any(m.jnt_actfrclimited):
        raise NotPlanar("joint actuator force limits (actuatorfrcrange) are outside the fused kernel")
    chassis_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, chassis)
    if chassis_id < 1 or not joints[chassis_id - 1] or joints[chassis_id - 1][0][0] != SLIDE:
        raise NotPlanar(f"no body {chassis!r} whose first joint is a slide (the root's x slide)")
    return Planar(
        nv=int(m.nv), parent=tuple(parent), body_pos=pos, body_angle=angle,
        body_mass=m.body_mass[1:].copy(), body_com=m.body_ipos[1:, [0, 2]].copy(), body_inertia=inertia,
        body_invweight=m.body_invweight0[1:, 0].copy(), joints=tuple(joints), chain=tuple(chain),
        armature=m.dof_armature.copy(), damping=m.dof_damping.copy(),
        geom_body=tuple(int(m.geom_bodyid[g]) - 1 for g in robot),
        geom_kind=tuple(_KIND[int(m.geom_type[g])] for g in robot), geom_pos=gpos, geom_angle=gangle,
        geom_size=m.geom_size[robot].copy(), geom_rbound=m.geom_rbound[robot].copy(), world=world,
        world_rbound=world_rbound, pair=pair, actuator_dof=tuple(acts), actuator=actuator,
        actuator_limited=np.c_[m.actuator_ctrllimited, m.actuator_forcelimited].astype(bool),
        timestep=float(m.opt.timestep), gravity=np.array(m.opt.gravity[[0, 2]]),
        impratio=float(m.opt.impratio), tolerance=float(m.opt.tolerance),
        ls_tolerance=float(m.opt.ls_tolerance), iterations=int(m.opt.iterations),
        ls_iterations=int(m.opt.ls_iterations),
        qpos_chassis=int(joints[chassis_id - 1][0][1]))

