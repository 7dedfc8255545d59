"""The fused imagination: one Warp kernel runs a whole imagined second of each robot, on one thread
or a few (its lanes, below), its state in their registers and local memory from the first step to
the last.

A step is MuJoCo's mj_step for the planar subset of model.py, in float32, in MuJoCo's order:
kinematics, the mass matrix (composite rigid body: the bodies' masses and inertias seen through
their centre-of-mass Jacobians, plus armature), the bias forces (recursive Newton-Euler with zero
acceleration), the contacts (geometry.py) with their pyramidal rows, impedance and reference
acceleration (MJX's constraint.py), actuators and passive damping, the Newton solver (MJX's
solver.py, line search included), and the Euler step with implicit damping. The guards of
physics/guards.py run after every step in their order (non-finite, speed, penetration, saturation),
and a contact set fuller than the kernel's slots counts as non-finite, as the warp backend's full
buffers do.

`build(planar)` generates the kernel from a model's structure (model.Planar.structure): its bodies,
joints and actuators are unrolled at code generation (wp.static), while the robot's geoms, the
world's, the contact parameters, gravity and the solver's effort are arrays read at run time. Warp
compiles it once per structure (and caches the binary on disk): any course, gravity or friction runs
on it.
"""


import threading
from typing import Any, NamedTuple

import numpy as np
import warp as wp

from mjx_imagine.physics.fused import geometry as geo
from mjx_imagine.physics.fused.model import BEYOND, BOX, CAPSULE, PLANE, SLIDE, SPHERE, Planar

# Threads a block. A thread's second is a long serial chain, so at the populations of a planning
# cycle the card is latency-bound: small blocks spread the robots over every multiprocessor instead
# of filling a few (Warp's default of 256 puts p = 4,096 on 16 of an H100's 132).
BLOCK_DIM = 32
CONTACTS = 16  # contact slots per robot and step (4 pyramid rows each); a fuller step flags the robot
SHARED_BYTES = 48 * 1024  # the static shared memory a CUDA block may declare
NEAR = 16  # world geoms a step's pair tests visit by their list (more near the robot: all of them)
MINVAL = 1e-15  # mujoco.mjMINVAL
MINIMP, MAXIMP = 0.0001, 0.9999  # mujoco.mjMINIMP, mjMAXIMP
EPS = float(np.finfo(np.float32).eps)
MAX_SPEED = 50.0  # constants.MAX_SPEED (numbers, not imports: the kernel is generated code)
MAXVAL = 1e10  # mujoco.mjMAXVAL: C MuJoCo resets a simulation whose qacc passes it
PENETRATION = -0.05  # guards.PENETRATION_LIMIT
SATURATION_SECONDS, SATURATION_TOLERANCE = 0.5, 1e-4  # guards'
OK, NONFINITE, SPEED, PENETRATED, SATURATED = 0, 1, 2, 3, 4  # guards.REASONS

# The row vectors of the scratch array R (kernel.py's solver): slots of (ROW_VECTORS, rows, p). The
# rest of a row (its force, whether it is active, the line search's quadratic) follows from these
# where it is needed: a few multiplications cost less than a store and a load.
DIAG, AREF, JAREF, JV = range(4)
ROW_VECTORS = 4

# What a clocks build (build(clocks=True); Fused.profile, benchmarks/fused_profile.py) sums for each
# robot over its launch: the clock cycles of each stage of a step (clock() below), then counts.
# The pair tests' cycles include the narrow phases' and the contact rows'.
CLOCKS = ("kinematics", "near list", "pair tests", "narrow phases", "contact rows", "smooth and start",
          "newton direction", "line search start", "line search", "constraint", "euler", "step",
          "steps", "pair visits", "narrow phase calls", "contacts", "newton iterations",
          "line search iterations")
_C = {name: i for i, name in enumerate(CLOCKS)}

# The run-time options (opt array): timestep, gravity x and z, impratio, tolerance, ls_tolerance.
OPTIONS = 6
TOLERANCE = 4  # its index in opt

_kernels: dict = {}
_building = threading.Lock()

# The collectives of a robot's lanes on a GPU, through the shuffles of the CUDA warp that holds
# them: `width` neighbouring threads, a segment of the warp aligned to it (Warp's CPU compiler
# sees the one-lane fallbacks). A butterfly of shuffles leaves every lane the same sum, bit for
# bit (each lane adds the same pairs, in an order that addition's commutativity makes equal), so
# that the robot's lanes branch alike.
_SEGMENT = """
    const unsigned lane_ = threadIdx.x & 31u;
    const unsigned first_ = lane_ & ~((unsigned)width - 1u);
    const unsigned mask_ = width == 32 ? 0xffffffffu : ((1u << width) - 1u) << first_;
"""
LANE_SUM = """
#if defined(__CUDA_ARCH__)
""" + _SEGMENT + """
    auto s_ = x;
    float* f_ = reinterpret_cast<float*>(&s_);
    for (int o = width / 2; o > 0; o /= 2) {
        #pragma unroll
        for (int i = 0; i < (int)(sizeof(s_) / sizeof(float)); ++i)
            f_[i] += __shfl_xor_sync(mask_, f_[i], o, width);
    }
    return s_;
#else
    return x;
#endif
"""
LANE_LOWEST = """
#if defined(__CUDA_ARCH__)
""" + _SEGMENT + """
    float s_ = x;
    for (int o = width / 2; o > 0; o /= 2)
        s_ = fminf(s_, __shfl_xor_sync(mask_, s_, o, width));
    __syncwarp(mask_);  // and the lanes' writes to the scratch rows seen by all of them
    return s_;
#else
    return x;
#endif
"""
SHARED_ROWS = """
#if defined(__CUDA_ARCH__)
    __shared__ float rows_[WORDS];
    return (wp::uint64)rows_;
#else
    return 0;
#endif
"""
LANE_DEAL = """
#if defined(__CUDA_ARCH__)
""" + _SEGMENT + """
    int s_ = n;
    for (int o = 1; o < width; o *= 2) {
        int t_ = __shfl_up_sync(mask_, s_, o, width);
        if ((int)(lane_ - first_) >= o) s_ += t_;
    }
    return wp::vec_t<2, wp::int32>(s_ - n, __shfl_sync(mask_, s_, width - 1, width));
#else
    return wp::vec_t<2, wp::int32>(0, n);
#endif
"""


@wp.func_native("""
#if defined(__CUDA_ARCH__)
return (wp::int64)clock64();
#elif defined(__aarch64__)
wp::int64 t;
asm volatile("mrs %0, cntvct_el0" : "=r"(t));
return t;
#else
return (wp::int64)__builtin_readcyclecounter();
#endif
""")
def clock() -> wp.int64:
    """The multiprocessor's cycle counter on a GPU; on Warp's CPU device the core's time-stamp
    counter (x86), or the generic timer's count (arm64: its cycle counter traps in user code)."""
    ...


@wp.func_native("WP_TILE_SYNC();")
def block_sync():
    """A barrier of the block's threads (the fibers' barrier on Warp's CPU device)."""
    ...


class Kernels(NamedTuple):
    rollout: object  # one imagined second of each robot (lanes threads each)
    probe: object  # one step of each of n states, every stage written out (tests)
    lanes: int


def rows(contacts: int = CONTACTS) -> int:
    """Constraint rows a robot can hold: 4 pyramid edges a contact."""
    return 4 * contacts


def scratch_shapes(p: int, nv: int, contacts: int = CONTACTS) -> tuple:
    """The shapes of the two scratch arrays a launch over p robots takes: J (rows, nv, p) and R
    (ROW_VECTORS, rows, p). The robot is the last axis so that the 32 threads of a CUDA warp, which
    read the same row at the same time, read 32 neighbouring floats: one memory transaction, not 32."""
    return (rows(contacts), nv, p), (ROW_VECTORS, rows(contacts), p)


def shared_bytes(nv: int, robots: int, contacts: int = CONTACTS) -> int:
    """The shared memory a block's rows take in a shared build: J and R of `robots` robots."""
    return 4 * robots * (rows(contacts) * nv + ROW_VECTORS * rows(contacts))


