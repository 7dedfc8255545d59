"""An imagination that adapts: the knobs reach both worlds' models, bad knobs exit 2, and online
calibration recovers the real world's gravity, traction and viscosity from a few moves."""

import dataclasses
import json
import subprocess
import sys

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_imagine import world
from mjx_imagine.cli import adapt
from mjx_imagine.config import REAL, Physics, PlanConfig
from mjx_imagine.imagination import imagine, knobs
from mjx_imagine.physics import mjx_model
from mjx_imagine.planning import calibrate
from mjx_imagine.planning.episode import run_episode

IMAGINED = Physics(gravity=9, iterations=8, ls_iterations=8)


def episode(t, real, imagined=IMAGINED, calibrate=True, seconds=8.0, **kw):
    config = PlanConfig(algo="random", generations=2, population=16, backend="cpu",
                                max_seconds=seconds, real_physics=real, imagined_physics=imagined,
                                calibrate=calibrate, **kw)
    return run_episode(t, config)


def real_move(model, data, rates):
    """One real second with `rates` -> qpos at each 50 Hz frame (50, nq)."""
    data.ctrl[:] = rates
    frames = []
    for _ in range(50):
        for _ in range(round(0.02 / model.opt.timestep)):
            mujoco.mj_step(model, data)
        frames.append(data.qpos.copy())
    return np.array(frames)


def dx_errors(record):
    return np.array([abs(m["imagined_dx"] - m["real_dx"]) for m in record["moves"]
                     if m["kind"] == "plan"])


# ------------------------------------------------------------------------------------------------
# Calibration (cpu backend)


def test_calibration_recovers_low_gravity(flat):
    record = episode(flat, Physics(gravity=4, timestep=0.0025))
    estimates = [m["calibration"]["gravity"] for m in record["moves"]]
    assert len(estimates) >= 3
    assert abs(estimates[2] - 4.0) < 0.4, estimates  # within 10% of 4 after at most three moves
    assert all(abs(g - 4.0) < 0.4 for g in estimates[2:]), estimates
    first = record["moves"][0]["calibration"]
    assert first["loss"] < 0.5 * first["loss_before"]
    err = dx_errors(record)
    # The first move was planned with gravity 9; every later one with the calibrated imagination.
    assert err[1:].mean() < 0.5 * err[0], err
    assert record["fidelity"]["trend_per_move"] < 0


def test_calibration_beats_the_mismatched_imagination(flat):
    real = Physics(gravity=4, timestep=0.0025)
    plain = dx_errors(episode(flat, real, calibrate=False))
    calibrated = dx_errors(episode(flat, real))
    assert calibrated[1:].mean() < 0.5 * plain[1:].mean(), (calibrated, plain)


# Traction's per-move best fit wobbles by about +-25% around the truth (the cheaper imagination
# slips a little differently), so it gets a factor; viscosity's drag is smooth and lands within 25%.
@pytest.mark.parametrize("knob, value, factor", [("friction", 0.3, 1.6), ("viscosity", 10.0, 1.25)])
def test_calibration_recovers_traction_and_viscosity(flat, knob, value, factor):
    real = dataclasses.replace(REAL, **{knob: value})
    record = episode(flat, real, imagined=IMAGINED, seconds=5.0)
    estimates = [m["calibration"][knob] for m in record["moves"]]
    assert all(value / factor < e < value * factor for e in estimates[1:]), estimates


def test_matched_world_keeps_its_knobs(flat):
    record = episode(flat, REAL, imagined=IMAGINED, seconds=4.0)
    last = record["moves"][-1]["calibration"]
    assert abs(last["gravity"] - 9.0) < 0.15 * 9.0
    assert last["viscosity"] < 0.5


def test_update_writes_the_estimate_into_the_cpu_imagination(flat):
    imagination = imagine.Imagination(flat, IMAGINED, "cpu", nthread=2)
    calibrator = calibrate.Calibrator(flat, IMAGINED, knobs=("gravity",), window=1)
    real = world.real_world(flat, Physics(gravity=4, timestep=0.0025))
    data = world.start(real)
    before = world.capture(data)
    rates = np.array([3.0, -3.0, 3.0, -3.0])
    frames = real_move(real, data, rates)
    out = calibrator.update(imagination, before, rates, frames)
    assert out["hypotheses"] == 3 + calibrate.LINE_LEVELS["gravity"]
    assert abs(out["gravity"] - 4.0) < 0.8
    assert out["friction"] == IMAGINED.friction and out["viscosity"] == 0.0
    assert imagination.model.opt.gravity[2] == pytest.approx(-out["gravity"])
    assert imagination.physics.gravity == pytest.approx(out["gravity"])
    json.dumps(out)  # goes into run.json as is


