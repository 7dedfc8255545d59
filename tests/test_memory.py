"""Favourite motions (mjx_imagine.memory) and their use by the planner: seeds and warm starts."""

import json
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import start_state

from mjx_imagine import world
from mjx_imagine.config import PlanConfig
from mjx_imagine.errors import InputError
from mjx_imagine.imagination import imagine
from mjx_imagine.planning import search
from mjx_imagine.planning.cycle import plan_cycle
from mjx_imagine.planning.episode import run_episode
from mjx_imagine.planning.memory import Memory, MemoryFileError
from mjx_imagine.planning.real import execute

# Motions that move the robot forward from the settled start on flat ground (about 0.75 to 0.95 m
# in one second; test_favourites_move_forward checks it), found by a uniform random search.
FAVOURITES = [[1.4, -1.4, 6.0, 5.8], [5.2, -5.8, 4.4, 5.5], [3.2, -0.9, 5.4, 4.5]]


@pytest.fixture(scope="module")
def flat_cpu(flat):
    im = imagine.Imagination(flat, backend="cpu")
    yield im
    im.close()


@pytest.fixture
def favourites_file(tmp_path, flat_cpu, flat):
    fitness = flat_cpu.imagine(start_state(flat), np.array(FAVOURITES)).fitness
    path = tmp_path / "favourites.json"
    Memory(len(FAVOURITES), zip(FAVOURITES, fitness)).save(path)
    return path


# ------------------------------------------------------------------------------------------------
# The memory itself


def test_keeps_the_k_best_and_never_exceeds_k():
    rng = np.random.default_rng(0)
    memory, seen = Memory(5), []
    for _ in range(300):
        rates, dx = np.round(rng.uniform(-6, 6, 4), 0), float(rng.normal())
        memory.remember(rates, dx)
        seen.append((tuple(rates), dx))
        assert len(memory) <= 5
        assert memory.seeds().shape == (len(memory), 4)
    best = {}
    for r, dx in seen:
        best[r] = max(dx, best.get(r, -np.inf))
    expected = sorted(best.items(), key=lambda kv: -kv[1])[:5]
    assert [dx for _, dx in memory.entries] == [dx for _, dx in expected]
    np.testing.assert_array_equal(memory.seeds(), np.array([r for r, _ in expected]))


def test_identical_rates_are_one_entry_with_their_best_dx():
    memory = Memory(3)
    memory.remember([1, 2, 3, 4], 0.2)
    memory.remember(np.array([1.0, 2.0, 3.0, 4.0]), 0.5)
    memory.remember([1, 2, 3, 4], 0.1)
    memory.remember([0, 0, 0, 1], 0.3)
    assert len(memory) == 2
    assert [dx for _, dx in memory.entries] == [0.5, 0.3]
    np.testing.assert_array_equal(memory.seeds()[0], [1, 2, 3, 4])


def test_empty_memory_seeds_nothing():
    assert Memory(4).seeds().shape == (0, 4)
    m = Memory(1)
    m.remember([1, 1, 1, 1], 0.4)
    assert not m.remember([2, 2, 2, 2], 0.1)  # worse than the only entry: not remembered
    assert m.seeds().tolist() == [[1, 1, 1, 1]]


@pytest.mark.parametrize("rates, dx", [([7, 0, 0, 0], 0.1), ([0, 0, 0], 0.1),
                                       ([np.nan, 0, 0, 0], 0.1), ([0, 0, 0, 0], np.inf)])
def test_remember_refuses_bad_moves(rates, dx):
    with pytest.raises(ValueError):
        Memory(2).remember(rates, dx)


@pytest.mark.parametrize("capacity", [0, -1, 2.5, True, 10**6])
def test_bad_capacity(capacity):
    with pytest.raises(ValueError):
        Memory(capacity)


