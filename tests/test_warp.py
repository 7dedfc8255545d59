"""The warp backend: the imagination on MJX's Warp implementation (MuJoCo Warp). Needs warp-lang (the
test extra installs it); on a CPU Warp runs its CPU kernels, slowly, so populations here are tiny."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import start_state

from mjx_imagine import constants, world
from mjx_imagine.cli import plan
from mjx_imagine.config import IMAGINED
from mjx_imagine.imagination import imagine
from mjx_imagine.physics import guards, mjx_model
from mjx_imagine.planning.cycle import plan_cycle, plan_cycle_mjx

WARP = mjx_model.import_mjx().warp.WARP_INSTALLED
needs_warp = pytest.mark.skipif(not WARP, reason="warp-lang is not installed")

# Float32 Warp against float64 C MuJoCo, the same timestep and solver effort: over the first 10
# frames among obstacles they agree to well under a millimetre (measured 4e-7 m); over the full
# second contacts amplify rounding (measured 4e-5 m), so one second is held to 5 mm.
TRAJECTORY_ATOL = 2e-3  # m (and rad) on the chassis over the first 10 frames
DX_ATOL = 5e-3  # m, each candidate's one-second dx


@pytest.fixture(scope="module")
def warp_obstacle(obstacle):
    if not WARP:
        pytest.skip("warp-lang is not installed")
    return imagine.Imagination(obstacle, backend="warp")


@needs_warp
def test_warp_agrees_with_cpu(warp_obstacle, obstacle):
    s = start_state(obstacle)
    rates = np.random.default_rng(0).uniform(-6, 6, (8, 4))
    w = warp_obstacle.imagine(s, rates, record=True)
    c = imagine.Imagination(obstacle, backend="cpu").imagine(s, rates, record=True)
    np.testing.assert_allclose(w.frames[:, :10, :3], c.frames[:, :10, :3], atol=TRAJECTORY_ATOL)
    np.testing.assert_allclose(w.dx, c.dx, atol=DX_ATOL)
    assert not w.flagged.any() and w.frames.shape == (8, constants.FRAME_RATE, 7)
    assert warp_obstacle.window is None  # Warp has a broadphase: the whole course, no slots


@needs_warp
def test_each_world_reads_its_own_deepest_contact(warp_obstacle, obstacle):
    # MuJoCo Warp pools the contacts of a batch; the guard must still see each robot's own.
    im, mjx = warp_obstacle, mjx_model.import_mjx()
    model, data = im.model, mujoco.MjData(im.model)
    free = world.capture(world.start(model)).qpos
    sunk = free.copy()
    sunk[0] += 0.3  # the chassis slid 10 cm into the box in front of it
    depths = []
    for q in (free, sunk):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        depths.append(guards.deepest(data))
    assert depths[1] < guards.PENETRATION_LIMIT < depths[0]
    template = im.template_for(2)

    def depth(q):
        d = mjx.forward(im.mx, template.replace(qpos=q))
        return guards.penetration(d)

    got = jax.jit(jax.vmap(depth))(jnp.asarray(np.stack([free, sunk]), template.qpos.dtype))
    np.testing.assert_allclose(np.asarray(got), depths, atol=1e-4)


@needs_warp
def test_a_full_contact_buffer_is_flagged(obstacle, monkeypatch):
    # One contact for the whole population: a robot standing on two limbs fills it at once.
    monkeypatch.setattr(imagine, "WARP_CONTACTS", 1)
    im = imagine.Imagination(obstacle, backend="warp")
    res = im.imagine(start_state(obstacle), np.zeros((2, 4)))
    assert res.flagged.all() and np.all(res.fitness == constants.WORST_FITNESS)


@needs_warp
@pytest.mark.slow  # 48 s on 2 cores: the warp backend (not the default) is ranked against cpu above
def test_plan_cycle_on_warp(warp_obstacle, obstacle):
    s = start_state(obstacle)
    cycle = plan_cycle(warp_obstacle, s, jax.random.PRNGKey(0), "de", 2, 8)
    assert np.all(np.abs(cycle.last_rates) <= constants.RATE_LIMIT)
    # The winner's fitness is what the imagination gives it when asked again.
    again = warp_obstacle.imagine(s, np.clip(cycle.rates, -6, 6)[None].repeat(8, 0)).fitness
    np.testing.assert_allclose(again, cycle.fitness, atol=1e-4)
    assert cycle.fitness >= cycle.first_fitness.max() - 1e-6
    # Calibration puts new knobs into the Warp model again; the compiled cycle serves it unchanged.
    compiled = plan_cycle_mjx._cache_size()
    warp_obstacle.set_physics(dataclasses.replace(warp_obstacle.physics, gravity=5.0))
    weaker = plan_cycle(warp_obstacle, s, jax.random.PRNGKey(0), "de", 2, 8)
    assert plan_cycle_mjx._cache_size() == compiled and weaker.fitness != cycle.fitness
    warp_obstacle.set_physics(IMAGINED)


def test_warp_backend_without_warp_lang_exits_2(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(mjx_model.import_mjx().warp, "WARP_INSTALLED", False)
    with pytest.raises(SystemExit) as e:
        plan.main(["--terrain", "flat", "--backend", "warp", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "warp-lang" in err and err.count("\n") == 1
    assert not (tmp_path / "run").exists()
