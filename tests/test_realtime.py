"""Planning while moving (planning/realtime.py): the pipelined loop on the cpu backend, and on every
backend this machine has among obstacles, its predicted starts checked against the cpu backend's."""

import dataclasses
import json
import subprocess
import sys

import mujoco
import numpy as np
import pytest
from mujoco import rollout as mj_rollout

from mjx_imagine import constants, terrain, world
from mjx_imagine.config import PlanConfig
from mjx_imagine.errors import InputError
from mjx_imagine.imagination import cpu
from mjx_imagine.imagination.imagine import Imagination
from mjx_imagine.physics import mjx_model
from mjx_imagine.planning.episode import WALL_CLOCK_FIELDS, run_episode
from mjx_imagine.planning.real import execute, execute_stepwise
from mjx_imagine.planning.realtime import FixedLatency, WallClock, predict, run_pipelined, state_from

CONFIG = PlanConfig(algo="pso", generations=2, population=8, backend="cpu", max_seconds=6)
# Every backend this machine has (warp-lang is in the test extra; on a CPU Warp runs its CPU kernels,
# the warp backend's and the fused backend's).
# The warp backend's run is left to `-m slow`: Warp's CPU kernels take about 7 wall s per imagined
# second (its run cost 166 s of the suite), and its prediction takes the same path as mjx's
# (the winner's imagined end state, imagination/imagine.py).
BACKENDS = ("cpu", "mjx") + ((pytest.param("warp", marks=pytest.mark.slow), "fused")
                             if mjx_model.import_mjx().warp.WARP_INSTALLED else ())
# A predicted start against the real one, at latency 0: the imagination's physics is not the real
# world's (timestep, solver effort), so a start is a few cm off (the cpu backend's pipelined runs on
# SPHERES: at most 1.1 cm in x). A prediction that misses the spheres is decimetres to metres off
# (C MuJoCo on the mjx backend's windowed model: 0.31 m mean, 1.26 m at most over 10 s).
START_DX_MAX = 0.1  # m, any move
# Float32 MJX or Warp against float64 C MuJoCo from the same start and rates, over one second among
# spheres: contacts amplify rounding, as in test_imagine; measured under 1 mm on the chassis.
PREDICTION_ATOL = 1e-2  # m (and rad) on the chassis
# Real seconds of the pipelined runs on SPHERES: Warp's CPU kernels take about 7 wall s per imagined
# second, so the warp backend's run is shorter (its moves among the spheres all the same).
SECONDS = {"warp": 4}
SECONDS_DEFAULT = 6


@pytest.fixture(scope="module")
def spheres():
    """A spheres course whose spheres start at 0.7 m: the robot is among them from its second move."""
    base = terrain.generate("spheres", 2, length=4.0)
    return dataclasses.replace(base, length=3.0, name="spheres-near", obstacles=tuple(
        dataclasses.replace(o, x=o.x - 0.6) for o in base.obstacles if o.x < 3.6))


@pytest.fixture(scope="module")
def cpu_spheres(spheres):
    return Imagination(spheres, CONFIG.imagined_physics, "cpu")


@pytest.fixture(scope="module", params=BACKENDS)
def pipelined(request, spheres, cpu_spheres):
    """(imagination, run record) of one pipelined run at latency 0 on SPHERES per backend (for mjx
    and warp, compiled once for the module)."""
    backend = request.param
    im = cpu_spheres if backend == "cpu" else Imagination(spheres, CONFIG.imagined_physics, backend)
    config = dataclasses.replace(CONFIG, backend=backend, max_seconds=SECONDS.get(backend, SECONDS_DEFAULT))
    return im, run_pipelined(spheres, config, FixedLatency(0.0), imagination=im)


def consecutive_plans(moves):
    return [(a, b) for a, b in zip(moves, moves[1:])
            if a["kind"] == b["kind"] == "plan" and "guard_retries" not in a]


def without_wall_clock(record):
    record = {k: v for k, v in record.items()
              if k not in WALL_CLOCK_FIELDS and k != "discarded_planning_wall_seconds"}
    record["moves"] = [{k: v for k, v in m.items() if k != "planning_wall"} for m in record["moves"]]
    return record


def test_latency_zero_repeats_bit_for_bit_and_starts_as_stop_and_think(flat):
    a, b = run_pipelined(flat, CONFIG, FixedLatency(0.0)), run_pipelined(flat, CONFIG, FixedLatency(0.0))
    assert a["mode"] == "latency" and a["late_moves"] == 0 and a["holds"] == []
    assert json.dumps(without_wall_clock(a)) == json.dumps(without_wall_clock(b))
    assert a["mission_wall_seconds"] == a["real_seconds"]  # no plan ever keeps the world waiting
    stop = run_episode(flat, CONFIG)
    assert "mode" not in stop and stop["mission_wall_seconds"] >= stop["real_seconds"]
    first = a["moves"][0]
    assert {k: first[k] for k in stop["moves"][0]} == stop["moves"][0]
    assert first["predicted_start"] == first["real_start"] and not first["late"]
    # From the second move on the plan starts from a prediction, so the runs part.
    assert a["moves"][1]["start_error"]["qpos_max_abs"] > 0