def test_saved_and_loaded_memories_are_identical(tmp_path):
    rng = np.random.default_rng(1)
    memory = Memory(6)
    for _ in range(20):
        memory.remember(rng.uniform(-6, 6, 4), rng.normal())
    path = memory.save(tmp_path / "memory.json")
    loaded = Memory.load(path)
    assert loaded == memory and loaded.capacity == 6
    np.testing.assert_array_equal(loaded.seeds(), memory.seeds())
    assert [dx for _, dx in loaded.entries] == [dx for _, dx in memory.entries]
    assert Memory.from_dict(json.loads(path.read_text())) == memory
    assert not list(tmp_path.glob(".*tmp"))  # the atomic write left nothing behind
    # A smaller capacity carries the file's best entries.
    small = Memory.load(path, capacity=2)
    np.testing.assert_array_equal(small.seeds(), memory.seeds()[:2])


MALFORMED = {
    "not json": "{rates",
    "not an object": "[1, 2]",
    "wrong format": {"format": "other/1", "capacity": 2, "entries": []},
    "no capacity": {"entries": []},
    "zero capacity": {"capacity": 0, "entries": []},
    "fractional capacity": {"capacity": 1.5, "entries": []},
    "too many entries": {"capacity": 1, "entries": [{"rates": [0, 0, 0, 0], "real_dx": 0.1}] * 2},
    "entries not a list": {"capacity": 2, "entries": {"rates": [0, 0, 0, 0]}},
    "rates out of range": {"capacity": 2, "entries": [{"rates": [0, 0, 6.5, 0], "real_dx": 0.1}]},
    "three rates": {"capacity": 2, "entries": [{"rates": [0, 0, 0], "real_dx": 0.1}]},
    "nested rates": {"capacity": 2, "entries": [{"rates": [[0, 0, 0, 0]], "real_dx": 0.1}]},
    "string rate": {"capacity": 2, "entries": [{"rates": [0, "1", 0, 0], "real_dx": 0.1}]},
    "nan rate": '{"capacity": 2, "entries": [{"rates": [0, NaN, 0, 0], "real_dx": 0.1}]}',
    "infinite dx": '{"capacity": 2, "entries": [{"rates": [0, 0, 0, 0], "real_dx": Infinity}]}',
    "no dx": {"capacity": 2, "entries": [{"rates": [0, 0, 0, 0]}]},
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_memory_file_is_refused(tmp_path, case):
    content = MALFORMED[case]
    path = tmp_path / "memory.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    with pytest.raises(MemoryFileError) as e:
        Memory.load(path)
    message = str(e.value)
    assert isinstance(e.value, InputError) and "\n" not in message
    assert str(path) in message


def test_missing_memory_file_and_bad_capacity_override(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        Memory.load(tmp_path / "nowhere.json")
    path = Memory(2, [([0, 0, 0, 0], 0.1)]).save(tmp_path / "m.json")
    with pytest.raises(InputError, match="capacity"):
        Memory.load(path, capacity=0)


def test_malformed_memory_file_exits_2_through_the_cli(tmp_path):
    """cli.bad_input turns a MemoryFileError into exit 2 and one line on stderr."""
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"capacity": 2, "entries": [{"rates": [9, 0, 0, 0], "real_dx": 1}]}))
    code = ("import sys; from mjx_imagine import cli; from mjx_imagine.planning import memory\n"
            "with cli.bad_input(): memory.Memory.load(sys.argv[1])\n")
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert "[-6.0, 6.0]" in proc.stderr


# ------------------------------------------------------------------------------------------------
# Seeds in the planner


@pytest.mark.parametrize("algo", sorted(search.SEARCHES))
def test_seeded_candidates_are_evaluated_in_the_first_generation(flat, flat_cpu, algo):
    state = start_state(flat)
    seeds = np.array([[1.4, -1.4, 6.0, 5.8], [-3.3, 0.1, 2.7, -6.0]])
    cycle = plan_cycle(flat_cpu, state, jax.random.key(0), algo, generations=2,
                               population=5, seeds=seeds)
    assert cycle.first_rates.shape == (5, 4) and cycle.first_fitness.shape == (5,)
    np.testing.assert_array_equal(cycle.first_rates[:2], seeds.astype(np.float32))
    direct = flat_cpu.imagine(state, seeds.astype(np.float32).astype(np.float64)).fitness
    np.testing.assert_allclose(cycle.first_fitness[:2], direct, rtol=0, atol=1e-9)
    assert cycle.fitness >= cycle.first_fitness.max()  # the winner is at least the best seed
    # More seeds than robots: the first p are used.
    many = np.tile(seeds, (4, 1))
    cycle = plan_cycle(flat_cpu, state, jax.random.key(0), algo, 1, 3, seeds=many)
    np.testing.assert_array_equal(cycle.first_rates, many[:3].astype(np.float32))


