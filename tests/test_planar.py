"""planar.py's contact functions: the chassis and the limbs against a box obstacle and the chassis on
the floor, as C MuJoCo finds them, their contact frames, and the imagination they give."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_imagine import terrain, world
from mjx_imagine.config import IMAGINED, PLANAR_PAIRS
from mjx_imagine.imagination import imagine
from mjx_imagine.physics import guards, mjx_model, planar
from mjx_imagine.terrain import Obstacle, Terrain

# Float32 against C MuJoCo's float64 on the same poses: measured 3e-7 m at most.
CONTACT_ATOL = 1e-5
# The planar mjx imagination against the float64 cpu backend, the chassis on a box (the last test):
# measured 1e-5 m over the first 10 frames and 3 mm over the second (MJX's box-box: 2.4 mm, 14 mm).
FIRST_FRAMES_ATOL = 5e-4  # m (and rad) on the chassis
SECOND_ATOL = 6e-3


@pytest.fixture(scope="module")
def ledge():
    """One wide box right under the chassis's reach, so that random poses dig into it."""
    return Terrain("rectangles", 0, 3.0, (Obstacle("box", 0.0, 0.3, (0.5, 0.3)),), name="ledge")


def _sorted(rows):
    return np.array(sorted(rows, key=lambda r: tuple(np.round(r[1:4], 4))))


def _c_contacts(model, data, geom, box):
    """C MuJoCo's contacts of a geom with the box: rows (dist, pos, normal from geom to box), sorted."""
    rows = []
    for c in data.contact[:data.ncon]:
        if {c.geom1, c.geom2} == {geom, box}:
            sign = 1.0 if c.geom1 == geom else -1.0  # orient every normal from the geom to the box
            rows.append([c.dist, *c.pos, *(sign * c.frame[:3])])
    return _sorted(rows)


def _geoms(model, data, geom, box):
    """A planar pair function's arguments, float32: the geom's and the other's pos, mat and size."""
    return [jnp.asarray(a, jnp.float32) for a in (
        data.geom_xpos[geom], data.geom_xmat[geom].reshape(3, 3), model.geom_size[geom],
        data.geom_xpos[box], data.geom_xmat[box].reshape(3, 3), model.geom_size[box])]


def _planar_contacts(dist, pos, normal):
    """The contacts a planar function reports (its filled slots), as _c_contacts's rows."""
    return _sorted([np.r_[d, p, n] for d, p, n in zip(*map(np.asarray, (dist, pos, normal))) if d <= 0])


def _check_pose(model, data, fn, pairs, seen):
    """At data's pose, a planar function's contacts for each (geom, other) pair must be C MuJoCo's;
    seen counts the poses checked by their number of contacts."""
    mujoco.mj_forward(model, data)
    for geom, other in pairs:
        want = _c_contacts(model, data, geom, other)
        if len(want) and want[:, 0].min() < 2 * guards.PENETRATION_LIMIT:
            continue  # sunk deeper than the guards let any imagined robot go
        got = _planar_contacts(*fn(*_geoms(model, data, geom, other)))
        assert len(got) == len(want), (data.qpos.copy(), geom, want, got)
        if len(want):
            np.testing.assert_allclose(got, want, atol=CONTACT_ATOL)
        seen[len(want)] += 1


def test_planar_box_box_gives_c_mujocos_contacts(ledge):
    model = world.real_world(ledge)
    data = mujoco.MjData(model)
    chassis, box = model.geom("chassis").id, model.geom("obstacle0").id
    fn = jax.jit(planar._box_box)
    rng = np.random.default_rng(0)
    seen = {0: 0, 2: 0, 4: 0}
    for _ in range(300):
        data.qpos[:] = 0.0
        data.qpos[:3] = rng.uniform(-0.8, 0.8), rng.uniform(-0.25, 0.0), rng.uniform(-np.pi, np.pi)
        _check_pose(model, data, fn, [(chassis, box)], seen)
    # Poses of every kind were checked: apart, a corner in a face (2), an edge flat on a face (4).
    assert min(seen.values()) >= 20, seen


def test_planar_capsule_box_gives_c_mujocos_contacts(ledge):
    model = world.real_world(ledge)
    data = mujoco.MjData(model)
    box = model.geom("obstacle0").id
    limbs = [model.geom(name).id for name in world.LIMBS]
    fn = jax.jit(planar._capsule_box)
    rng = np.random.default_rng(0)
    seen = {0: 0, 1: 0, 2: 0}
    for _ in range(300):
        data.qpos[:3] = rng.uniform(-0.9, 0.9), rng.uniform(-0.2, 0.3), rng.uniform(-np.pi, np.pi)
        data.qpos[3:] = rng.uniform(-np.pi, np.pi, 4)  # the limbs every way over the box's faces and corners
        _check_pose(model, data, fn, [(limb, box) for limb in limbs], seen)
    # Poses of every kind: apart, one sphere (an end in a face, a corner under the limb), two (the
    # limb along a face, or across a corner toward one), pierced limbs among them.
    assert min(seen.values()) >= 20, seen


def test_planar_plane_box_gives_c_mujocos_contacts():
    model = world.real_world(terrain.resolve("flat"))
    data = mujoco.MjData(model)
    floor = next(g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE)
    chassis = model.geom("chassis").id
    fn = jax.jit(planar._plane_box)
    rng = np.random.default_rng(0)
    seen = {0: 0, 2: 0, 4: 0}
    for _ in range(300):
        data.qpos[:3] = rng.uniform(-0.5, 0.5), rng.uniform(-0.75, -0.3), rng.uniform(-np.pi, np.pi)
        _check_pose(model, data, fn, [(floor, chassis)], seen)  # normals from the floor up to the chassis
    # Apart, one corner under the floor, and two (a tilted chassis, where MJX's keeps only one).
    assert min(seen.values()) >= 10, seen


