"""The batched imagination: fitness, flags, and parity between the mjx (float32) and cpu (float64)
backends with both on the same settings."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import start_state
from scipy.stats import spearmanr

from mjx_imagine import constants
from mjx_imagine.imagination import imagine, kernel

# Parity tolerances. Over 0.2 s float32 MJX and float64 C agree to well under a millimetre; over a
# full second contacts amplify rounding differences, so we ask only that they rank candidates alike.
TRAJECTORY_ATOL = 2e-3  # m (and rad) on the chassis over the first 10 frames
RANK_CORRELATION = 0.9  # Spearman of the 64 candidates' fitness


@pytest.fixture(scope="module", params=["flat", "obstacle"])
def parity(request, rates64):
    t = request.getfixturevalue(request.param)
    s = start_state(t)
    cpu = imagine.Imagination(t, backend="cpu").imagine(s, rates64, record=True)
    mjx = imagine.Imagination(t, backend="mjx").imagine(s, rates64, record=True)
    return cpu, mjx


def test_mjx_and_cpu_agree(parity):
    cpu, mjx = parity
    np.testing.assert_allclose(mjx.frames[:, :10, :3], cpu.frames[:, :10, :3], atol=TRAJECTORY_ATOL)
    rho = spearmanr(cpu.fitness, mjx.fitness).statistic
    assert rho >= RANK_CORRELATION, rho
    assert not cpu.flagged.any() and not mjx.flagged.any()
    assert mjx.frames.shape == (64, constants.FRAME_RATE, 7)


def test_obstacle_terrain_makes_contact(obstacle, rates64):
    # The parity above is only meaningful if limbs really hit the obstacles.
    im = imagine.Imagination(obstacle, backend="cpu")
    res = im.imagine(start_state(obstacle), rates64)
    free = imagine.Imagination(obstacle.__class__("flat", 0, 3.0), backend="cpu")
    res_free = free.imagine(start_state(obstacle), rates64)
    assert np.abs(res.dx - res_free.dx).max() > 0.05


def test_fitness_is_chassis_dx(flat):
    s = start_state(flat)
    im = imagine.Imagination(flat, backend="cpu")
    forward, still = [1.4, -1.4, 6.0, 5.8], [0.0, 0.0, 0.0, 0.0]
    res = im.imagine(s, np.array([forward, still]))
    assert res.fitness[0] > res.fitness[1] + 0.3
    assert abs(res.fitness[1]) < 0.02
    np.testing.assert_allclose(res.fitness, res.final[:, 0] - (s.qpos[0] + im.offset[0]))


def test_non_finite_candidate_is_flagged_and_never_wins(flat):
    s = start_state(flat)
    im = imagine.Imagination(flat, backend="mjx")
    rates = np.array([[1.4, -1.4, 6.0, 5.8], [np.nan, 0, 0, 0], [0, 0, 0, 0]])
    d0 = kernel.start_data(im.template, s)
    out = kernel.imagine_population(im.mx, d0, jnp.asarray(rates, jnp.float32), im.steps_per_frame, im.options)
    assert np.asarray(out.flagged).tolist() == [False, True, False]
    fitness = np.asarray(out.fitness)
    assert fitness[1] == constants.WORST_FITNESS and np.argmax(fitness) == 0


def test_exploding_start_is_flagged_on_cpu(flat):
    s = start_state(flat)
    s = s._replace(qvel=s.qvel + 1e3)  # far beyond MAX_SPEED
    res = imagine.Imagination(flat, backend="cpu").imagine(s, np.zeros((3, 4)))
    assert res.flagged.all() and np.all(res.fitness == constants.WORST_FITNESS)


def test_rates_out_of_bounds_refused(flat):
    im = imagine.Imagination(flat, backend="cpu")
    s = start_state(flat)
    for bad in (np.full((2, 4), 6.5), np.zeros((2, 3)), np.zeros((0, 4))):
        with pytest.raises(ValueError):
            im.imagine(s, bad)
    with pytest.raises(ValueError, match="unknown backend"):
        imagine.Imagination(flat, backend="tpu9")
