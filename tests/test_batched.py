"""Stacked episodes on the mjx backend give the same records as the episodes run one by one."""

import numpy as np
import pytest

from mjx_imagine import terrain
from mjx_imagine.config import PlanConfig
from mjx_imagine.imagination import imagine, window
from mjx_imagine.planning import batched as episodes
from mjx_imagine.planning.episode import run_episode

# Both paths run the same float32 program per robot (vmapped over the stacked robot axis or over one
# population); XLA may fuse them differently, so real moves are compared to a tolerance, over a short
# horizon.
DX_ATOL = 1e-3  # m
RATES_ATOL = 1e-3  # rad/s


@pytest.fixture(scope="module")
def jobs():
    # Two searches with different g and p on one robot axis: job 0 and 2 share a cohort, job 1 has
    # its own, and its cycles end on other calls than theirs.
    flat = terrain.generate("flat", 0, length=2.0)
    # Few obstacle slots (the alternator's) keep the MJX compilation cheap on a CPU.
    alternator = terrain.generate("alternator", 1, length=6.0)
    de = dict(algo="de", generations=2, population=4, backend="mjx", max_seconds=2)
    pso = dict(algo="pso", generations=3, population=3, backend="mjx", max_seconds=2)
    return [(flat, PlanConfig(**de, seed=0)), (alternator, PlanConfig(**pso, seed=1)),
            (alternator, PlanConfig(**de, seed=2))]


@pytest.fixture(scope="module")
def runs(jobs):
    slots = tuple(max(window.slots_for(t)[k] for t, _ in jobs) for k in (0, 1))
    single = []
    for t, cfg in jobs:
        im = imagine.Imagination(t, cfg.imagined_physics, "mjx", slots=slots)
        single.append(run_episode(t, cfg, imagination=im))
    # floor = 4: the 11 robots compact to an axis of 4 whenever only the PSO episode plans.
    lowered, used, lower = [], set(), episodes._Stack._lower

    def counted(stack, size):
        lowered.append(size)
        program = lower(stack, size)
        return lambda *args: (used.add(size), program(*args))[1]

    seen = []
    with pytest.MonkeyPatch.context() as m:
        m.setattr(episodes._Stack, "_lower", counted)
        m.setattr(episodes, "_ahead", lambda: True)  # as on an accelerator: compiled on a host thread
        stacked = episodes.run_batched(jobs, on_record=lambda i, r: seen.append(i), floor=4)
    return single, stacked, seen, (lowered, used)


@pytest.mark.slow  # with the next: their runs compile 4 programs (2 minutes on 2 cores); trials' mjx test stacks episodes in the suite
def test_stacked_equals_one_by_one(runs):
    single, stacked, seen, _ = runs
    assert sorted(seen) == [0, 1, 2]
    for a, b in zip(single, stacked):
        assert (a["terrain"], a["algo"], a["finished"]) == (b["terrain"], b["algo"], b["finished"])
        assert len(a["moves"]) == len(b["moves"])
        for ma, mb in zip(a["moves"], b["moves"]):
            assert ma["kind"] == mb["kind"]
            np.testing.assert_allclose(ma["rates"], mb["rates"], atol=RATES_ATOL)
            assert ma["real_dx"] == pytest.approx(mb["real_dx"], abs=DX_ATOL)
            if ma["imagined_dx"] is not None:
                assert ma["imagined_dx"] == pytest.approx(mb["imagined_dx"], abs=DX_ATOL)
    assert stacked[1]["terrain"] == "alternator-1" and stacked[0]["moves"][-1]["x"] > 0.3
    assert "stacked: 3 episodes" in stacked[0]["device"]


@pytest.mark.slow  # the runs above
def test_one_program_per_axis_size(runs):
    # Both sizes of 11 robots at floor 4, each compiled once: starting, ending and moving cycles
    # change no compiled shape (a compiled program refuses other shapes rather than recompiling).
    # Size 4 may never run: while it compiles its calls run on 11's program (Programs.pick), and
    # these short episodes can end first.
    lowered, used = runs[3]
    assert sorted(lowered) == [4, 11] == sorted(episodes.axis_sizes(11, floor=4))
    assert 11 in used and used <= set(lowered)