def test_predicted_start_is_the_winners_imagined_end(obstacle):
    rec = run_pipelined(obstacle, CONFIG, FixedLatency(0.0))
    moves = rec["moves"]
    im = Imagination(obstacle, CONFIG.imagined_physics, "cpu")
    data = mujoco.MjData(im.model)
    pairs = consecutive_plans(moves)
    assert len(pairs) >= 3
    for a, b in pairs:
        start, rates = state_from(a["real_start"]), np.asarray(a["rates"])
        predicted = state_from(b["predicted_start"])
        # The imagination's own rollout of the winner from move k's real start...
        frames = im.imagine(start, rates[None], record=True).frames
        assert np.array_equal(predicted.qpos, frames[0, -1])
        states, _ = mj_rollout.rollout(im.model, data, cpu.full_state(im.model, data, start)[None],
                                       np.broadcast_to(rates, (1, im.nstep, 4)),
                                       initial_warmstart=start.qacc_warmstart[None])
        assert np.array_equal(predicted.qvel, states[0, -1, 1 + im.model.nq:1 + im.model.nq + im.model.nv])
        # ... and predict() gives it back whole, the solver's warm start included.
        again = predict(im, start, rates)
        for field in ("qpos", "qvel", "qacc_warmstart"):
            assert np.array_equal(getattr(again, field), getattr(predicted, field))
        assert b["start_error"]["dx"] == b["real_start"]["qpos"][0] - b["predicted_start"]["qpos"][0]


def test_a_fixed_latency_over_a_second_holds_the_last_rates(flat):
    rec = run_pipelined(flat, CONFIG, FixedLatency(1.5))
    moves, holds = rec["moves"], rec["holds"]
    plans = [m for m in moves if m["kind"] == "plan"]
    assert plans and all(m["late"] for m in plans) and rec["late_moves"] == len(holds) >= len(plans)
    assert holds[0]["before_move"] == 0 and holds[0]["seconds"] == 1.5 and holds[0]["rates"] == [0.0] * 4
    for h in holds[1:]:
        assert h["seconds"] == pytest.approx(0.5) or h["before_move"] == len(moves)
        assert h["rates"] == moves[h["before_move"] - 1]["rates"]
    assert rec["late_seconds"] == pytest.approx(sum(h["seconds"] for h in holds))
    assert not rec["finished"] and rec["real_seconds"] == pytest.approx(CONFIG.max_seconds, abs=0.5)


def test_wall_clock_too_fast_to_keep_up_counts_late_moves(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "mjx_imagine.plan", "--terrain", "flat", "-g", "2",
                        "-p", "8", "--backend", "cpu", "--max-seconds", "40", "--realtime",
                        "--time-scale", "300", "--quiet", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "run.json").read_text())
    for k in ("finished", "real_seconds", "moves", "fidelity", "mission_wall_seconds", "late_moves",
              "late_seconds", "holds", "planning_wall_seconds", "mode"):
        assert k in rec
    assert rec["mode"] == "realtime" and rec["clock"] == {"time_scale": 300.0}
    # A plan of 8 x 2 imagined robots takes far more than the 1/300 s a move allows.
    assert rec["late_moves"] >= 1 and rec["late_seconds"] > 0
    moves, holds = rec["moves"], rec["holds"]
    assert {h["before_move"] for h in holds if h["before_move"] < len(moves)} == \
        {i for i, m in enumerate(moves) if m.get("late")}
    for h in holds:
        assert h["rates"] == ([0.0] * 4 if h["before_move"] == 0 else moves[h["before_move"] - 1]["rates"])
    assert rec["finished"] or rec["real_seconds"] >= 40 - 1e-6
    assert rec["mission_wall_seconds"] == pytest.approx(rec["real_seconds"] / 300)


def test_a_hold_is_whole_frames_of_a_move():
    from mjx_imagine import terrain

    course = terrain.generate("flat", 0, length=3.0)
    models = [world.real_world(course), world.real_world(course, guard_sensors=True)]
    datas = [world.start(m) for m in models]
    (fa, ra), (fb, rb) = (execute_stepwise(models[0], datas[0], [1, -2, 3, 4], 0.3),
                          execute(models[1], datas[1], [1, -2, 3, 4], 0.3))
    assert ra is rb is None and fa.shape == (15, models[0].nq) and np.array_equal(fa, fb)
    assert datas[1].time == pytest.approx(0.3) and np.array_equal(datas[0].qpos, datas[1].qpos)
    assert constants.FRAME_RATE * 0.3 == len(fa)


