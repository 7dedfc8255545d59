"""pairs.step: MJX's step with a cap per pair of geom types. Without pair caps it is mjx.step bit for
bit; with them, the contacts the solver sees are those of an imagination that culls nothing."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import primitives

from mjx_imagine import terrain, world
from mjx_imagine.config import IMAGINED, PLANAR_PAIRS, Physics, describe
from mjx_imagine.imagination import window as windowing
from mjx_imagine.physics import linalg, mjx_model, pairs

CAPS = (("box-box", 4), ("capsule-box", 8))
# MJX's one cap, functions and Cholesky
PLAIN = dataclasses.replace(IMAGINED, pair_caps=(), planar=(), unrolled=())
TOUCHING = 0.01  # m: a contact this close can act within a step or two
STEPS = 40


@pytest.fixture(scope="module")
def course():
    return terrain.generate("rectangles", 4, length=12.0, count=30)


def slotted(course, physics, x):
    """The windowed imagination's MjModel with the window centred on x."""
    model = world.imagination_model(windowing.slot_terrain(course, windowing.slots_for(course)), physics)
    for name, value in windowing.Window(course, model).fields(x).items():
        getattr(model, name)[:] = value
    return model


@pytest.fixture(scope="module")
def states(course):
    """(qpos, qvel) of robots tumbling among the boxes in the real world: 3 drops x 8 random seconds."""
    model = world.real_world(course)
    rng = np.random.default_rng(1)
    qpos, qvel = [], []
    for x in (2.0, 4.0, 6.0):
        data = world.start(model, x, world.drop_lift(course, x) + 0.3)
        for _ in range(8):
            data.ctrl[:] = rng.uniform(-6, 6, 4)
            for k in range(round(1.0 / model.opt.timestep)):
                mujoco.mj_step(model, data)
                if k % 50 == 0:
                    qpos.append(data.qpos.copy())
                    qvel.append(data.qvel.copy())
    return np.array(qpos), np.array(qvel)


def batch(mx, qpos, qvel):
    mjx = mjx_model.import_mjx()
    d = mjx.make_data(mx)
    return jax.vmap(lambda q, v: d.replace(qpos=q, qvel=v))(
        jnp.asarray(qpos, d.qpos.dtype), jnp.asarray(qvel, d.qvel.dtype))


@pytest.mark.slow  # 45 s of compiles on 2 cores
def test_without_pair_caps_it_is_mjx_step(course, states):
    mjx = mjx_model.import_mjx()
    mx = mjx.put_model(slotted(course, PLAIN, 4.0))
    d = batch(mx, *(s[::8] for s in states))

    def run(step):
        def body(d, _):
            return step(mx, d), None
        return jax.jit(jax.vmap(lambda d: jax.lax.scan(body, d, None, length=STEPS)[0]))(d)

    ours = run(lambda m, d: pairs.step(m, d, PLAIN.step_options))
    theirs = run(mjx.step)
    np.testing.assert_array_equal(np.asarray(ours.qpos), np.asarray(theirs.qpos))
    np.testing.assert_array_equal(np.asarray(ours.qvel), np.asarray(theirs.qvel))


@pytest.mark.slow  # 3 compiles of a step (100 s on 2 cores); the traced tests below check the rewrite's kinds
def test_unrolled_is_mjx_step_rewritten(course, states):
    """The knob changes only the linear algebra: with the imagination's kinds written out, pairs.step
    is mjx.step rewritten by linalg.unrolled, bit for bit, and within float32 rounding of MJX's own
    after one step."""
    mjx = mjx_model.import_mjx()
    kinds = IMAGINED.unrolled
    physics = dataclasses.replace(PLAIN, unrolled=kinds)
    mx = mjx.put_model(slotted(course, physics, 4.0))
    d = batch(mx, *(s[::8] for s in states))
    ours = jax.jit(jax.vmap(lambda d: pairs.step(mx, d, physics.step_options)))(d)
    theirs = jax.jit(jax.vmap(linalg.unrolled(lambda d: mjx.step(mx, d), kinds)))(d)
    library = jax.jit(jax.vmap(lambda d: mjx.step(mx, d)))(d)
    np.testing.assert_array_equal(np.asarray(ours.qvel), np.asarray(theirs.qvel))
    assert not np.array_equal(np.asarray(ours.qacc), np.asarray(library.qacc))  # it is not jax's code
    np.testing.assert_allclose(np.asarray(ours.qvel), np.asarray(library.qvel), rtol=1e-4, atol=1e-4)


