import mujoco
import numpy as np

from mjx_imagine import world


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
    real = world.real_world(flat, world.Physics(gravity=4.0, friction=0.5, viscosity=0.1))
    assert real.opt.gravity[2] == -4.0 and real.opt.viscosity == 0.1
    assert np.all(real.geom_friction[:, 0] == 0.5)
    mx = world.put_model(world.imagination_model(flat, world.Physics(gravity=7.0)))
    assert float(mx.opt.gravity[2]) == -7.0


def test_settled_start_is_at_rest(flat):
    d = world.start(world.real_world(flat))
    assert np.abs(d.qvel).max() < 1e-2
    assert d.ncon >= 2  # standing on its feet