def test_clocks_refuse_bad_values():
    for bad in (0.0, -1.0, float("inf"), float("nan")):
        with pytest.raises(InputError):
            WallClock(bad)
    for bad in (-0.5, float("inf")):
        with pytest.raises(InputError):
            FixedLatency(bad)


@pytest.mark.parametrize("args", [
    ["--realtime", "--time-scale", "0"],
    ["--realtime", "--latency", "-1"],
    ["--latency", "0.5"],
    ["--time-scale", "2"],
    ["--realtime", "--latency", "0", "--time-scale", "2"],
])
def test_cli_bad_realtime_values_exit_2_with_one_line(tmp_path, args):
    r = subprocess.run([sys.executable, "-m", "mjx_imagine.plan", *args, "--backend", "cpu",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_pipelined_runs_cross_obstacles_starting_where_predicted(pipelined, spheres):
    im, rec = pipelined
    moves = [m for m in rec["moves"] if m["kind"] == "plan"]
    # The run met the spheres ...
    assert max(m["x"] for m in rec["moves"]) > spheres.obstacles[0].x
    # ... and every plan was made from a start the imagination could stand in: had the prediction
    # put the robot inside a sphere, every imagined robot would be flagged (the worst fitness).
    assert all(m["imagined_dx"] > constants.WORST_FITNESS / 2 for m in moves)
    errors = [m["start_error"] for m in moves[1:]]
    assert len(errors) >= 2 and rec["prediction"]["moves"] == len(errors)
    assert max(abs(e["dx"]) for e in errors) < START_DX_MAX, errors
    assert rec["backend"] == im.backend
    # The first plan starts from the real start line, so the second move's predicted start is the
    # winner's end as the imagination that ranked it imagined it: its dx is the winner's fitness.
    first, second = rec["moves"][:2]
    assert first["predicted_start"] == first["real_start"] and second["kind"] == "plan"
    dx = second["predicted_start"]["qpos"][0] - first["real_start"]["qpos"][0]
    assert dx == pytest.approx(first["imagined_dx"], abs=1e-4)


def test_batched_predictions_are_their_own_rollouts_and_the_cpu_backends(pipelined, cpu_spheres):
    im, rec = pipelined
    if im.backend == "cpu":
        pytest.skip("the cpu backend's predictions are checked bit for bit above")
    pairs = consecutive_plans(rec["moves"])
    assert len(pairs) >= 2
    for a, b in pairs:
        start, rates = state_from(a["real_start"]), np.asarray(a["rates"])
        predicted = state_from(b["predicted_start"])
        # In the real state's frame and clock, where the cpu backend puts it (float64 C MuJoCo on
        # the full course).
        assert predicted.time == pytest.approx(start.time + constants.MOVE_SECONDS, abs=1e-9)
        cpu = predict(cpu_spheres, start, rates)
        np.testing.assert_allclose(predicted.qpos[:3], cpu.qpos[:3], atol=PREDICTION_ATOL)


def test_ctrl_c_mid_study_is_one_line_and_exit_130(tmp_path):
    from ctrl_c import interrupted

    out = tmp_path / "out"
    status, lines, seconds = interrupted("realtime", "--out", out, "--parts", "loops", "--terrains",
                                         "flat", "--algos", "random", "--trials", "2", "-g", "1",
                                         "-p", "4", "--max-seconds", "20", after="trial 0")
    assert status == 130 and seconds < 10 and not any("Traceback" in s for s in lines), lines
    assert lines[-1] == f"python -m mjx_imagine.realtime: interrupted: {out} keeps the runs finished " \
                        f"so far; the same command goes on from them"
    assert not (out / "summary.json").exists()


def test_the_study_names_the_files_it_wrote_and_no_other(tmp_path, capfd):
    from mjx_imagine.cli import realtime as realtime_cli

    out = tmp_path / "out"
    assert realtime_cli.main(["--out", str(out), "--parts", "loops", "--terrains", "flat", "--algos",
                              "random", "--trials", "1", "-g", "1", "-p", "4", "--length", "1.2",
                              "--max-seconds", "2"]) == 0
    assert capfd.readouterr().err.strip().splitlines()[-1] == \
        f"wrote {out / 'table.md'}, summary.json, loops.png"
    assert sorted(p.name for p in out.iterdir() if p.suffix != ".jsonl") == \
        ["loops.png", "summary.json", "table.md"]
    assert json.loads((out / "summary.json").read_text())["files"] == \
        ["table.md", "summary.json", "loops.png"]
