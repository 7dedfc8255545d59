"""The real-world loop (Algorithm 1) and the plan command."""

import json
import subprocess
import sys

import numpy as np
import pytest
from mujoco import rollout as mj_rollout

from mjx_imagine import constants, terrain, world
from mjx_imagine.config import PlanConfig
from mjx_imagine.physics import guards
from mjx_imagine.planning import search
from mjx_imagine.planning.episode import WALL_CLOCK_FIELDS, run_episode
from mjx_imagine.planning.real import execute, execute_stepwise, sector

FLAT_LIMIT = 15.0  # real seconds to cross 3 m of flat ground with g = 3, p = 8


@pytest.mark.parametrize("algo", sorted(search.SEARCHES))
def test_crosses_flat_ground(flat, algo):
    rec = run_episode(flat, PlanConfig(algo=algo, generations=3, population=8, backend="cpu",
                                               max_seconds=FLAT_LIMIT))
    assert rec["finished"], rec["real_seconds"]
    assert rec["real_seconds"] <= FLAT_LIMIT
    assert rec["moves"][-1]["x"] > flat.length
    move = rec["moves"][0]
    assert set(move) >= {"rates", "imagined_dx", "real_dx", "x", "z", "sector"}
    assert all(abs(r) <= 6 for m in rec["moves"] for r in m["rates"])


def test_stuck_rule_fires_in_a_trap(trap):
    rec = run_episode(trap, PlanConfig(generations=2, population=6, backend="cpu",
                                               max_seconds=14))
    assert not rec["finished"] and rec["real_seconds"] == pytest.approx(14.0)
    assert rec["stuck_events"] >= 1
    kinds = [m["kind"] for m in rec["moves"]]
    i = next(i for i, m in enumerate(rec["moves"]) if m["stuck"])
    assert i >= 4 and kinds[i - 4:i + 1] == ["plan"] * 5
    assert kinds[i + 1:i + 6] == ["recovery"] * 5
    assert all(m["imagined_dx"] is None for m in rec["moves"][i + 1:i + 6])


def test_same_seed_same_record(flat):
    cfg = PlanConfig(algo="de", generations=2, population=5, backend="cpu", max_seconds=6, seed=3)
    a, b = run_episode(flat, cfg), run_episode(flat, cfg)
    for r in (a, b):
        for k in WALL_CLOCK_FIELDS:
            r.pop(k)
    assert a == b
    c = run_episode(flat, PlanConfig(algo="de", generations=2, population=5, backend="cpu",
                                             max_seconds=6, seed=4))
    assert c["moves"][0]["rates"] != a["moves"][0]["rates"]


def test_reverse_and_repeat_option(trap):
    rec = run_episode(trap, PlanConfig(generations=1, population=2, backend="cpu",
                                               max_seconds=6, reverse_and_repeat=True))
    kinds = [m["kind"] for m in rec["moves"]]
    assert "reverse" in kinds
    i = kinds.index("reverse")
    assert rec["moves"][i]["rates"] == [-r for r in rec["moves"][i - 1]["rates"]]
    assert rec["moves"][i - 1]["real_dx"] <= 0


def test_sectors():
    assert sector(1, 0) == "right" and sector(1, 1.5) == "right"
    assert sector(0, 1) == "up" and sector(-1, 0) == "left"
    assert sector(0, -1) == "down" and sector(1, -1.5) == "right"


def plan(*args):
    return subprocess.run([sys.executable, "-m", "mjx_imagine.plan", *args],
                          capture_output=True, text=True)


def test_cli_writes_run_json(tmp_path):
    out = tmp_path / "run"
    r = plan("--terrain", "flat", "-g", "2", "-p", "6", "--backend", "cpu", "--max-seconds", "4",
             "--out", str(out))
    assert r.returncode == 0, r.stderr
    rec = json.loads((out / "run.json").read_text())
    for k in ("terrain", "algo", "generations", "population", "seed", "backend", "device", "finished",
              "real_seconds", "wall_seconds", "stuck_events", "moves"):
        assert k in rec
    assert rec["generations"] == 2 and rec["population"] == 6 and len(rec["moves"]) == 4
    assert "move   1" in r.stderr and "warp" not in r.stdout + r.stderr