def test_a_frozen_move_is_skipped(flat):
    """The planner's guard hold freezes the robot without physics: nothing to learn from."""
    imagination = imagine.Imagination(flat, IMAGINED, "cpu", nthread=2)
    calibrator = calibrate.Calibrator(flat, IMAGINED)
    real = world.real_world(flat, Physics(gravity=4, timestep=0.0025))
    before = world.capture(world.start(real))
    out = calibrator.update(imagination, before, np.zeros(4), np.repeat(before.qpos[None], 50, 0))
    assert out["skipped"] and out["gravity"] == 9.0 and calibrator.moves == []
    assert imagination.physics == IMAGINED


def test_bad_calibrator_arguments(flat):
    with pytest.raises(ValueError):
        calibrate.Calibrator(flat, IMAGINED, knobs=("mass",))
    with pytest.raises(ValueError):
        calibrate.Calibrator(flat, IMAGINED, window=0)


# ------------------------------------------------------------------------------------------------
# The knobs reach the compiled models


def test_knobs_reach_the_compiled_models(flat):
    physics = Physics(gravity=4.0, viscosity=0.5, friction=0.3, timestep=0.0025)
    model = world.real_world(flat, physics)
    assert np.allclose(model.opt.gravity, [0, 0, -4.0])
    assert model.opt.viscosity == 0.5
    assert np.all(model.geom_friction[:, 0] == 0.3)
    assert model.opt.timestep == 0.0025
    mx = mjx_model.put_model(world.imagination_model(flat, dataclasses.replace(physics, timestep=0.005)))
    assert np.allclose(mx.opt.gravity, [0, 0, -4.0])
    assert float(mx.opt.viscosity) == pytest.approx(0.5)
    assert np.allclose(mx.geom_friction[:, 0], 0.3)
    assert knobs.has_fluid(mx)


def test_apply_updates_the_mjx_imagination_without_changing_its_shape(flat):
    imagination = imagine.Imagination(flat, IMAGINED, "mjx")
    assert not knobs.has_fluid(imagination.mx)
    imagination.ensure_fluid()  # once: viscosity will be calibrated
    assert knobs.has_fluid(imagination.mx)
    leaves = [(x.shape, x.dtype) for x in (imagination.mx.opt.gravity, imagination.mx.geom_friction,
                                           imagination.mx.opt.viscosity)]
    mx = imagination.mx
    imagination.set_physics(dataclasses.replace(IMAGINED, gravity=4.0, friction=0.5, viscosity=0.0))
    assert np.allclose(imagination.mx.opt.gravity, [0, 0, -4.0])
    assert np.allclose(imagination.mx.geom_friction[:, 0], 0.5)
    assert float(imagination.mx.opt.viscosity) == pytest.approx(knobs.VISCOSITY_FLOOR)
    assert knobs.has_fluid(imagination.mx)
    assert imagination.physics.viscosity == 0.0 and imagination.physics.gravity == 4.0
    assert np.allclose(imagination.model.opt.gravity, [0, 0, -4.0])
    assert [(x.shape, x.dtype) for x in (imagination.mx.opt.gravity, imagination.mx.geom_friction,
                                         imagination.mx.opt.viscosity)] == leaves
    assert mx.geom_type is imagination.mx.geom_type  # no new put_model: the same static structure