def test_contact_frames_are_mjxs_for_normals_in_the_x_z_plane():
    mjx_model.import_mjx()
    from mujoco.mjx._src import math as mjx_math

    angle = np.random.default_rng(1).uniform(-np.pi, np.pi, 64)
    angle[:4] = 0.0, np.pi / 2, np.pi, -np.pi / 2  # the axes themselves: tangents must not flip
    n = jnp.asarray(np.stack([np.sin(angle), np.zeros_like(angle), np.cos(angle)], -1), jnp.float32)
    frame = np.asarray(planar._frame(n))
    np.testing.assert_allclose(frame, np.asarray(jax.vmap(mjx_math.make_frame)(n)), atol=1e-6)
    # rows: the normal, then two tangents; orthonormal and right-handed, as C MuJoCo's contact frames
    np.testing.assert_allclose(frame @ frame.transpose(0, 2, 1), np.broadcast_to(np.eye(3), frame.shape), atol=1e-6)
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, atol=1e-6)


@pytest.mark.slow  # MJX's behaviour, not ours (15-25 s of compiles): why planar.py exists
def test_mjx_box_box_repeats_a_corner(ledge):
    # Why planar exists: MJX fills its 4 slots from a corner's 2 points, so the corner counts twice.
    mjx_model.import_mjx()
    from mujoco.mjx._src import collision_convex, mesh
    from mujoco.mjx._src.collision_types import GeomInfo

    model = world.real_world(ledge)
    data = mujoco.MjData(model)
    data.qpos[:3] = 0.2, -0.03, 0.3  # one corner of the chassis 5 cm into the top face
    mujoco.mj_forward(model, data)
    chassis, box = model.geom("chassis").id, model.geom("obstacle0").id
    assert len(_c_contacts(model, data, chassis, box)) == 2
    args = _geoms(model, data, chassis, box)
    # As MJX's collider calls it: box infos built for a batch of pairs (here one), then vmapped.
    infos = [mesh.box(GeomInfo(*(a[None] for a in args[k:k + 3]))) for k in (0, 3)]
    axes = [jax.tree_util.tree_map(lambda _: None, i).replace(pos=0, mat=0, size=0, face=0, vert=0)
            for i in infos]
    theirs, _, _ = jax.vmap(collision_convex._box_box, in_axes=axes)(*infos)
    ours, _, _ = planar._box_box(*args)
    assert int((np.asarray(theirs) < 0).sum()) == 4 and int((np.asarray(ours) < 0).sum()) == 2


def test_mjx_plane_box_keeps_one_corner():
    # Why plane_box exists: MJX keeps the corners within 1 mm of the deepest, so a chassis tilted on
    # the floor rests on one corner where C MuJoCo (and planar) give it two.
    mjx = mjx_model.import_mjx()
    from mujoco.mjx._src import collision_driver
    from mujoco.mjx._src.types import GeomType

    model = world.real_world(terrain.resolve("flat"))
    data = mujoco.MjData(model)
    data.qpos[1:3] = -0.67, 0.05  # tilted 0.05 rad, both bottom corners 7 and 32 mm under the floor
    mujoco.mj_forward(model, data)
    floor = next(g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE)
    chassis = model.geom("chassis").id
    assert len(_c_contacts(model, data, floor, chassis)) == 4
    mx, dx = mjx.put_model(model), mjx.put_data(model, data)
    key, group = next((k, c) for k, c in collision_driver._contact_groups(mx, dx).items()
                      if tuple(k.types) == (GeomType.PLANE, GeomType.BOX))
    assert group.geom.tolist() == [[floor, chassis]]
    theirs, _, _ = collision_driver._COLLISION_FUNC[key.types](mx, dx, key, group.geom)
    ours, _, _ = planar.plane_box(mx, dx, key, group.geom)
    assert int((np.asarray(theirs) < 0).sum()) == 2 and int((np.asarray(ours) < 0).sum()) == 4


def test_planar_imagination_agrees_with_cpu(ledge):
    # The chassis lying on the box, legs up: every move it makes rubs or knocks the chassis on it.
    model = world.real_world(ledge)
    data = mujoco.MjData(model)
    data.qpos[1] = -0.048  # chassis bottom 2 mm above the box's top
    data.qpos[[3, 5]] = np.pi  # both hips turned over: the legs point up
    mujoco.mj_forward(model, data)
    s = world.capture(data)
    rates = np.random.default_rng(0).uniform(-6, 6, (16, 4))
    # Both backends at C MuJoCo's solver effort, so that only the contacts differ.
    physics = dataclasses.replace(IMAGINED, mjx_solver=())
    assert physics.planar == PLANAR_PAIRS
    m = imagine.Imagination(ledge, physics, backend="mjx").imagine(s, rates, record=True)
    c = imagine.Imagination(ledge, physics, backend="cpu").imagine(s, rates, record=True)
    assert not m.flagged.any()
    np.testing.assert_allclose(m.frames[:, :10, :3], c.frames[:, :10, :3], atol=FIRST_FRAMES_ATOL)
    np.testing.assert_allclose(m.frames[:, :, :3], c.frames[:, :, :3], atol=SECOND_ATOL)
