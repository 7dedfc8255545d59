"""The worlds (world.py): the robot and its start in the real world and the imagination's model, the
knobs and the contact caps reaching them, the chassis colliders and MJX's solver effort."""

import mujoco
import numpy as np
import pytest

from mjx_imagine import world
from mjx_imagine.config import CHASSIS_COLLIDERS, IMAGINED, Physics, describe
from mjx_imagine.physics import mjx_model


def test_masses_actuators_joints_gravity(flat):
    m = world.real_world(flat)
    assert m.body("chassis").mass[0] == 5.0
    for limb in world.LIMBS:
        assert m.body(limb).mass[0] == 0.5
    assert m.nu == 4
    assert [m.actuator(i).name for i in range(m.nu)] == list(world.MOTORS)
    np.testing.assert_array_equal(m.actuator_ctrlrange, [[-6, 6]] * 4)
    assert np.all(m.actuator_forcelimited) and np.all(np.isfinite(m.actuator_forcerange))
    assert np.all(m.actuator_forcerange[:, 1] > 0)
    J = mujoco.mjtJoint
    kinds = [(m.joint(i).name, m.jnt_type[i]) for i in range(m.njnt)]
    assert kinds[:3] == [("root_x", J.mjJNT_SLIDE), ("root_z", J.mjJNT_SLIDE), ("root_pitch", J.mjJNT_HINGE)]
    np.testing.assert_array_equal(m.jnt_axis[:3], [[1, 0, 0], [0, 0, 1], [0, 1, 0]])
    assert all(t == J.mjJNT_HINGE for _, t in kinds[3:]) and np.all(m.jnt_axis[3:] == [0, 1, 0])
    np.testing.assert_array_equal(m.opt.gravity, [0, 0, -9])


def test_robot_never_touches_itself_and_finish_line_is_not_solid(flat):
    m = world.real_world(flat)
    finish = m.geom("finish")
    assert finish.contype[0] == 0 and finish.conaffinity[0] == 0
    robot = [m.geom(n) for n in ("chassis",) + world.LIMBS]
    for a in robot:
        for b in robot:
            assert not (a.contype[0] & b.conaffinity[0])


def test_knobs_reach_both_worlds(flat):
    real = world.real_world(flat, Physics(gravity=4.0, friction=0.5, viscosity=0.1))
    assert real.opt.gravity[2] == -4.0 and real.opt.viscosity == 0.1
    assert np.all(real.geom_friction[:, 0] == 0.5)
    mx = mjx_model.put_model(world.imagination_model(flat, Physics(gravity=7.0)))
    assert float(mx.opt.gravity[2]) == -7.0


def test_settled_start_is_at_rest(flat):
    d = world.start(world.real_world(flat))
    assert np.abs(d.qvel).max() < 1e-2
    assert d.ncon >= 2  # standing on its feet


def test_contact_caps_reach_the_mjx_model_and_bound_its_contacts():
    from mjx_imagine import terrain
    from mjx_imagine.imagination import window

    rect = terrain.resolve("rectangles")
    slotted = window.slot_terrain(rect, window.slots_for(rect))
    mjx = mjx_model.import_mjx()
    uncapped = Physics(iterations=4, ls_iterations=4)
    plain = world.imagination_model(slotted, uncapped)
    assert plain.nnumeric == 0
    capped = world.imagination_model(slotted, IMAGINED)
    assert IMAGINED.max_contact_points >= 1 and IMAGINED.max_geom_pairs >= 1
    assert capped.numeric("max_contact_points").data[0] == IMAGINED.max_contact_points
    assert capped.numeric("max_geom_pairs").data[0] == IMAGINED.max_geom_pairs
    # The solver sees at most max_contact_points contacts instead of every potential one.
    n_plain = mjx_model.contact(mjx.make_data(mjx.put_model(plain))).dist.shape[0]
    n_capped = mjx_model.contact(mjx.make_data(mjx.put_model(capped))).dist.shape[0]
    assert n_capped == IMAGINED.max_contact_points < n_plain
    # C MuJoCo ignores the caps: the real engine steps the capped model exactly as the plain one.
    a, b = world.start(plain), world.start(capped)
    np.testing.assert_array_equal(a.qpos, b.qpos)


def test_capsule_chassis_keeps_the_box_inertia_and_rests_at_the_box_height(flat):
    """Upside down on the floor (legs in the air), the chassis lies on its collider: a capsule as high
    as the box and as long, so both come to rest with the chassis centre one half-height up."""
    heights = {}
    for chassis in CHASSIS_COLLIDERS:
        m = world.real_world(flat, Physics(timestep=0.0025, chassis=chassis))
        assert m.body("chassis").mass[0] == 5.0
        np.testing.assert_allclose(m.body("chassis").inertia, [1 / 30, 0.120833, 0.120833], rtol=1e-4)
        d = mujoco.MjData(m)
        d.qpos[1], d.qpos[2] = 0.1 - m.body("chassis").pos[2] + 0.05, np.pi  # 5 cm above the floor
        for _ in range(800):
            mujoco.mj_step(m, d)
        touching = {m.geom(d.contact.geom[i][j]).name for i in range(d.ncon) for j in range(2)}
        assert touching >= {"floor", "chassis" if chassis == "box" else "chassis_collider"}
        heights[chassis] = d.xpos[m.body("chassis").id][2]
    assert heights["box"] == pytest.approx(0.1, abs=2e-3)
    assert heights["capsule"] == pytest.approx(heights["box"], abs=1e-3)


def test_mjx_solver_effort_reaches_the_mjx_model_only(flat):
    """Physics.mjx_solver sets MJX's solver iterations; C MuJoCo (the cpu backend) keeps its own."""
    p = Physics(iterations=4, ls_iterations=4, mjx_solver=(3, 1))
    m = world.imagination_model(flat, p)
    assert (m.opt.iterations, m.opt.ls_iterations) == (4, 4)
    mx = mjx_model.put_model(m, p)
    assert (mx.opt.iterations, mx.opt.ls_iterations) == (3, 1)
    assert p.on_mjx == Physics(iterations=3, ls_iterations=1)
    plain = Physics(iterations=4, ls_iterations=4)
    same = mjx_model.put_model(world.imagination_model(flat, plain), plain)
    assert (same.opt.iterations, same.opt.ls_iterations) == (4, 4)
    assert describe(p)["mjx_solver"] == [3, 1] and "mjx_solver" not in describe(Physics())