def traced(kinds):
    """The primitives of pairs.step on a small course with `kinds` written out (traced, not compiled)."""
    mjx = mjx_model.import_mjx()
    t = terrain.generate("rectangles", 0, length=3.0, count=3)
    physics = dataclasses.replace(PLAIN, unrolled=kinds)
    mx = mjx.put_model(world.imagination_model(t, physics))
    return primitives(lambda d: pairs.step(mx, d, physics.step_options), mjx.make_data(mx))


@pytest.fixture(scope="module")
def library():
    counts = traced(())  # PLAIN's: mjx.step's own (test_without_pair_caps_it_is_mjx_step)
    assert counts["cholesky"] and counts["triangular_solve"] and counts["dot_general"]
    return counts


@pytest.mark.parametrize("kinds", [("cholesky",), ("dot",), ("cholesky", "dot")])
def test_unrolled_writes_out_the_kinds_the_model_names(library, kinds):
    """pairs.step keeps the library primitives of the kinds not named and none of those named, but
    dot products too large to write out."""
    ours = traced(kinds)
    assert (ours["cholesky"] + ours["triangular_solve"] == 0) == ("cholesky" in kinds)
    assert (ours["dot_general"] < library["dot_general"]) == ("dot" in kinds)
    assert ours["dot_general"] <= library["dot_general"]


def touching(course, physics, qpos, qvel):
    """Per state, the sorted (dist, geom1, geom2) of its contacts closer than TOUCHING."""
    mx = mjx_model.import_mjx().put_model(slotted(course, physics, 4.0))
    options = physics.step_options
    d = jax.jit(jax.vmap(lambda d: pairs._fwd_position(mx, d, options)))(batch(mx, qpos, qvel))
    c = mjx_model.contact(d)
    dist, geom = np.asarray(c.dist), np.asarray(c.geom)
    return [sorted((round(float(dist[i, j]), 5), *map(int, geom[i, j]))
                   for j in range(dist.shape[1]) if dist[i, j] < TOUCHING) for i in range(len(dist))]


@pytest.fixture(scope="module")
def reference(course, states):
    """Every touching contact of the states, no cap."""
    found = touching(course, dataclasses.replace(PLAIN, max_geom_pairs=-1), *states)
    assert sum(map(len, found)) > len(found)  # the robots do touch the boxes, often
    return found


def test_pair_caps_keep_every_touching_contact(course, states, reference):
    assert touching(course, dataclasses.replace(PLAIN, pair_caps=CAPS), *states) == reference


@pytest.mark.slow  # a third program of the contacts (30 s on 2 cores), for why the caps exist
def test_mjx_own_cull_at_the_same_cap_loses_contacts(course, states, reference):
    # MJX's own cull at the same cap, ranked by bounding spheres, loses contacts on the same states.
    assert touching(course, dataclasses.replace(PLAIN, max_geom_pairs=4), *states) != reference


def test_pair_caps_are_checked_and_recorded():
    p = Physics(max_geom_pairs=16, max_contact_points=24, pair_caps={"box-capsule": 8, "box-box": 4})
    assert p.pair_caps == (("box-box", 4), ("capsule-box", 8))  # MJX's type order, sorted
    d = describe(p)
    assert json.loads(json.dumps(d)) == d == describe(dataclasses.replace(p))
    assert "pair_caps" not in describe(Physics())
    assert dict(p.step_options.pair_caps) == {"box-box": 4, "capsule-box": 8}  # the step's, not the model's
    model = world.imagination_model(terrain.generate("flat", 0, length=3.0), p)
    assert model.numeric("max_geom_pairs").data[0] == 16 and model.nnumeric == 2  # MJX's own numerics
    for bad in ({"box-plane": 2}, {"box": 2}, {"box-box": 0}):
        with pytest.raises(ValueError, match="pair cap"):
            Physics(max_contact_points=24, pair_caps=bad)
    with pytest.raises(ValueError, match="max_contact_points"):
        Physics(pair_caps={"box-box": 4})


def test_planar_pairs_are_checked_and_recorded():
    p = Physics(planar=["plane-box", "box-box"])
    assert p.planar == ("box-box", "plane-box")  # PLANAR_PAIRS's order
    d = describe(p)
    assert json.loads(json.dumps(d)) == d and d["planar"] == ["box-box", "plane-box"]
    assert "planar" not in describe(Physics())  # as recorded before the knob existed
    assert p.step_options.planar == ("box-box", "plane-box")
    assert world.imagination_model(terrain.generate("flat", 0, length=3.0), p).nnumeric == 0
    for bad in ("box-box", ("sphere-box",)):
        with pytest.raises(ValueError, match="planar"):
            Physics(planar=bad)
    assert sorted(name for name, _ in pairs.PLANAR.values()) == sorted(PLANAR_PAIRS)  # each has its function
