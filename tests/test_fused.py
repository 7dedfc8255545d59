"""The fused backend against C MuJoCo, stage by stage, on Warp's CPU device: the model check, mass
matrix and bias forces, contacts, constraint forces, one step, one second, the guards and a planning
cycle. Float32 against float64: each tolerance below is the measured error with room, and says so."""

import mujoco
import numpy as np
import pytest

pytest.importorskip("warp")

from mjx_imagine import terrain, world  # noqa: E402
from mjx_imagine.config import IMAGINED  # noqa: E402
from mjx_imagine.errors import InputError  # noqa: E402
from mjx_imagine.imagination.imagine import Imagination  # noqa: E402
from mjx_imagine.physics.fused import kernel as fkernel  # noqa: E402
from mjx_imagine.physics.fused import model as fmodel  # noqa: E402

KINDS = ("flat", "rectangles", "spheres", "staircase", "alternator")
# Mass matrix and bias forces: float32 rounding, measured 4e-8 and 8e-8 relative to their largest entry.
SMOOTH_RTOL = 1e-6
CONTACT_ATOL = 2e-5  # m: contact depths and positions, measured 3e-6
# The constraint force and qacc after 50 Newton iterations, relative to the largest entry (+1):
# measured 1.2e-3 and 1.6e-2 on stiff contacts (float32 Newton steps on a float64 optimum).
FORCE_RTOL = 5e-3
QACC_RTOL = 5e-2
# One step's qpos and qvel (the qacc error above times the 5 ms step): measured 7e-6 and 1.4e-3.
QPOS_RTOL, QVEL_RTOL = 5e-5, 5e-3


@pytest.fixture(scope="module")
def rectangles():
    return terrain.resolve("rectangles")