def test_mjx_calibration_update_is_one_vmapped_call(flat):
    """A tiny mjx calibration (gravity only, 5 hypotheses, one move): vmapped over model knobs."""
    imagination = imagine.Imagination(flat, IMAGINED, "mjx")
    calibrator = calibrate.Calibrator(flat, IMAGINED, knobs=("gravity",), window=1, line_levels=0)
    calibrator.lines["gravity"] = np.log([3.0, 4.0, 6.0])  # a short line: 3 cube + 3 line rows
    real = world.real_world(flat, Physics(gravity=4, timestep=0.0025))
    data = world.start(real)
    rates = np.array([3.0, -3.0, 3.0, -3.0])
    before = world.capture(data)
    frames = real_move(real, data, rates)
    size = calibrate.hypotheses_mjx._cache_size()
    out = calibrator.update(imagination, before, rates, frames)
    assert abs(out["gravity"] - 4.0) < 0.8, out
    assert out["loss"] < out["loss_before"]
    assert float(imagination.mx.opt.gravity[2]) == pytest.approx(-out["gravity"], rel=1e-5)
    assert imagination.physics.gravity == pytest.approx(out["gravity"])
    before, frames = world.capture(data), real_move(real, data, rates)
    calibrator.update(imagination, before, rates, frames)
    assert calibrate.hypotheses_mjx._cache_size() == size + 1  # compiled once for both updates


def test_with_knobs_is_traced(flat):
    mx = mjx_model.put_model(world.imagination_model(flat, IMAGINED))
    out = knobs.with_knobs(mx, jnp.array([4.0, 0.3, 1.0]))
    assert np.allclose(out.opt.gravity, [0, 0, -4.0])
    assert np.allclose(out.geom_friction[:, 0], 0.3) and np.allclose(out.geom_friction[:, 1:],
                                                                       mx.geom_friction[:, 1:])
    assert float(out.opt.viscosity) == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------------
# Command lines: bad input exits 2 with one line


def run_cli(module, *args):
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("args", [
    ("--viscosity", "-1"),
    ("--friction", "0"),
    ("--imagined-friction", "-2"),
    ("--gravity", "nan"),
    ("--gravity", "1000"),
])
def test_nonsense_knob_exits_2(args, tmp_path):
    result = run_cli("mjx_imagine.plan", "--backend", "cpu", "--out", str(tmp_path / "x"), *args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in result.stderr, lines
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("args", [
    ("--trials", "0"),
    ("--mismatch", "mass"),
    ("--terrain", "nowhere"),
    ("--backend", "tpu"),
    ("-p", "0"),
])
def test_adapt_bad_input_exits_2(args, tmp_path):
    result = run_cli("mjx_imagine.adapt", "--out", str(tmp_path / "x"), *args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, lines
    assert not (tmp_path / "x").exists()


def test_physics_rejects_nonsense():
    for bad in (dict(viscosity=-1.0), dict(friction=0.0), dict(friction=-1.0), dict(gravity=-9.0)):
        with pytest.raises(ValueError):
            Physics(**bad)


# ------------------------------------------------------------------------------------------------
# The study


def test_adapt_study_writes_its_table(flat, tmp_path, monkeypatch):
    monkeypatch.setattr(adapt, "resolve_terrain", lambda name: flat)
    out = tmp_path / "study"
    code = adapt.main(["--out", str(out), "--trials", "1", "-g", "1", "-p", "8", "--backend", "cpu",
                       "--max-seconds", "3", "--mismatch", "gravity", "--quiet"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["condition"]: r for r in summary["rows"]}
    assert set(rows) == {"matched", "mismatched", "calibrated"}
    assert all(r["trials"] == 1 for r in rows.values())
    assert (out / "table.md").read_text().count("\n") >= 4
    assert (out / "table.csv").read_text().startswith("mismatch,")
    assert (out / "adaptation.png").stat().st_size > 0
    # Resumable: a second run reuses the finished trials.
    code = adapt.main(["--out", str(out), "--trials", "1", "-g", "1", "-p", "8", "--backend", "cpu",
                       "--max-seconds", "3", "--mismatch", "gravity", "--quiet"])
    assert code == 0


def test_ctrl_c_mid_study_is_one_line_and_exit_130(tmp_path):
    from ctrl_c import interrupted

    out = tmp_path / "out"
    status, lines, seconds = interrupted("adapt", "--out", out, "--trials", "2", "-g", "1", "-p", "4",
                                         "--max-seconds", "20", "--mismatch", "gravity",
                                         after="[  1/")
    assert status == 130 and seconds < 10 and not any("Traceback" in s for s in lines), lines
    assert lines[-1] == f"python -m mjx_imagine.adapt: interrupted: {out} keeps the runs finished so " \
                        f"far; the same command goes on from them"
    assert not (out / "summary.json").exists()