def options(planar: Planar) -> np.ndarray:
    return np.array([planar.timestep, *planar.gravity, planar.impratio, planar.tolerance,
                     planar.ls_tolerance], np.float32)


def build(planar: Planar, contacts: int = CONTACTS, fast_math: bool = False, max_registers: int | None = None,
          lanes: int = 1, cuda: bool = False, near: int = NEAR, clocks: bool = False, shared: bool = False,
          block_dim: int = BLOCK_DIM):
    """The rollout kernel of planar's structure (cached per structure, slot count and options).
    fast_math: CUDA's fast division, square root and trigonometry; max_registers: a cap on the
    registers a thread may hold (CUDA spills the rest), both for benchmarks/fused_tuning.py.
    lanes: threads a robot (a power of two up to 32; see LANES below), talking through a CUDA warp's
    shuffles where cuda, else through Warp's tiles (a robot a block, as Warp's CPU device runs it);
    launch it with launch() below. near: the world geoms a step's pair tests visit by their list.
    clocks: sum CLOCKS into the last output (else it is left untouched; the same results either way).
    shared (on a GPU: cuda): the constraint rows in the block's shared memory, not the J and R
    passed, for launches in blocks of block_dim threads (its rows must fit SHARED_BYTES).

    Launch over p threads with: qpos0, qvel0, warm0 (nv,) the start; rates (p, nu); robot (ng,
    ROBOT_COLUMNS); world (nw, WORLD_COLUMNS); pair (ng, nw, PARAMS); opt (OPTIONS,); the steps per
    frame, frames, solver iterations and line search iterations, and record (1: write every frame's qpos); outputs qpos, qvel, qacc_warmstart
    (p, nv), code (p,) and frames (p, frames, nv) (one row when not recording), then the scratch of
    the constraint rows, J and R, of scratch_shapes(p, nv, contacts), then clocks: (p, len(CLOCKS))
    int64 zeros that a clocks build adds to (any one row of it for a plain build)."""
    if lanes not in (1, 2, 4, 8, 16, 32):
        raise ValueError(f"lanes = {lanes} must be a power of two from 1 to 32")
    shared = shared and cuda
    if shared and (need := shared_bytes(planar.nv, block_dim // lanes, contacts)) > SHARED_BYTES:
        raise ValueError(f"the rows of {block_dim // lanes} robots a block need {need} bytes of shared "
                         f"memory, more than {SHARED_BYTES}")
    block_dim = block_dim if shared else 0  # (a plain build runs in blocks of any size: one build)
    key = (planar.structure, contacts, fast_math, max_registers, lanes, cuda and lanes > 1, near, clocks,
           block_dim,
           tuple(planar.body_pos.ravel()), tuple(planar.body_angle),
           tuple(planar.body_mass), tuple(planar.body_com.ravel()), tuple(planar.body_inertia),
           tuple(planar.armature), tuple(planar.damping),
           tuple(planar.actuator.ravel()), tuple(planar.actuator_limited.ravel()),
           tuple(q for js in planar.joints for *_, q in js),
           tuple(float(v) for js in planar.joints for _, _, a, _, _ in js for v in a))
    with _building:  # (Warp parses a kernel's source in Python: one generation at a time)
        if key not in _kernels:
            _kernels[key] = _generate(planar, contacts, fast_math, max_registers, lanes, cuda and lanes > 1, near,
                                      clocks, block_dim)
    return _kernels[key]


def launch(kernel, lanes: int, p: int, device, inputs: list, outputs: list, block_dim: int = BLOCK_DIM):
    """One launch over p robots of a rollout kernel built with `lanes` for `device`: robot-major
    threads (a robot's lanes neighbours) in blocks of block_dim on a GPU, a robot a block of lanes on
    Warp's CPU device."""
    import warp as wp

    if device.is_cpu and lanes > 1:  # Warp's CPU device runs a block's lanes as cooperating fibers only when asked
        wp.config.enable_cpu_blocks = True
        wp.launch_tiled(kernel, dim=[p], device=device, block_dim=lanes, inputs=inputs, outputs=outputs)
    else:
        wp.launch(kernel, dim=(p, lanes), device=device, block_dim=block_dim, inputs=inputs, outputs=outputs)


def _generate(planar: Planar, contacts: int, fast_math: bool, max_registers: int | None, lanes: int, cuda: bool,
              NEAR: int, CLOCKED: bool, block_dim: int):
    wp.config.max_unroll = max(wp.config.max_unroll, 64)  # the static loops below must all unroll
    NV, NB, NU = planar.nv, planar.nb, planar.nu
    vec = wp.types.vector(length=NV, dtype=wp.float32)
    vec1 = wp.types.vector(length=NV + 1, dtype=wp.float32)
    nearvec = wp.types.vector(length=NEAR, dtype=wp.int32)
    mat = wp.types.matrix(shape=(NV, NV), dtype=wp.float32)
    cmat = wp.types.matrix(shape=(contacts, 8), dtype=wp.float32)
    bvec = wp.types.vector(length=NB, dtype=wp.float32)
    uvec = wp.types.vector(length=NU, dtype=wp.float32)
    uint = wp.types.vector(length=NU, dtype=wp.int32)

    parent = list(planar.parent)
    bpos = [tuple(map(float, p)) for p in planar.body_pos]
    bcos = [float(np.cos(a)) for a in planar.body_angle]
    bsin = [float(np.sin(a)) for a in planar.body_angle]
    mass = [float(v) for v in planar.body_mass]
    com = [tuple(map(float, p)) for p in planar.body_com]
    inertia = [float(v) for v in planar.body_inertia]
    # Joints flattened in body order: (body, kind, dof, a0, a1, sign, qpos0).
    joints = [(b, k, d, float(a[0]), float(a[1]), float(s), float(q0))
              for b, js in enumerate(planar.joints) for k, d, a, s, q0 in js]
    NJ = len(joints)
    jbody = [j[0] for j in joints]
    jkind = [j[1] for j in joints]
    jdof = [j[2] for j in joints]
    ja0 = [j[3] for j in joints]
    ja1 = [j[4] for j in joints]
    jsign = [j[5] for j in joints]
    jq0 = [j[6] for j in joints]
    dof_kind = [0] * NV
    dof_sign = [0.0] * NV
    for _, k, d, _, _, s, _ in joints:
        dof_kind[d], dof_sign[d] = k, s
    in_chain = [[d in planar.chain[b] for d in range(NV)] for b in range(NB)]
    armature = [float(v) for v in planar.armature]
    damping = [float(v) for v in planar.damping]
    adof = list(planar.actuator_dof)
    act = [tuple(map(float, a)) for a in planar.actuator]
    ctrl_limited = [bool(v) for v in planar.actuator_limited[:, 0]]
    force_limited = [bool(v) for v in planar.actuator_limited[:, 1]]

    # LANES threads share a robot. The serial parts of a step (kinematics, the mass matrix, the
    # factors, the line search's scalars) run alike on every lane; the robot geoms' pair tests
    # against the world's geoms are dealt round the lanes, and so are the contacts (contact c to
    # lane c mod LANES) whose rows the solver's loops visit, their sums gathered by the collectives
    # below (lowest() also orders the scratch rows one lane writes before another reads them). With
    # one lane these are the plain serial loops, the same code bit for bit.
    LANES = lanes

    # On a GPU a robot's lanes are LANES neighbouring threads of a CUDA warp (32 / LANES robots a
    # warp), and they talk through the warp's shuffles, within their own segment of it (a robot's
    # branches are its own). Warp's CPU device has no warps: there a robot is a block of LANES
    # cooperating fibers, and they talk through Warp's tiles (so that the lanes' logic is tested on
    # a CPU); each such collective reads its result out of the block's shared memory, which the
    # next collective of a fiber that runs ahead reuses, hence the barrier after each.
    @wp.func
    def tile_sum(x: Any):
        """The sum of x over the robot's lanes, on every lane."""
        if wp.static(LANES == 1):
            return x
        else:
            s = wp.tile_sum(wp.tile(x, preserve_type=True))[0]
            block_sync()
            return s

    @wp.func
    def tile_lowest(x: float):
        """The least x of the robot's lanes, on every lane."""
        if wp.static(LANES == 1):
            return x
        else:
            s = wp.tile_min(wp.tile(x))[0]
            block_sync()
            return s

    @wp.func
    def tile_deal(n: int, lane: int):
        """(the contacts of the lanes before this one, the contacts of all lanes) for n of this lane."""
        if wp.static(LANES == 1):
            return wp.vec2i(0, n)
        else:
            upto = wp.tile_scan_inclusive(wp.tile(n))
            before = upto[lane] - n
            total = upto[wp.static(LANES - 1)]
            block_sync()
            return wp.vec2i(before, total)

    # The collectives a step calls: sum3, sum1 and summ (of a vec3, a vec1, a mat), lowest (also
    # the barrier that orders the scratch rows each lane wrote before any lane reads them) and
    # deal (a lane's first contact slot and the robot's contact count, in the lanes' order).
    @wp.func_native(LANE_SUM)
    def lane_sum(x: wp.vec3, width: int) -> wp.vec3: ...

    @wp.func_native(LANE_SUM)
    def lane_sum(x: vec1, width: int) -> vec1: ...  # noqa: F811 (an overload: Warp picks by type)

    @wp.func_native(LANE_SUM)
    def lane_sum(x: mat, width: int) -> mat: ...  # noqa: F811

    @wp.func_native(LANE_LOWEST)
    def lane_lowest(x: float, width: int) -> float: ...

    @wp.func_native(LANE_DEAL)
    def lane_deal(n: int, width: int) -> wp.vec2i: ...

    @wp.func
    def shuffle_sum(x: Any):
        return lane_sum(x, wp.static(LANES))

    @wp.func
    def shuffle_lowest(x: float):
        return lane_lowest(x, wp.static(LANES))

    @wp.func
    def shuffle_deal(n: int, lane: int):
        return lane_deal(n, wp.static(LANES))

    sum3 = sum1 = summ = shuffle_sum if cuda else tile_sum
    lowest = shuffle_lowest if cuda else tile_lowest
    deal = shuffle_deal if cuda else tile_deal

    # A shared build's scratch rows: the block's ROBOTS robots' J and R in the block's shared memory
    # (a thread's reads of its own stores there are a few cycles, where global memory's go to L2).
    SHARED = block_dim > 0
    NR = rows(contacts)
    ROBOTS = max(block_dim // LANES, 1)

    @wp.func_native(SHARED_ROWS.replace("WORDS", str(shared_bytes(NV, ROBOTS, contacts) // 4)))
    def shared_rows() -> wp.uint64: ...

    @wp.func
    def cholesky_solve(a: mat, b: vec):
        """x with a x = b, a symmetric positive definite (a Cholesky factor, written out; it reads a's
        lower triangle only)."""
        L = mat()
        for j in range(wp.static(NV)):
            s = a[j, j]
            for k in range(wp.static(j)):
                s -= L[j, k] * L[j, k]
            d = wp.sqrt(wp.max(s, 1e-30))
            L[j, j] = d
            for i in range(wp.static(j + 1), wp.static(NV)):
                t = a[i, j]
                for k in range(wp.static(j)):
                    t -= L[i, k] * L[j, k]
                L[i, j] = t / d
        y = vec()
        for i in range(wp.static(NV)):
            t = b[i]
            for k in range(wp.static(i)):
                t -= L[i, k] * y[k]
            y[i] = t / L[i, i]
        x = vec()
        for ii in range(wp.static(NV)):
            i = wp.static(NV - 1 - ii)
            t = y[i]
            for k in range(wp.static(NV - ii), wp.static(NV)):
                t -= L[k, i] * x[k]
            x[i] = t / L[i, i]
        return x

    # The constraint rows live in two per-thread scratch arrays, not in the thread's registers: J
    # (NR, NV, p) and the row vectors R (ROW_VECTORS, NR, p), slots D, AREF, JAREF, JV. Warp passes
    # values to functions by copy, and a row matrix copied into every call of the line search cost
    # 5x the step's arithmetic (measured on an H100); an array is a reference.
    @wp.func
    def jdot(J: wp.array3d(dtype=wp.float32), col: int, r: int, v: vec):
        """Row r of J times v."""
        s = float(0.0)
        for k in range(wp.static(NV)):
            s += J[r, k, col] * v[k]
        return s

    @wp.func
    def ls_add(t: wp.vec3, alpha: float, R: wp.array3d(dtype=wp.float32), col: int, r: int, row_j: float,
               row_v: float):
        """t with row r's share of the line search's quadratic added where the row is active at alpha."""
        if row_j + alpha * row_v < 0.0:
            row_d = R[DIAG, r, col]
            return t + wp.vec3(0.5 * row_j * row_j * row_d, row_v * row_j * row_d, 0.5 * row_v * row_v * row_d)
        return t

    @wp.func
    def ls_value(t: wp.vec3, alpha: float):
        """(cost, first and second derivative) at alpha from the lanes' shares t of the quadratic."""
        t = sum3(t)
        t0 = t[0]
        t1 = t[1]
        t2 = t[2]
        d1 = 2.0 * t2
        if t2 == 0.0:
            d1 += MINVAL
        return alpha * alpha * t2 + alpha * t1 + t0, 2.0 * alpha * t2 + t1, d1

    @wp.func
    def ls_start(lane: int, g0: float, g1: float, g2: float):
        """The smooth part of the quadratic, on the first lane (as the serial sum adds it first: one
        lane is MJX's order)."""
        t = wp.vec3(0.0, 0.0, 0.0)
        if lane == 0:
            t = wp.vec3(g0, g1, g2)
        return t

    @wp.func
    def ls_point(alpha: float, R: wp.array3d(dtype=wp.float32), col: int, lane: int, ncon: int, g0: float,
                 g1: float, g2: float):
        """MJX's _LSPoint.create for the pyramidal cone: (cost, first and second derivative) at alpha."""
        t = ls_start(lane, g0, g1, g2)
        for c in range(lane, ncon, wp.static(LANES)):
            for e in range(4):
                r = 4 * c + e
                t = ls_add(t, alpha, R, col, r, R[JAREF, r, col], R[JV, r, col])
        return ls_value(t, alpha)

    @wp.func
    def ls_origin(J: wp.array3d(dtype=wp.float32), R: wp.array3d(dtype=wp.float32), col: int, lane: int,
                  ncon: int, search: vec, g0: float, g1: float, g2: float):
        """The rows' JV = J search, and in the same pass over them the line search's point at 0."""
        t = ls_start(lane, g0, g1, g2)
        for c in range(lane, ncon, wp.static(LANES)):
            for e in range(4):
                r = 4 * c + e
                jv = jdot(J, col, r, search)
                R[JV, r, col] = jv
                t = ls_add(t, 0.0, R, col, r, R[JAREF, r, col], jv)
        return ls_value(t, 0.0)

    @wp.func
    def in_bracket(x: float, y: float):
        return (x < y and y < 0.0) or (x > y and y > 0.0)

    # MJX's _update_constraint for the pyramidal cone, in the pass over the rows that sets their
    # JAREF (constraint_at: J v - aref; constraint_on: moved alpha along the search): a row's J is
    # read once a pass, not once to set JAREF and again for the force (on a card each read of the
    # scratch rows is a round trip to L2, where the thread's own stores went). Both give
    # (qfrc_constraint, cost, gauss); a row is active where its JAREF < 0 (newton_dir reads it so).
    @wp.func
    def row_force(qc: vec1, jr: vec, d: float, jaref: float):
        """qc (the constraint force, then the rows' cost) with an active row's share added."""
        out = qc
        f = -d * jaref
        out[NV] += 0.5 * d * jaref * jaref
        for j in range(wp.static(NV)):
            out[j] += jr[j] * f
        return out

    @wp.func
    def gathered(qc: vec1, ma: vec, qfrc_smooth: vec, qacc: vec, qacc_smooth: vec):
        """(qfrc_constraint, cost, gauss) from the lanes' shares qc."""
        qc = sum1(qc)
        qfrc = vec()
        for j in range(wp.static(NV)):
            qfrc[j] = qc[j]
        gauss = 0.5 * wp.dot(ma - qfrc_smooth, qacc - qacc_smooth)
        return qfrc, qc[NV] + gauss, gauss

    @wp.func
    def constraint_at(J: wp.array3d(dtype=wp.float32), R: wp.array3d(dtype=wp.float32), col: int, lane: int,
                      ncon: int, ma: vec, qfrc_smooth: vec, qacc: vec, qacc_smooth: vec):
        """The rows' JAREF = J qacc - aref, and the constraint at qacc."""
        qc = vec1()
        for c in range(lane, ncon, wp.static(LANES)):
            for e in range(4):
                r = 4 * c + e
                jr = vec()
                s = float(0.0)
                for k in range(wp.static(NV)):
                    jr[k] = J[r, k, col]
                    s += jr[k] * qacc[k]
                jaref = s - R[AREF, r, col]
                R[JAREF, r, col] = jaref
                if jaref < 0.0:
                    qc = row_force(qc, jr, R[DIAG, r, col], jaref)
        return gathered(qc, ma, qfrc_smooth, qacc, qacc_smooth)

    @wp.func
    def constraint_on(J: wp.array3d(dtype=wp.float32), R: wp.array3d(dtype=wp.float32), col: int, lane: int,
                      ncon: int, alpha: float, ma: vec, qfrc_smooth: vec, qacc: vec, qacc_smooth: vec):
        """The rows' JAREF moved alpha along the search (+ alpha JV), and the constraint at qacc there."""
        qc = vec1()
        for c in range(lane, ncon, wp.static(LANES)):
            for e in range(4):
                r = 4 * c + e
                jaref = R[JAREF, r, col] + R[JV, r, col] * alpha
                R[JAREF, r, col] = jaref
                if jaref < 0.0:
                    jr = vec()
                    for k in range(wp.static(NV)):
                        jr[k] = J[r, k, col]
                    qc = row_force(qc, jr, R[DIAG, r, col], jaref)
        return gathered(qc, ma, qfrc_smooth, qacc, qacc_smooth)

    @wp.func
    def newton_dir(M: mat, J: wp.array3d(dtype=wp.float32), R: wp.array3d(dtype=wp.float32), col: int,
                   lane: int, ncon: int, grad: vec):
        """H^-1 grad with H = M + J' diag(D active) J (MJX's _update_gradient for Newton); of H's rows
        only the lower triangle, all that cholesky_solve reads."""
        H = mat()
        if lane == 0:
            H = M
        for c in range(lane, ncon, wp.static(LANES)):
            for e in range(4):
                r = 4 * c + e
                if R[JAREF, r, col] < 0.0:  # active, as constraint_at or _on left the rows
                    d = R[DIAG, r, col]
                    for i in range(wp.static(NV)):
                        w = d * J[r, i, col]
                        for k in range(wp.static(i + 1)):
                            H[i, k] = H[i, k] + w * J[r, k, col]
        return cholesky_solve(summ(H), grad)

    @wp.func
    def mul(M: mat, v: vec):
        out = vec()
        for i in range(wp.static(NV)):
            s = float(0.0)
            for k in range(wp.static(NV)):
                s += M[i, k] * v[k]
            out[i] = s
        return out

    @wp.func
    def jaref_at(J: wp.array3d(dtype=wp.float32), R: wp.array3d(dtype=wp.float32), col: int, lane: int, ncon: int,
                 qacc: vec):
        """The rows' JAREF = J qacc - aref, on this lane's rows."""
        for c in range(lane, ncon, wp.static(LANES)):
            for e in range(4):
                r = 4 * c + e
                R[JAREF, r, col] = jdot(J, col, r, qacc) - R[AREF, r, col]

    @wp.func
    def kbi(tc: float, dr: float, i0: float, i1: float, i2: float, i3: float, i4: float, pos: float,
            dt: float):
        """MJX's _kbi: stiffness, damping and impedance of a constraint row at violation pos."""
        timeconst = wp.max(tc, 2.0 * dt)  # MuJoCo's refsafe
        dmin = wp.clamp(i0, MINIMP, MAXIMP)
        dmax = wp.clamp(i1, MINIMP, MAXIMP)
        width = wp.max(MINVAL, i2)
        mid = wp.clamp(i3, MINIMP, MAXIMP)
        power = wp.max(1.0, i4)
        k = 1.0 / (dmax * dmax * timeconst * timeconst * dr * dr)
        b = 2.0 / (dmax * timeconst)
        if tc <= 0.0:
            k = -tc / (dmax * dmax)
        if dr <= 0.0:
            b = -dr / dmax
        x = wp.abs(pos) / width
        y = float(0.0)
        if power == 2.0:  # MuJoCo's default: no pow() (an exp and a log each) on a thread's chain
            if x < mid:
                y = x * x / mid
            else:
                y = 1.0 - (1.0 - x) * (1.0 - x) / (1.0 - mid)
        elif x < mid:
            y = wp.pow(x, power) / wp.pow(mid, power - 1.0)
        else:
            y = 1.0 - wp.pow(1.0 - x, power) / wp.pow(1.0 - mid, power - 1.0)
        imp = wp.clamp(dmin + y * (dmax - dmin), dmin, dmax)
        if x > 1.0:
            imp = dmax
        return k, b, imp

    @wp.func
    def tick(clocks: wp.array2d(dtype=wp.int64), tid: int, lane: int, name: int, n: wp.int64):
        """Adds n to the robot's CLOCKS entry `name` (from its first lane)."""
        if lane == 0:
            clocks[tid, name] = clocks[tid, name] + n

    @wp.func
    def row(m: wp.mat44, i: int):
        """Row i of m, chosen among its rows in registers (a matrix indexed at run time lives in
        local memory)."""
        r = wp.vec4(m[0, 0], m[0, 1], m[0, 2], m[0, 3])
        for k in range(1, 4):
            if i == k:
                r = wp.vec4(m[k, 0], m[k, 1], m[k, 2], m[k, 3])
        return r

    @wp.func
    def collide(gkind: int, kind: int, c3: wp.vec3, axis: wp.vec3, gcs: float, gsn: float, s3: wp.vec3,
                wc: wp.vec3, wcos: float, wsin: float, ws: wp.vec3, pn: wp.vec3):
        """The contacts of a robot geom of kind gkind at c3 (its axis, turn and size) and a world geom of
        kind `kind` at wc: geometry.py's (A, B, slots), and whether the robot's geom is MuJoCo's geom 1
        of the pair. Each branch returns: assigned to the same names instead, Warp's code selected
        among every branch's matrices after the branches, all of them live at once (registers
        spilled to local memory, and the pair tests were half a step's time on an H200)."""
        if gkind == wp.static(SPHERE):
            if kind == wp.static(PLANE):
                A, B, ns = geo.plane_sphere(wc, pn, c3, s3[0])
                return A, B, ns, False
            if kind == wp.static(SPHERE):
                A, B, ns = geo.sphere_sphere4(wc, ws[0], c3, s3[0])
                return A, B, ns, False
            A, B, ns = geo.sphere_box(c3, s3[0], wc, wcos, wsin, ws)
            return A, B, ns, True
        if gkind == wp.static(CAPSULE):
            if kind == wp.static(PLANE):
                A, B, ns = geo.plane_capsule(wc, pn, c3, axis, s3[0], s3[1])
                return A, B, ns, False
            if kind == wp.static(SPHERE):
                A, B, ns = geo.sphere_capsule(wc, ws[0], c3, axis, s3[0], s3[1])
                return A, B, ns, False
            A, B, ns = geo.capsule_box(c3, gcs, gsn, s3[0], s3[1], wc, wcos, wsin, ws)
            return A, B, ns, True
        if kind == wp.static(PLANE):
            A, B, ns = geo.plane_box(wc, pn, c3, gcs, gsn, s3)
            return A, B, ns, False
        if kind == wp.static(SPHERE):
            A, B, ns = geo.sphere_box(wc, ws[0], c3, gcs, gsn, s3)
            return A, B, ns, False
        A, B, ns = geo.box_box(wc, wcos, wsin, ws, c3, gcs, gsn, s3)
        return A, B, ns, False

    @wp.func
    def step(qpos: vec, qvel: vec, warm: vec, ctrl: uvec, robot: wp.array2d(dtype=wp.float32),
             world: wp.array2d(dtype=wp.float32), pair: wp.array3d(dtype=wp.float32), dt: float,
             grav: wp.vec2, impratio: float, tolerance: float, ls_tolerance: float, iterations: int,
             ls_iterations: int, J: wp.array3d(dtype=wp.float32), Rw: wp.array3d(dtype=wp.float32),
             col: int, tid: int, lane: int, clocks: wp.array2d(dtype=wp.int64)):
        """One mj_step of robot tid, its constraint rows in column col of J and Rw: (qpos, qvel, warm
        start, actuator forces, deepest contact, contact overflow,
        qacc past MuJoCo's limit, then the stages: M, bias, qfrc_smooth, qfrc_constraint, qacc, the
        contact count and the contacts (dist, x, y, z, normal x, y, z, 0 per row))."""
        nw = world.shape[0]
        if wp.static(CLOCKED):
            c_step = clock()
        cons = cmat()
        # ---- kinematics: each body's origin, turn, angular rate, origin velocity and the
        # origin's acceleration at zero qacc; each dof's world axis (slide) or anchor (hinge)
        ox = bvec()
        oz = bvec()
        bc = bvec()
        bs = bvec()
        om = bvec()
        vx = bvec()
        vz = bvec()
        ax = bvec()
        az = bvec()
        th = bvec()
        dpx = vec()
        dpz = vec()
        for b in range(wp.static(NB)):
            o = wp.vec2(0.0, 0.0)
            t = float(0.0)
            w = float(0.0)
            v = wp.vec2(0.0, 0.0)
            acc = wp.vec2(0.0, 0.0)
            if wp.static(parent[b] >= 0):
                pb = wp.static(max(parent[b], 0))
                o = wp.vec2(ox[pb], oz[pb])
                t = th[pb]
                w = om[pb]
                v = wp.vec2(vx[pb], vz[pb])
                acc = wp.vec2(ax[pb], az[pb])
            d = geo.rot(wp.cos(t), wp.sin(t), wp.vec2(wp.static(bpos[b][0]), wp.static(bpos[b][1])))
            o = o + d
            v = v + w * geo.perp(d)
            acc = acc - w * w * d
            t = t + wp.static(float(np.arctan2(bsin[b], bcos[b])))
            for jj in range(wp.static(NJ)):
                if wp.static(jbody[jj] == b):
                    dof = wp.static(jdof[jj])
                    q = qpos[dof] - wp.static(jq0[jj])
                    qd = qvel[dof]
                    if wp.static(jkind[jj] == SLIDE):
                        u = geo.rot(wp.cos(t), wp.sin(t), wp.vec2(wp.static(ja0[jj]), wp.static(ja1[jj])))
                        dpx[dof] = u[0]
                        dpz[dof] = u[1]
                        disp = u * q
                        v = v + w * geo.perp(disp) + u * qd
                        acc = acc - w * w * disp + 2.0 * w * qd * geo.perp(u)
                        o = o + disp
                    else:
                        anchor = o + geo.rot(wp.cos(t), wp.sin(t),
                                             wp.vec2(wp.static(ja0[jj]), wp.static(ja1[jj])))
                        dpx[dof] = anchor[0]
                        dpz[dof] = anchor[1]
                        va = v + w * geo.perp(anchor - o)
                        aa = acc - w * w * (anchor - o)
                        t = t + wp.static(jsign[jj]) * q
                        w = w + wp.static(jsign[jj]) * qd
                        o_new = anchor - geo.rot(wp.cos(t), wp.sin(t),
                                                 wp.vec2(wp.static(ja0[jj]), wp.static(ja1[jj])))
                        v = va + w * geo.perp(o_new - anchor)
                        acc = aa - w * w * (o_new - anchor)
                        o = o_new
            ox[b] = o[0]
            oz[b] = o[1]
            th[b] = t
            bc[b] = wp.cos(t)
            bs[b] = wp.sin(t)
            om[b] = w
            vx[b] = v[0]
            vz[b] = v[1]
            ax[b] = acc[0]
            az[b] = acc[1]
        # ---- mass matrix and bias forces, from each body's centre-of-mass Jacobian
        M = mat()
        bias = vec()
        for b in range(wp.static(NB)):
            o = wp.vec2(ox[b], oz[b])
            rc = geo.rot(bc[b], bs[b], wp.vec2(wp.static(com[b][0]), wp.static(com[b][1])))
            cm = o + rc
            ac = wp.vec2(ax[b], az[b]) - om[b] * om[b] * rc - grav
            jx = vec()
            jz = vec()
            jr = vec()
            for j in range(wp.static(NV)):
                if wp.static(in_chain[b][j]):
                    if wp.static(dof_kind[j] == SLIDE):
                        jx[j] = dpx[j]
                        jz[j] = dpz[j]
                    else:
                        jx[j] = wp.static(dof_sign[j]) * (cm[1] - dpz[j])
                        jz[j] = -wp.static(dof_sign[j]) * (cm[0] - dpx[j])
                        jr[j] = wp.static(dof_sign[j])
            for i in range(wp.static(NV)):
                if wp.static(in_chain[b][i]):
                    bias[i] = bias[i] + wp.static(mass[b]) * (jx[i] * ac[0] + jz[i] * ac[1])
                    for k in range(wp.static(i + 1)):  # the lower triangle, mirrored below
                        if wp.static(in_chain[b][k]):
                            M[i, k] = M[i, k] + wp.static(mass[b]) * (jx[i] * jx[k] + jz[i] * jz[k]) \
                                + wp.static(inertia[b]) * jr[i] * jr[k]
        for i in range(wp.static(NV)):
            M[i, i] = M[i, i] + wp.static(armature[i])
            for k in range(wp.static(i)):
                M[k, i] = M[i, k]
        if wp.static(CLOCKED):
            c_near = clock()
            tick(clocks, tid, lane, wp.static(_C["kinematics"]), c_near - c_step)
        # ---- contacts and their pyramidal rows
        # The world geoms near the robot this step: those whose x range (model.Planar.world) meets
        # the robot geoms' bounding spheres. A course's obstacles lie along x and a robot spans a
        # metre of it, so the pair tests below visit a few of them, not all (the same contacts: a
        # pair left out cannot touch), in the world's order; past NEAR of them, all.
        ng = robot.shape[0]
        xlo = float(BEYOND)
        xhi = float(-BEYOND)
        for g in range(ng):
            b = int(robot[g, 1])
            gx = ox[b] + bc[b] * robot[g, 2] + bs[b] * robot[g, 4]
            xlo = wp.min(xlo, gx - robot[g, 10])
            xhi = wp.max(xhi, gx + robot[g, 10])
        nearby = nearvec()
        nnear = int(0)
        for wi in range(nw):
            if world[wi, 10] >= xlo and world[wi, 9] <= xhi:
                if nnear < wp.static(NEAR):
                    nearby[nnear] = wi
                nnear += 1
        nvisit = nnear
        if nnear > wp.static(NEAR):
            nvisit = nw
        if wp.static(CLOCKED):
            c_pairs = clock()
            tick(clocks, tid, lane, wp.static(_C["near list"]), c_pairs - c_near)
            tick(clocks, tid, lane, wp.static(_C["pair visits"]), wp.int64(ng * nvisit))
            c_narrow = wp.int64(0)
            c_rows = wp.int64(0)
            n_narrow = wp.int64(0)
        ncon = int(0)
        deepest = float(0.0)
        # The pairs, (robot geom g, the world geom at vi in the list), in one loop at run time in the
        # order of g then vi, dealt round the lanes: a robot geom's few near world geoms in rounds of
        # their own would leave most lanes idle. The robot geoms' rows are read from `robot`
        # (model.Planar.robot): unrolled, each geom's copy of the pair tests made the CUDA compile 1.4x
        # as long.
        npair = ng * nvisit
        for base in range(0, npair, wp.static(LANES)):
            pi = base + lane  # this lane's pair in this round (none past the last)
            g = wp.min(pi, npair - 1) // nvisit
            vi = pi - g * nvisit  # (past the list for a lane without a pair)
            gkind = int(robot[g, 0])
            b = int(robot[g, 1])
            gcos = robot[g, 5]
            gsin = robot[g, 6]
            grbound = robot[g, 10]
            chain = int(robot[g, 12])
            gc = wp.vec2(ox[b], oz[b]) + geo.rot(bc[b], bs[b], wp.vec2(robot[g, 2], robot[g, 4]))
            gcs = bc[b] * gcos - bs[b] * gsin
            gsn = bs[b] * gcos + bc[b] * gsin
            c3 = wp.vec3(gc[0], robot[g, 3], gc[1])
            s3 = wp.vec3(robot[g, 7], robot[g, 8], robot[g, 9])
            axis = wp.vec3(gsn, 0.0, gcs)  # the geom's local z in the world
            wi = wp.min(vi, nw - 1)
            if nnear <= wp.static(NEAR) and vi < nvisit:
                wi = nearby[vi]
            # The pair's data read on every lane, whether or not it has a geom this round: the
            # pair tests below at the loop's own level, not in a branch whose results (the
            # contact matrices) are merged with the ones before.
            bound = pair[g, wi, 10]
            kind = int(world[wi, 0])
            wc = wp.vec3(world[wi, 1], world[wi, 2], world[wi, 3])
            wcos = world[wi, 4]
            wsin = world[wi, 5]
            ws = wp.vec3(world[wi, 6], world[wi, 7], world[wi, 8])
            pn = wp.vec3(wsin, 0.0, wcos)  # a plane's normal, its local z
            margin = pair[g, wi, 9]
            near = vi < nvisit and bound >= 0.0
            if kind == wp.static(PLANE):
                if wp.dot(c3 - wc, pn) > bound:
                    near = bool(False)
            elif wp.length(c3 - wc) > bound:
                near = bool(False)
            if near and kind == wp.static(BOX):
                # The bounding spheres of a long, flat obstacle pass most robot geoms near it;
                # the box's own frame, widened by the robot geom's bounding radius and the
                # margin, passes only a pair that can touch (the same contacts, fewer narrow
                # phases: C MuJoCo's midphase does the same with bounding boxes).
                lo = geo.unrot(wcos, wsin, wp.vec2(c3[0] - wc[0], c3[2] - wc[2]))
                reach = grbound + margin
                if (wp.abs(lo[0]) > ws[0] + reach or wp.abs(lo[1]) > ws[2] + reach
                        or wp.abs(c3[1] - wc[1]) > ws[1] + reach):
                    near = bool(False)
            A = wp.mat44()
            B = wp.mat44()
            ns = int(0)
            robot_first = bool(False)  # the robot's geom is MuJoCo's geom 1 of the pair
            if wp.static(CLOCKED):
                c_in = clock()
            if near:
                A, B, ns, robot_first = collide(gkind, kind, c3, axis, gcs, gsn, s3, wc, wcos, wsin, ws, pn)
            if wp.static(CLOCKED):
                c_out = clock()
                c_narrow += c_out - c_in
                if near:
                    n_narrow += wp.int64(1)
            sgn = float(1.0)
            if robot_first:
                sgn = -1.0
            count = int(0)
            for slot in range(4):  # (unrolled: A's entries in registers)
                if slot < ns and A[slot, 0] <= margin:
                    count += 1
                    deepest = wp.min(deepest, A[slot, 0])
            dealt = deal(count, lane)
            k = ncon + dealt[0]  # this lane's first contact slot: the contacts in pair order
            for slot in range(ns):
                a = row(A, slot)
                dist = a[0]
                if dist > margin or k >= wp.static(contacts):
                    continue
                nb = row(B, slot)
                n = wp.vec3(nb[0], nb[1], nb[2])
                # The contact frame as MJX's math.make_frame builds it.
                t1 = wp.vec3(0.0, 1.0, 0.0)
                if not (n[1] > -0.5 and n[1] < 0.5):
                    t1 = wp.vec3(0.0, 0.0, 1.0)
                t1 = wp.normalize(t1 - n * wp.dot(n, t1))
                t2 = wp.cross(n, t1)
                px = a[1]
                pz = a[3]
                jx = vec()
                jz = vec()
                for j in range(wp.static(NV)):
                    if (chain >> j) & 1:
                        if wp.static(dof_kind[j] == SLIDE):
                            jx[j] = dpx[j]
                            jz[j] = dpz[j]
                        else:
                            jx[j] = wp.static(dof_sign[j]) * (pz - dpz[j])
                            jz[j] = -wp.static(dof_sign[j]) * (px - dpx[j])
                mu = pair[g, wi, 0]
                pos = dist - pair[g, wi, 8]
                kk, bb, imp = kbi(pair[g, wi, 1], pair[g, wi, 2], pair[g, wi, 3], pair[g, wi, 4],
                                  pair[g, wi, 5], pair[g, wi, 6], pair[g, wi, 7], pos, dt)
                iw = robot[g, 11]
                iw = (iw + mu * mu * iw) * 2.0 * mu * mu / impratio
                Rreg = wp.max(iw * (1.0 - imp) / imp, MINVAL)
                for e in range(4):
                    tv = t1
                    if e >= 2:
                        tv = t2
                    f = mu
                    if e % 2 == 1:
                        f = -mu
                    dirx = n[0] + f * tv[0]
                    dirz = n[2] + f * tv[2]
                    ri = 4 * k + e
                    jvel = float(0.0)
                    for j in range(wp.static(NV)):
                        val = sgn * (dirx * jx[j] + dirz * jz[j])
                        J[ri, j, col] = val
                        jvel += val * qvel[j]
                    Rw[DIAG, ri, col] = 1.0 / Rreg
                    Rw[AREF, ri, col] = -bb * jvel - kk * imp * pos
                cons[k, 0] = dist
                cons[k, 1] = a[1]
                cons[k, 2] = a[2]
                cons[k, 3] = a[3]
                cons[k, 4] = n[0]
                cons[k, 5] = n[1]
                cons[k, 6] = n[2]
                cons[k, 7] = 1.0  # this lane's (the probe writes each contact from its lane)
                k += 1
            ncon += dealt[1]
            if wp.static(CLOCKED):
                c_rows += clock() - c_out
        overflow = ncon > wp.static(contacts)  # a contact set fuller than the slots flags the robot
        ncon = wp.min(ncon, wp.static(contacts))
        if wp.static(CLOCKED):
            c_smooth = clock()
            tick(clocks, tid, lane, wp.static(_C["pair tests"]), c_smooth - c_pairs)
            tick(clocks, tid, lane, wp.static(_C["narrow phases"]), c_narrow)
            tick(clocks, tid, lane, wp.static(_C["contact rows"]), c_rows)
            wp.atomic_add(clocks, tid, wp.static(_C["narrow phase calls"]), n_narrow)  # (every lane's)
            tick(clocks, tid, lane, wp.static(_C["contacts"]), wp.int64(ncon))
        deepest = lowest(deepest)  # (also the barrier before the lanes read each other's rows)
        # ---- actuators, passive damping: the smooth force
        qfrc_smooth = vec()
        force = uvec()
        for j in range(wp.static(NV)):
            qfrc_smooth[j] = -bias[j] - wp.static(damping[j]) * qvel[j]
        for a in range(wp.static(NU)):
            dof = wp.static(adof[a])
            gear = wp.static(act[a][0])
            f = wp.static(act[a][1]) * ctrl[a] + wp.static(act[a][2]) \
                + wp.static(act[a][3]) * gear * qpos[dof] + wp.static(act[a][4]) * gear * qvel[dof]
            if wp.static(force_limited[a]):
                f = wp.clamp(f, wp.static(act[a][7]), wp.static(act[a][8]))
            force[a] = f
            qfrc_smooth[dof] = qfrc_smooth[dof] + gear * f
        qacc_smooth = cholesky_solve(M, qfrc_smooth)
        # ---- the Newton solver (MJX's solve): warm start, then iterations of line search
        trace = float(0.0)
        for j in range(wp.static(NV)):
            trace += M[j, j]
        trace = wp.max(trace, MINVAL)
        # The warm start where its cost is the lower (MJX's rule). The smooth acceleration's rows
        # first, then the warm start's, which the rows keep where it wins (most steps): its cost
        # and forces are then those of the solve's start, not found a second time.
        qacc = qacc_smooth
        ma = mul(M, qacc_smooth)
        qfrc_c, cost, gauss = constraint_at(J, Rw, col, lane, ncon, ma, qfrc_smooth, qacc_smooth, qacc_smooth)
        if ncon > 0:
            mw = mul(M, warm)
            qw, cw, gw = constraint_at(J, Rw, col, lane, ncon, mw, qfrc_smooth, warm, qacc_smooth)
            if cw < cost:
                qacc = warm
                ma = mw
                qfrc_c = qw
                cost = cw
                gauss = gw
            else:
                jaref_at(J, Rw, col, lane, ncon, qacc_smooth)
        if wp.static(CLOCKED):
            c_iteration = clock()
            tick(clocks, tid, lane, wp.static(_C["smooth and start"]), c_iteration - c_smooth)
        prev_cost = float(1e30)
        grad = ma - qfrc_smooth - qfrc_c
        it = int(0)
        while it < iterations:
            if iterations > 1:
                improvement = (prev_cost - cost) / trace
                gnorm = wp.length(grad) / trace
                if improvement < tolerance or gnorm < tolerance:
                    break
            # The direction here, once in the code (MJX finds it at the end of an iteration, for the
            # next: the same direction, and none for an iteration that ends the solve).
            if wp.static(CLOCKED):
                c_newton = clock()
            search = -newton_dir(M, J, Rw, col, lane, ncon, grad)
            if wp.static(CLOCKED):
                c_ls = clock()
                tick(clocks, tid, lane, wp.static(_C["newton direction"]), c_ls - c_newton)
                tick(clocks, tid, lane, wp.static(_C["newton iterations"]), wp.int64(1))
            # line search (MJX's _linesearch)
            smag = wp.length(search) * trace
            gtol = tolerance * ls_tolerance * smag
            mv = mul(M, search)
            g0 = gauss
            g1 = wp.dot(search, ma) - wp.dot(search, qfrc_smooth)
            g2 = 0.5 * wp.dot(search, mv)
            p0c, p0d0, p0d1 = ls_origin(J, Rw, col, lane, ncon, search, g0, g1, g2)
            rows0 = wp.max(p0c - g0, 0.0)
            rows2 = wp.max(0.5 * p0d1 - g2, 0.0)
            dmag = 2.0 * wp.sqrt(rows0 * rows2) + wp.abs(g1)
            gacc = wp.max(gtol, 8.0 * EPS * dmag)
            la = 0.0 - p0d0 / p0d1
            lc, ld0, ld1 = ls_point(la, Rw, col, lane, ncon, g0, g1, g2)
            ha = float(0.0)
            hc = p0c
            hd0 = p0d0
            hd1 = p0d1
            if not (ld0 < p0d0):
                ha = la
                hc = lc
                hd0 = ld0
                hd1 = ld1
                la = 0.0
                lc = p0c
                ld0 = p0d0
                ld1 = p0d1
            if wp.static(CLOCKED):
                c_search = clock()
                tick(clocks, tid, lane, wp.static(_C["line search start"]), c_search - c_ls)
            swap = bool(True)
            lsit = int(0)
            while lsit < ls_iterations and swap:
                if (wp.abs(ld0) < gacc and lc < p0c) or (wp.abs(hd0) < gacc and hc < p0c):
                    break
                a1 = la - ld0 / ld1
                c1, e1, f1 = ls_point(a1, Rw, col, lane, ncon, g0, g1, g2)
                a2 = ha - hd0 / hd1
                c2, e2, f2 = ls_point(a2, Rw, col, lane, ncon, g0, g1, g2)
                a3 = 0.5 * (la + ha)
                c3_, e3, f3 = ls_point(a3, Rw, col, lane, ncon, g0, g1, g2)
                sw1 = in_bracket(ld0, e1)
                if sw1:
                    la = a1
                    lc = c1
                    ld0 = e1
                    ld1 = f1
                sw2 = in_bracket(ld0, e3)
                if sw2:
                    la = a3
                    lc = c3_
                    ld0 = e3
                    ld1 = f3
                sw3 = in_bracket(ld0, e2)
                if sw3:
                    la = a2
                    lc = c2
                    ld0 = e2
                    ld1 = f2
                sw4 = in_bracket(hd0, e2) or (hd0 < 0.0 and e2 > 0.0)
                if sw4:
                    ha = a2
                    hc = c2
                    hd0 = e2
                    hd1 = f2
                sw5 = in_bracket(hd0, e3)
                if sw5:
                    ha = a3
                    hc = c3_
                    hd0 = e3
                    hd1 = f3
                sw6 = in_bracket(hd0, e1)
                if sw6:
                    ha = a1
                    hc = c1
                    hd0 = e1
                    hd1 = f1
                swap = sw1 or sw2 or sw3 or sw4 or sw5 or sw6
                # a converged candidate ends the search (the cheapest of them)
                best = float(1e30)
                ba = float(0.0)
                bc_ = float(0.0)
                bd0 = float(0.0)
                bd1 = float(0.0)
                found = bool(False)
                if wp.abs(e1) < gacc and c1 < p0c and c1 < best:
                    best = c1
                    ba = a1
                    bc_ = c1
                    bd0 = e1
                    bd1 = f1
                    found = bool(True)
                if wp.abs(e2) < gacc and c2 < p0c and c2 < best:
                    best = c2
                    ba = a2
                    bc_ = c2
                    bd0 = e2
                    bd1 = f2
                    found = bool(True)
                if wp.abs(e3) < gacc and c3_ < p0c and c3_ < best:
                    best = c3_
                    ba = a3
                    bc_ = c3_
                    bd0 = e3
                    bd1 = f3
                    found = bool(True)
                if found:
                    la = ba
                    lc = bc_
                    ld0 = bd0
                    ld1 = bd1
                    ha = ba
                    hc = bc_
                    hd0 = bd0
                    hd1 = bd1
                    swap = bool(False)
                lsit += 1
            if wp.static(CLOCKED):
                c_update = clock()
                tick(clocks, tid, lane, wp.static(_C["line search"]), c_update - c_search)
                tick(clocks, tid, lane, wp.static(_C["line search iterations"]), wp.int64(lsit))
            prev_cost = cost
            if lc < p0c or hc < p0c:  # (else the same point, and its constraint as it was)
                alpha = ha
                if lc < hc:
                    alpha = la
                qacc = qacc + search * alpha
                ma = ma + mv * alpha
                qfrc_c, cost, gauss = constraint_on(J, Rw, col, lane, ncon, alpha, ma, qfrc_smooth, qacc, qacc_smooth)
            grad = ma - qfrc_smooth - qfrc_c
            it += 1
            if wp.static(CLOCKED):
                tick(clocks, tid, lane, wp.static(_C["constraint"]), clock() - c_update)
        if wp.static(CLOCKED):
            c_euler = clock()
        # ---- Euler, damping implicit: (M + h B) qacc' = qfrc_smooth + qfrc_constraint
        Mh = M
        for j in range(wp.static(NV)):
            Mh[j, j] = Mh[j, j] + dt * wp.static(damping[j])
        qacc_e = cholesky_solve(Mh, qfrc_smooth + qfrc_c)
        bad = bool(False)
        for j in range(wp.static(NV)):
            if not (wp.abs(qacc[j]) <= MAXVAL):
                bad = bool(True)
        qvel = qvel + qacc_e * dt
        qpos = qpos + qvel * dt
        warm = qacc
        if wp.static(CLOCKED):
            c_end = clock()
            tick(clocks, tid, lane, wp.static(_C["euler"]), c_end - c_euler)
            tick(clocks, tid, lane, wp.static(_C["step"]), c_end - c_step)
            tick(clocks, tid, lane, wp.static(_C["steps"]), wp.int64(1))
        return qpos, qvel, warm, force, deepest, overflow, bad, M, bias, qfrc_smooth, qfrc_c, qacc, ncon, cons

    @wp.kernel(module="unique", enable_backward=False, module_options={"fast_math": fast_math},
               cuda_max_registers=max_registers)
    def rollout(qpos0: wp.array(dtype=wp.float32), qvel0: wp.array(dtype=wp.float32),
                warm0: wp.array(dtype=wp.float32), rates: wp.array2d(dtype=wp.float32),
                robot: wp.array2d(dtype=wp.float32), world: wp.array2d(dtype=wp.float32),
                pair: wp.array3d(dtype=wp.float32),
                opt: wp.array(dtype=wp.float32), steps_per_frame: int, frames: int, iterations: int,
                ls_iterations: int, record: int,
                qpos_out: wp.array2d(dtype=wp.float32), qvel_out: wp.array2d(dtype=wp.float32),
                warm_out: wp.array2d(dtype=wp.float32), code_out: wp.array(dtype=wp.int32),
                frames_out: wp.array3d(dtype=wp.float32), J: wp.array3d(dtype=wp.float32),
                R: wp.array3d(dtype=wp.float32), clocks: wp.array2d(dtype=wp.int64)):
        tid, lane = wp.tid()
        if wp.static(SHARED):  # the block's robots' rows in its shared memory: J and R passed are not read
            base = shared_rows()
            J = wp.array(ptr=base, shape=(wp.static(NR), wp.static(NV), wp.static(ROBOTS)), dtype=wp.float32)
            R = wp.array(ptr=base + wp.uint64(wp.static(4 * NR * NV * ROBOTS)),
                         shape=(wp.static(ROW_VECTORS), wp.static(NR), wp.static(ROBOTS)), dtype=wp.float32)
            col = tid % wp.static(ROBOTS)
        else:
            col = tid
        dt = opt[0]
        grav = wp.vec2(opt[1], opt[2])
        impratio = opt[3]
        tolerance = opt[4]
        ls_tolerance = opt[5]
        qpos = vec()
        qvel = vec()
        warm = vec()
        for j in range(wp.static(NV)):
            qpos[j] = qpos0[j]
            qvel[j] = qvel0[j]
            warm[j] = warm0[j]
        ctrl = uvec()
        for a in range(wp.static(NU)):
            c = rates[tid, a]
            if wp.static(ctrl_limited[a]):
                c = wp.clamp(c, wp.static(act[a][5]), wp.static(act[a][6]))
            ctrl[a] = c
        saturated = uint()
        code = int(0)
        for frame in range(frames):
            for sub in range(steps_per_frame):
                qpos, qvel, warm, force, deepest, overflow, bad, M, bias, qfrc_smooth, qfrc_c, qacc, ncon, cons = step(
                    qpos, qvel, warm, ctrl, robot, world, pair, dt, grav, impratio, tolerance, ls_tolerance, iterations,
                    ls_iterations, J, R, col, tid, lane, clocks)
                # ---- the guards, in their order
                if code == OK:
                    speed = float(0.0)
                    finite = not bad
                    for j in range(wp.static(NV)):
                        if not (wp.abs(qpos[j]) < 1e30 and wp.abs(qvel[j]) < 1e30):
                            finite = bool(False)
                        speed = wp.max(speed, wp.abs(qvel[j]))
                    steps_too_long = bool(False)
                    for a in range(wp.static(NU)):
                        if wp.static(force_limited[a]):
                            lo = wp.static(act[a][7])
                            hi = wp.static(act[a][8])
                            tol = wp.static(SATURATION_TOLERANCE * max(abs(act[a][7]), abs(act[a][8])))
                            if force[a] >= hi - tol or force[a] <= lo + tol:
                                saturated[a] = saturated[a] + 1
                            else:
                                saturated[a] = 0
                            if float(saturated[a]) * dt > SATURATION_SECONDS:
                                steps_too_long = bool(True)
                    if not finite or overflow:
                        code = NONFINITE
                    elif speed > MAX_SPEED:
                        code = SPEED
                    elif deepest < PENETRATION:
                        code = PENETRATED
                    elif steps_too_long:
                        code = SATURATED
            if record != 0 and lane == 0:
                for j in range(wp.static(NV)):
                    frames_out[tid, frame, j] = qpos[j]
        if lane == 0:  # every lane holds the same state
            for j in range(wp.static(NV)):
                qpos_out[tid, j] = qpos[j]
                qvel_out[tid, j] = qvel[j]
                warm_out[tid, j] = warm[j]
            code_out[tid] = code

    @wp.kernel(module="unique", enable_backward=False)
    def probe(qpos0: wp.array2d(dtype=wp.float32), qvel0: wp.array2d(dtype=wp.float32),
              warm0: wp.array2d(dtype=wp.float32), ctrl0: wp.array2d(dtype=wp.float32),
              robot: wp.array2d(dtype=wp.float32), world: wp.array2d(dtype=wp.float32),
              pair: wp.array3d(dtype=wp.float32),
              opt: wp.array(dtype=wp.float32), iterations: int, ls_iterations: int,
              m_out: wp.array3d(dtype=wp.float32), bias_out: wp.array2d(dtype=wp.float32),
              smooth_out: wp.array2d(dtype=wp.float32), constraint_out: wp.array2d(dtype=wp.float32),
              qacc_out: wp.array2d(dtype=wp.float32), qpos_out: wp.array2d(dtype=wp.float32),
              qvel_out: wp.array2d(dtype=wp.float32), ncon_out: wp.array(dtype=wp.int32),
              contact_out: wp.array3d(dtype=wp.float32), J: wp.array3d(dtype=wp.float32),
              R: wp.array3d(dtype=wp.float32), clocks: wp.array2d(dtype=wp.int64)):
        """One step of each of n states (one a thread), every stage written out, for the tests."""
        tid, lane = wp.tid()
        qpos = vec()
        qvel = vec()
        warm = vec()
        for j in range(wp.static(NV)):
            qpos[j] = qpos0[tid, j]
            qvel[j] = qvel0[tid, j]
            warm[j] = warm0[tid, j]
        ctrl = uvec()
        for a in range(wp.static(NU)):
            ctrl[a] = ctrl0[tid, a]
        qpos, qvel, warm, force, deepest, overflow, bad, M, bias, qfrc_smooth, qfrc_c, qacc, ncon, cons = step(
            qpos, qvel, warm, ctrl, robot, world, pair, opt[0], wp.vec2(opt[1], opt[2]), opt[3], opt[4], opt[5],
            iterations, ls_iterations, J, R, tid, tid, lane, clocks)
        for i in range(wp.static(NV)):
            for k in range(wp.static(NV)):
                m_out[tid, i, k] = M[i, k]
            bias_out[tid, i] = bias[i]
            smooth_out[tid, i] = qfrc_smooth[i]
            constraint_out[tid, i] = qfrc_c[i]
            qacc_out[tid, i] = qacc[i]
            qpos_out[tid, i] = qpos[i]
            qvel_out[tid, i] = qvel[i]
        ncon_out[tid] = ncon
        for c in range(ncon):
            if cons[c, 7] != 0.0:
                for k in range(7):
                    contact_out[tid, c, k] = cons[c, k]
                contact_out[tid, c, 7] = 0.0

    return Kernels(rollout, probe, lanes)