def test_programs_compile_the_next_size_ahead():
    started = []

    def compile(size):
        started.append(size)
        return lambda: size

    programs = episodes.Programs([1024, 4096, 256], compile)
    assert programs.get(4096)() == 4096
    assert programs.submitted() == [4096, 1024]  # queued while 4096's calls run
    assert programs.get(256)() == 256  # a size jumped to is compiled when needed
    assert programs.get(1024)() == 1024 and programs.get(4096)() == 4096
    programs.close()
    assert started == [4096, 1024, 256]  # each once
    started.clear()
    programs = episodes.Programs([1024, 4096, 256], compile, ahead=False)
    assert programs.get(4096)() == 4096 and programs.submitted() == [4096]
    programs.close()


def test_axis_sizes_lists_every_size():
    for total, floor, devices in [(8400, 256, 1), (11, 4, 1), (257, 256, 1), (8401, 256, 8), (12, 4, 8)]:
        sizes = episodes.axis_sizes(total, floor, devices)
        assert sizes == sorted({episodes.axis_size(n, total, floor, devices)
                                for n in range(1, total + 1)}, reverse=True)
    assert episodes.axis_sizes(8400) == [8400, 4096, 1024, 256]


def test_axis_sizes():
    assert episodes.axis_size(11, 11) == 11  # never more than every robot
    assert episodes.axis_size(8400, 8400) == 8400
    assert episodes.axis_size(4000, 8400) == 4096
    assert episodes.axis_size(1100, 8400) == 4096
    assert episodes.axis_size(30, 8400) == episodes.FLOOR
    assert episodes.axis_size(30, 8400, floor=8) == 32
    assert episodes.axis_size(8400, 8400, devices=8) == 8400
    assert episodes.axis_size(8401, 8401, devices=8) == 8408  # a multiple of the devices


def test_calibration_is_refused(jobs):
    t, cfg = jobs[0]
    with pytest.raises(ValueError, match="unbatched"):
        episodes.run_batched([(t, PlanConfig(**{**cfg.__dict__, "calibrate": True}))])


def test_a_call_runs_on_a_larger_ready_program_rather_than_wait():
    import threading

    gate = threading.Event()

    def compile(size):
        if size == 256:
            gate.wait(10)  # 256's compilation is still running when its first call comes
        return lambda: size

    programs = episodes.Programs([4096, 1024, 256], compile)
    assert programs.pick(4096)[0] == 4096
    programs.get(1024)  # 1024 ready; 256 queued behind it, held at the gate
    size, program = programs.pick(256)
    assert (size, program()) == (1024, 1024)  # the smallest ready one that fits, not 4096
    gate.set()
    programs._futures[256].result()
    assert programs.pick(256)[0] == 256  # its own once ready
    programs.close()
    waits = episodes.Programs([4096, 256], lambda s: (lambda: s), ahead=False)
    assert waits.pick(4096)[0] == 4096 and waits.pick(256)[0] == 256  # the CPU backend waits
    waits.close()


def test_priority_puts_the_longest_expected_episodes_first():
    from types import SimpleNamespace as C

    configs = [C(generations=2, population=30), C(generations=30, population=30),
               C(generations=4, population=5), C(generations=30, population=5),
               C(generations=30, population=5)]
    # g first (calls a move), then the smaller population; the two 30x5 keep their order
    assert episodes.priority(configs) == [3, 4, 1, 2, 0]


def test_admit_fills_the_budget_in_priority_order():
    pops = [30, 5, 30, 5, 100]
    assert episodes.admit([0, 1, 2, 3], pops, 0, None) == [0, 1, 2, 3]  # no budget: all at once
    assert episodes.admit([0, 1, 2, 3], pops, 0, 40) == [0, 1, 3]  # 2 does not fit; 3 fills behind it
    assert episodes.admit([0, 1, 2, 3], pops, 35, 40) == [1]
    assert episodes.admit([0, 1], pops, 40, 40) == []  # full
    assert episodes.admit([4, 1], pops, 0, 40) == [4]  # larger than the budget: alone, never starved
    assert episodes.admit([4, 1], pops, 5, 40) == [1]  # 4 waits for an empty axis; 1 fits now
    assert episodes.admit([], pops, 0, 40) == []
    with pytest.raises(ValueError, match="positive"):
        episodes.admit([0], pops, 0, 0)
