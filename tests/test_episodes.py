"""Batched episodes on the mjx backend give the same records as the episodes run one by one."""

import numpy as np
import pytest

from mjx_imagine import episodes, imagine, planner, terrain, window
from mjx_imagine.planner import PlanConfig

# Both paths run the same float32 program per episode (vmapped over episodes or not); XLA may fuse
# the batched one differently, so real moves are compared to a tolerance, over a short horizon.
DX_ATOL = 1e-3  # m
RATES_ATOL = 1e-3  # rad/s


@pytest.fixture(scope="module")
def jobs():
    cfg = PlanConfig(algo="de", generations=2, population=4, backend="mjx", max_seconds=2)
    # Few obstacle slots (the alternator's) keep the MJX compilation cheap on a CPU.
    courses = [terrain.generate("flat", 0, length=2.0), terrain.generate("alternator", 1, length=6.0)]
    return [(t, PlanConfig(**{**cfg.__dict__, "seed": k})) for k, t in enumerate(courses)]


def test_batched_equals_one_by_one(jobs):
    slots = tuple(max(window.slots_for(t)[k] for t, _ in jobs) for k in (0, 1))
    single = []
    for t, cfg in jobs:
        im = imagine.Imagination(t, cfg.imagined_physics, "mjx", slots=slots)
        single.append(planner.run_episode(t, cfg, imagination=im))
    seen = []
    batched = episodes.run_batched(jobs, on_record=lambda i, r: seen.append(i))
    assert sorted(seen) == [0, 1]
    for a, b in zip(single, batched):
        assert a["terrain"] == b["terrain"] and a["finished"] == b["finished"]
        assert len(a["moves"]) == len(b["moves"])
        for ma, mb in zip(a["moves"], b["moves"]):
            assert ma["kind"] == mb["kind"]
            np.testing.assert_allclose(ma["rates"], mb["rates"], atol=RATES_ATOL)
            assert ma["real_dx"] == pytest.approx(mb["real_dx"], abs=DX_ATOL)
    assert batched[1]["terrain"] == "alternator-1" and batched[0]["moves"][-1]["x"] > 0.3


def test_calibration_is_refused(jobs):
    t, cfg = jobs[0]
    with pytest.raises(ValueError, match="unbatched"):
        episodes.run_batched([(t, PlanConfig(**{**cfg.__dict__, "calibrate": True}))])