def _poses(model, t, n, seed=0):
    """n states of the robot among the course's obstacles: set down at random x, then moved for a
    random number of steps with random rates (each a (qpos, qvel, warm start, ctrl))."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        if i % 8 == 0:
            x = float(rng.uniform(0.5, t.length - 1))
            d = world.start(model, x=x, lift=world.drop_lift(t, x))
        d.ctrl[:] = rng.uniform(-6, 6, model.nu)
        for _ in range(int(rng.integers(0, 150))):
            mujoco.mj_step(model, d)
        out.append((d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy(), d.ctrl.copy()))
    return out


def _probe(planar, kernels, states, iterations=50):
    import warp as wp

    n, nv = len(states), planar.nv
    arr = lambda a: wp.array(np.ascontiguousarray(a, np.float32), device="cpu")  # noqa: E731
    names = ("m", "bias", "smooth", "constraint", "qacc", "qpos", "qvel")
    outs = [wp.zeros((n, nv, nv) if k == "m" else (n, nv), dtype=wp.float32, device="cpu") for k in names]
    outs += [wp.zeros(n, dtype=wp.int32, device="cpu"), wp.zeros((n, fkernel.CONTACTS, 8), dtype=wp.float32, device="cpu"),
             *(wp.zeros(shape, dtype=wp.float32, device="cpu") for shape in fkernel.scratch_shapes(n, nv)),
             wp.zeros((1, len(fkernel.CLOCKS)), dtype=wp.int64, device="cpu")]
    fkernel.launch(kernels.probe, kernels.lanes, n, wp.get_device("cpu"), inputs=[
        *(arr([s[i] for s in states]) for i in range(4)), arr(planar.robot), arr(planar.world), arr(planar.pair),
        arr(fkernel.options(planar)), iterations, iterations], outputs=outs)
    return dict(zip(names + ("ncon", "contacts"), (o.numpy() for o in outs[:-3])))


@pytest.fixture(scope="module")
def stages(rectangles):
    """One step of 48 poses among the rectangles, fused and C MuJoCo, the solvers run to convergence
    (50 iterations each) so that both reach the same optimum."""
    model = world.imagination_model(rectangles, IMAGINED)
    model.opt.iterations = model.opt.ls_iterations = 50
    planar = fmodel.read(model)
    states = _poses(model, rectangles, 48)
    return model, states, _probe(planar, fkernel.build(planar), states)


def _c(model, state):
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:], d.qacc_warmstart[:], d.ctrl[:] = state
    mujoco.mj_forward(model, d)
    return d


def _rel(got, want):
    return np.abs(got - want).max() / (1.0 + np.abs(want).max())


def test_mass_matrix_and_bias_forces_are_c_mujocos(stages):
    model, states, out = stages
    for i, s in enumerate(states):
        d = _c(model, s)
        full = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, d, full)
        assert _rel(out["m"][i], full) < SMOOTH_RTOL
        assert _rel(out["bias"][i], d.qfrc_bias) < SMOOTH_RTOL
        assert _rel(out["smooth"][i], d.qfrc_smooth) < SMOOTH_RTOL


def _contacts_are_c_mujocos(model, states, out):
    touching = 0
    for i, s in enumerate(states):
        d = _c(model, s)
        want = sorted((c.dist, *c.pos) for c in d.contact[:d.ncon])
        got = sorted(tuple(row[:4]) for row in out["contacts"][i][:out["ncon"][i]])
        assert len(got) == len(want), (i, want, got)
        if want:
            np.testing.assert_allclose(got, want, atol=CONTACT_ATOL)
        touching += len(want) > 0
    assert touching > len(states) // 2  # the poses do touch the obstacles and the floor


def test_contacts_are_c_mujocos(stages):
    _contacts_are_c_mujocos(*stages)


def test_robot_geoms_are_read_at_run_time(rectangles, stages):
    """A robot with fatter shins (their bodies' inertia kept) shares the kernel, its geoms being
    rows it reads rather than code, and finds C MuJoCo's contacts with them."""
    spec = world.build_spec(rectangles, IMAGINED)
    before = spec.compile()
    for name in ("front_L2", "rear_L2"):
        body, i = spec.body(name), before.body(name).id
        body.explicitinertial = True
        body.mass, body.ipos, body.iquat = before.body_mass[i], before.body_ipos[i], before.body_iquat[i]
        body.inertia = before.body_inertia[i]
        spec.geom(name).size = spec.geom(name).size * [2, 1, 1]
    model = spec.compile()
    planar, states = fmodel.read(model), _poses(model, rectangles, 16, seed=1)
    assert fkernel.build(planar) is fkernel.build(fmodel.read(stages[0]))
    _contacts_are_c_mujocos(model, states, _probe(planar, fkernel.build(planar), states))


def test_constraint_forces_and_one_step_are_c_mujocos(stages):
    model, states, out = stages
    for i, s in enumerate(states):
        d = _c(model, s)
        assert _rel(out["constraint"][i], d.qfrc_constraint) < FORCE_RTOL
        assert _rel(out["qacc"][i], d.qacc) < QACC_RTOL
        mujoco.mj_step(model, d)
        assert _rel(out["qpos"][i], d.qpos) < QPOS_RTOL
        assert _rel(out["qvel"][i], d.qvel) < QVEL_RTOL


def test_lanes_sharing_a_robot_take_one_lanes_step(stages):
    """Four threads a robot (its pair tests and constraint rows dealt round them; on Warp's CPU
    device they talk through tiles, on a GPU through the same dealing with warp shuffles) find the
    same contacts in the same order, the same smooth stages bit for bit, and one lane's forces and
    step up to float32 rounding (their sums add the rows in another order; measured 5e-6). The same
    kernel lists one world geom near the robot at most (the floor), so that a pose near an obstacle
    takes the pair tests' other path, over every world geom: the contacts agree either way."""
    model, states, one = stages
    planar = fmodel.read(model)
    four = _probe(planar, fkernel.build(planar, lanes=4, near=1), states)
    np.testing.assert_array_equal(four["ncon"], one["ncon"])
    for key in ("m", "bias", "smooth", "contacts"):
        np.testing.assert_array_equal(four[key], one[key])
    for i in range(len(states)):
        for key in ("constraint", "qacc", "qpos", "qvel"):
            assert _rel(four[key][i], one[key][i]) < 1e-4, (i, key)


def _front_leg_only():
    """The tumblebot on flat without its rear leg: five dofs, every stage of the kernel, half the
    compile."""
    spec = world.build_spec(terrain.resolve("flat"), IMAGINED)
    spec.delete(spec.body("rear_L1"))
    for a in [a for a in spec.actuators if a.name.startswith("rear")]:
        spec.delete(a)
    return spec.compile()


def test_the_gpu_lanes_compile_for_a_cuda_card(tmp_path):
    """The lanes' GPU path (their warp shuffles, native CUDA) runs only on a GPU: Warp's NVRTC, which
    its wheel carries, compiles it here for an H100 (sm_90), so that a broken collective fails on a
    CPU machine too."""
    import warp as wp

    planar = fmodel.read(_front_leg_only())
    assert planar.nv == 5
    kernels = fkernel.build(planar, lanes=8, cuda=True, fast_math=True)
    kernels.rollout.module.options["optimization_level"] = 3  # NVRTC's default (conftest sets Warp's CPU one)
    wp.compile_aot_module(kernels.rollout.module, arch=90, module_dir=str(tmp_path))
    built = [f for f in tmp_path.rglob("*") if f.is_file() and f.suffix in (".cubin", ".ptx")]
    assert built and all(f.stat().st_size > 0 for f in built)


def test_a_shared_build_refuses_blocks_whose_rows_overfill_shared_memory():
    """A shared build keeps a block's robots' rows in its shared memory: a block of one-lane robots
    too many for SHARED_BYTES is refused before any code is generated; on Warp's CPU device (no
    shared memory) the option is the plain build."""
    planar = fmodel.read(_front_leg_only())
    per_robot = fkernel.shared_bytes(planar.nv, 1)
    too_many = fkernel.SHARED_BYTES // per_robot + 1
    with pytest.raises(ValueError, match="shared memory"):
        fkernel.build(planar, lanes=1, cuda=True, shared=True, block_dim=too_many)
    assert fkernel.build(planar, shared=True, block_dim=too_many) is fkernel.build(planar)


def test_the_clocks_build_changes_no_result_and_counts_a_seconds_work():
    """Fused.profile runs the clocks build of the kernel (benchmarks/fused_profile.py): the same
    second bit for bit, and its counts: each robot's 200 steps, the pair tests it visits (its geoms
    against the floor, flat's one world geom), no more narrow phases than visits, the contacts and
    the Newton iterations of its steps on the floor; and the cycles (here the CPU's time-stamp
    counter): the stages' within the step's, the narrow phases' and contact rows' within the pair
    tests'."""
    from mjx_imagine.imagination.fused import Fused

    model = _front_leg_only()
    fused = Fused(model)
    t = terrain.resolve("flat")
    state = world.capture(world.start(model, x=0.0, lift=world.drop_lift(t, 0.0)))
    rates = np.random.default_rng(2).uniform(-6, 6, (6, model.nu))
    qpos, *_ = fused.run(state, rates, steps_per_frame=4)
    clocked, clocks = fused.profile(state, rates, steps_per_frame=4)
    np.testing.assert_array_equal(clocked, qpos)
    count = dict(zip(fkernel.CLOCKS, clocks.T))
    assert (count["steps"] == 200).all()
    assert (count["pair visits"] == 200 * len(fused.planar.robot)).all()
    assert (count["narrow phase calls"] <= count["pair visits"]).all()
    assert (count["contacts"] > 200).all() and (count["newton iterations"] > 100).all()
    stages = ("kinematics", "near list", "pair tests", "smooth and start", "newton direction",
              "line search start", "line search", "constraint", "euler")
    assert (count["step"] > 0).all()
    assert (sum(count[s] for s in stages) <= count["step"]).all()
    assert (count["narrow phases"] + count["contact rows"] <= count["pair tests"]).all()


@pytest.mark.parametrize("kind", KINDS)
def test_one_second_ranks_as_the_cpu_backend(kind):
    """The ranking protocol of benchmarks/warp_throughput.py --check: 128 candidates from the settled
    start and from a start among the obstacles; measured Spearman >= 0.99999, no regret, and the
    largest |dx| difference 9 mm (staircase), the mean 0.05 mm or less."""
    from scipy.stats import spearmanr

    t = terrain.resolve(kind)
    fused, cpu = Imagination(t, backend="fused"), Imagination(t, backend="cpu")
    rates = np.random.default_rng(1).uniform(-6, 6, (128, 4))
    try:
        for x in (0.0, 2.5):
            state = world.capture(world.start(cpu.model, x=x, lift=world.drop_lift(t, x)))
            a, b = fused.imagine(state, rates), cpu.imagine(state, rates)
            np.testing.assert_array_equal(a.flagged, b.flagged)
            ok = ~a.flagged
            assert spearmanr(a.dx[ok], b.dx[ok])[0] > 0.999
            assert np.abs(a.dx[ok] - b.dx[ok]).max() < 0.02
            assert np.abs(a.dx[ok] - b.dx[ok]).mean() < 1e-3
            assert b.fitness.max() - b.fitness[np.argmax(a.fitness)] < 1e-3  # the pick's regret
    finally:
        cpu.close()


def test_the_predicted_end_state_is_the_fused_rollouts_own():
    """Planning while moving starts move k+1 from the winner's end on the imagination that ranked
    it: the fused backend's end_state is its own rollout's, close to C MuJoCo's."""
    t = terrain.resolve("spheres")
    fused, cpu = Imagination(t, backend="fused"), Imagination(t, backend="cpu")
    state = world.capture(world.start(cpu.model))
    rates = np.array([3.0, -2.0, 4.0, 1.0])
    end = fused.end_state(state, rates)
    ranked = fused.imagine(state, rates[None])
    np.testing.assert_allclose(end.qpos[:3] + fused.offset, ranked.final[0], atol=1e-6)
    want = cpu.end_state(state, rates)
    cpu.close()
    np.testing.assert_allclose(end.qpos, want.qpos, atol=2e-3)
    assert end.time == pytest.approx(want.time)


def test_saturation_flags_as_on_the_cpu_backend():
    """Weak motors pinned at their force limit for more than half a second: both backends flag the
    same candidates (the guards' saturation rule), the fused one by its in-kernel counter."""
    t = terrain.resolve("flat")
    fused, cpu = Imagination(t, backend="fused"), Imagination(t, backend="cpu")
    for im in (fused, cpu):
        im.model.actuator_forcerange[:] = [-3.0, 3.0]
    fused.fused.refresh(fused.model)  # the force range is in the kernel's code: a new kernel
    rates = np.random.default_rng(2).uniform(-6, 6, (32, 4))
    state = world.capture(world.start(cpu.model))
    a, b = fused.imagine(state, rates), cpu.imagine(state, rates)
    cpu.close()
    assert b.flagged.sum() > 4  # weak enough that some motors stall
    np.testing.assert_array_equal(a.flagged, b.flagged)


def test_planning_cycle_picks_as_the_cpu_backend_as_one_program_too():
    """The host loop (Warp's CPU device) and the one jitted program of g launches through
    jax_kernel (a GPU's path, run here on the CPU) find the cpu backend's fittest."""
    import jax

    from mjx_imagine.planning.cycle import plan_cycle, plan_cycle_fused, seed_arrays

    t = terrain.resolve("spheres")
    fused, cpu = Imagination(t, backend="fused"), Imagination(t, backend="cpu")
    state = world.capture(world.start(cpu.model))
    a = plan_cycle(fused, state, jax.random.key(0), "de", 3, 32)
    b = plan_cycle(cpu, state, jax.random.key(0), "de", 3, 32)
    cpu.close()
    seeds, mask = seed_arrays(None, 32)
    rates, fitness, history, *_ = plan_cycle_fused(
        fused.fused.population, fused.fused.arguments(state), jax.random.key(0), seeds, mask, "de", 3, 32,
        fused.steps_per_frame)
    assert a.history.shape == history.shape == (3,)
    for found in (a.rates, np.asarray(rates)):
        np.testing.assert_allclose(found, b.rates, atol=1e-5)  # the same fittest found
    assert abs(a.fitness - b.fitness) < 1e-3 and abs(float(fitness) - b.fitness) < 1e-3


def _spec_model(xml_edit):
    spec = world.build_spec(terrain.resolve("flat"), IMAGINED)
    xml_edit(spec)
    return spec.compile()


def _tail(spec, links: int = 19):
    """A tail of `links` hinged links on the chassis: 26 dofs with the tumblebot's 7."""
    body = spec.body("chassis")
    for i in range(links):
        body = body.add_body(name=f"tail{i}", pos=[-0.05, 0, 0])
        body.add_joint(name=f"tail{i}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01, 0, 0], contype=0, conaffinity=0)


@pytest.mark.parametrize("edit, words", [
    (_tail, "26 dofs: the fused kernel takes 24 at most"),
    (lambda s: setattr(s.option, "cone", mujoco.mjtCone.mjCONE_ELLIPTIC), "pyramidal friction cone only"),
    (lambda s: setattr(s.option, "integrator", mujoco.mjtIntegrator.mjINT_RK4), "Euler only"),
    (lambda s: setattr(s.option, "viscosity", 0.5), "fluid forces"),
    (lambda s: setattr(s.joint("front_knee"), "axis", [1, 0, 0]), "joint front_knee turns out of the x-z plane"),
    (lambda s: setattr(s.joint("front_knee"), "type", mujoco.mjtJoint.mjJNT_BALL), "ball or free joint"),
    (lambda s: setattr(s.geom("chassis"), "type", mujoco.mjtGeom.mjGEOM_CYLINDER), "geom chassis is a cylinder"),
    (lambda s: [s.delete(a) for a in list(s.actuators)], "no actuators"),
    (lambda s: setattr(s.geom("front_L2"), "conaffinity", 1), "self-collision"),
])
def test_a_model_outside_the_subset_is_refused_in_one_line(edit, words):
    with pytest.raises(fmodel.NotPlanar) as e:
        fmodel.read(_spec_model(edit))
    assert words in str(e.value) and "\n" not in str(e.value)


def test_the_backend_refuses_a_model_outside_the_subset_as_input_error():
    from mjx_imagine.config import Physics

    with pytest.raises(InputError, match="fused backend cannot run this model: .*pyramidal"):
        Imagination(terrain.resolve("flat"), Physics(cone="elliptic"), backend="fused")