def test_favourites_move_forward(flat, flat_cpu):
    """The premise of the next test: each favourite moves the robot forward in both worlds."""
    imagined = flat_cpu.imagine(start_state(flat), np.array(FAVOURITES)).fitness
    assert np.all(imagined > 0.7), imagined
    real_model = world.real_world(flat)
    for rates in FAVOURITES:
        data = world.start(real_model)
        x0 = data.qpos[0]
        execute(real_model, data, rates)
        assert data.qpos[0] - x0 > 0.7, rates


@pytest.mark.parametrize("algo", sorted(search.SEARCHES))
def test_run_with_a_memory_file_picks_a_favourite_first(flat, flat_cpu, favourites_file, algo):
    k = len(FAVOURITES)
    rec = run_episode(flat, PlanConfig(algo=algo, generations=1, population=k + 1,
                                               backend="cpu", max_seconds=2,
                                               memory_file=str(favourites_file)),
                              imagination=flat_cpu)
    first = rec["moves"][0]
    assert first["kind"] == "plan" and first["seeded"] == k
    assert any(np.allclose(first["rates"], f, atol=1e-6) for f in FAVOURITES), first["rates"]
    assert first["real_dx"] > 0.7
    # The run's memory holds what it carried in and what it did, at most K entries, best first.
    memory = Memory.from_dict(rec["memory"])
    assert memory.capacity == k and len(memory) == k
    dxs = [dx for _, dx in memory.entries]
    assert dxs == sorted(dxs, reverse=True)


def test_memory_and_warm_start_in_a_run(flat, flat_cpu):
    rec = run_episode(flat, PlanConfig(algo="de", generations=2, population=6, backend="cpu",
                                               max_seconds=4, memory=2, warm_start=True),
                              imagination=flat_cpu)
    plans = [m for m in rec["moves"] if m["kind"] == "plan"]
    # Move 1: nothing yet; move 2: one memory + the winner + its population, cut to p.
    assert plans[0]["seeded"] == 0 and all(m["seeded"] == 6 for m in plans[1:])
    memory = Memory.from_dict(rec["memory"])
    assert memory.capacity == 2 and len(memory) == 2
    best = max(plans, key=lambda m: m["real_dx"])
    np.testing.assert_allclose(memory.seeds()[0], best["rates"], atol=1e-6)


# ------------------------------------------------------------------------------------------------
# The plan command (its --memory, --memory-file and --warm-start flags)


def _plan_has_memory_flags() -> bool:
    from mjx_imagine.cli import plan

    return any("--memory-file" in a.option_strings for a in plan.build_parser()._actions)


needs_plan_flags = pytest.mark.skipif(not _plan_has_memory_flags(),
                                      reason="plan has no --memory-file flag yet")


@needs_plan_flags
def test_plan_refuses_a_malformed_memory_file_before_writing(tmp_path, capsys):
    from mjx_imagine.cli import plan

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"capacity": 2, "entries": [{"rates": [0, 0, 0], "real_dx": 0.1}]}))
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        plan.main(["--terrain", "flat", "--backend", "cpu", "--memory-file", str(bad),
                   "--out", str(out)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "memory file" in err and "Traceback" not in err
    assert not out.exists()


@needs_plan_flags
def test_plan_saves_the_memory_and_a_later_run_carries_it(tmp_path, favourites_file):
    from mjx_imagine.cli import plan

    k = len(FAVOURITES)
    out = tmp_path / "carried"
    assert plan.main(["--terrain", "flat", "--backend", "cpu", "-g", "1", "-p", str(k + 1),
                      "--max-seconds", "1", "--memory-file", str(favourites_file), "--warm-start",
                      "--quiet", "--out", str(out)]) == 0
    rec = json.loads((out / "run.json").read_text())
    assert any(np.allclose(rec["moves"][0]["rates"], f, atol=1e-6) for f in FAVOURITES)
    saved = Memory.load(out / "memory.json")
    assert saved == Memory.from_dict(rec["memory"]) and saved.capacity == k