@pytest.mark.parametrize("args", [
    ["--terrain", "lava"],
    ["--terrain", "/nonexistent/t.json"],
    ["--terrain", "BADFILE"],
    ["--algo", "cmaes"],
    ["-p", "0"],
    ["-g", "-1"],
    ["--backend", "tpu"],
    ["--gravity", "-3"],
    ["--imagined-friction", "0"],
    ["--out", "FILE"],
])
def test_cli_bad_input(tmp_path, args):
    bad = tmp_path / "bad.json"
    bad.write_text('{"kind": "flat", "seed": 0}')
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.json").write_text("previous")
    args = [str(bad) if a == "BADFILE" else str(afile) if a == "FILE" else a for a in args]
    if "--out" not in args:
        args += ["--out", str(out)]
    r = plan(*args, "--backend", "cpu") if "--backend" not in args else plan(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in r.stderr
    assert (out / "run.json").read_text() == "previous" and sorted(p.name for p in out.iterdir()) == ["run.json"]
    assert afile.read_text() == "keep me"


def test_guard_trip_rolls_back_and_replaces_the_move(flat, monkeypatch):
    # A guard that trips once, mid-way through the second real move.
    calls = {"n": 0}
    real_trip = guards.first_trip

    def first_trip(*args):
        calls["n"] += 1
        return (50, "speed: injected") if calls["n"] == 2 else real_trip(*args)

    monkeypatch.setattr(guards, "first_trip", first_trip)
    rec = run_episode(flat, PlanConfig(generations=2, population=6, backend="cpu",
                                               max_seconds=15))
    assert rec["finished"] and rec["guard_events"] == 1
    assert rec["guard_log"][0]["move"] == 1 and "injected" in rec["guard_log"][0]["reason"]
    assert rec["moves"][1]["kind"] == "guard-recovery" and rec["moves"][1]["guard_retries"] == 1
    # Rolled back: the replacement move starts where move 1 ended, one second of real time later.
    assert rec["moves"][1]["t"] == pytest.approx(2.0)


@pytest.mark.parametrize("trip", [None, "speed", "penetration", "saturation"])
def test_rollout_execute_is_the_stepwise_loop(trip, monkeypatch):
    """A real move as one mujoco.rollout, judged afterwards, equals stepping with guards.check after
    every step: bitwise the same frames and end state, the same trips with the same reasons. The
    guards are tightened so that each kind of trip happens."""
    course = terrain.generate("rectangles", 2, length=8.0)
    models = [world.real_world(course), world.real_world(course, guard_sensors=True)]
    assert not world.has_sensors(models[0]) and world.has_sensors(models[1])
    if trip == "speed":
        monkeypatch.setattr(constants, "MAX_SPEED", 3.0)
    elif trip == "penetration":
        monkeypatch.setattr(guards, "PENETRATION_LIMIT", -0.004)
    elif trip == "saturation":
        monkeypatch.setattr(guards, "SATURATION_SECONDS", 0.05)
        for m in models:
            m.actuator_forcerange[:] = [-12.0, 12.0]  # weak motors stall against the ground
    datas = [world.start(m, 2.0, world.drop_lift(course, 2.0)) for m in models]
    rng = np.random.default_rng(3)
    reasons = []
    for _ in range(6):
        rates = rng.uniform(-6, 6, 4)
        before = world.capture(datas[0])
        (fa, ra), (fb, rb) = execute_stepwise(models[0], datas[0], rates), \
            execute(models[1], datas[1], rates)
        assert ra == rb and np.array_equal(fa, fb)
        reasons.append(ra)
        if ra is not None:  # rolled back, as Episode.finish does
            for m, d in zip(models, datas):
                world.restore(m, d, before)
        for field in ("time", "qpos", "qvel", "qacc_warmstart"):
            assert np.array_equal(getattr(datas[0], field), getattr(datas[1], field))
    tripped = [r.split(":")[0] for r in reasons if r]
    assert tripped == [] if trip is None else trip in tripped


def test_rollout_execute_agrees_on_divergence_and_early_stops(monkeypatch):
    """A diverging start (MuJoCo resets the simulation at the first step) gives the stepwise loop's
    trip and reason; a rollout that stops early for another reason falls back to stepping."""
    course = terrain.generate("flat", 0, length=3.0)
    models = [world.real_world(course), world.real_world(course, guard_sensors=True)]
    datas = [world.start(m) for m in models]
    for d in datas:
        d.qvel[0] = 1e11  # beyond MuJoCo's mjMAXVAL: reset as diverging
    a, b = execute_stepwise(models[0], datas[0], [1, 2, 3, 4]), \
        execute(models[1], datas[1], [1, 2, 3, 4])
    assert a[1] == b[1] == "nonfinite: MuJoCo reset a diverging simulation" and len(a[0]) == len(b[0]) == 0

    datas = [world.start(m) for m in models]
    real_rollout = mj_rollout.rollout

    def stopped(*args, **kwargs):
        states, sensordata = real_rollout(*args, **kwargs)
        states[:, 100:] = states[:, 99:100]  # as rollout leaves a trajectory it stopped at a warning
        return states, sensordata

    monkeypatch.setattr(mj_rollout, "rollout", stopped)
    a, b = execute_stepwise(models[0], datas[0], [1, 2, 3, 4]), \
        execute(models[1], datas[1], [1, 2, 3, 4])
    assert a[1] is None and b[1] is None and np.array_equal(a[0], b[0])
    assert np.array_equal(datas[0].qpos, datas[1].qpos) and datas[0].time == datas[1].time


UNSTABLE = """<mujoco><worldbody><body><joint name="j" type="slide"/><geom size=".1"/></body>
</worldbody><actuator><motor joint="j" gear="1e30"/></actuator></mujoco>"""


def unstable_steps(n: int) -> None:
    """n steps that C MuJoCo warns of (a huge control), each on a fresh data."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(UNSTABLE)
    for _ in range(n):
        data = mujoco.MjData(model)
        data.ctrl[:] = 1e30
        mujoco.mj_step(model, data)


def test_mujoco_warnings_are_counted_not_printed(capfd):
    import mujoco

    with guards.counted() as warned:
        unstable_steps(3)
    assert capfd.readouterr() == ("", "")  # no raw "WARNING: Nan, Inf or huge value" lines
    assert warned.kinds == {"Nan, Inf or huge value in CTRL": 3} and warned.total == 3
    assert warned.explain().startswith("C MuJoCo warned of an unstable simulation 3 times (3 x Nan, "
                                       "Inf or huge value in CTRL): each such step was caught")
    assert mujoco.get_mju_user_warning() is None  # MuJoCo's own handler again
