"""The repeatability study (Sect. IV) and the guards against explosive physics."""

import copy
import json
import math

import mujoco
import numpy as np
import pytest

from mjx_imagine import constants, terrain, world
from mjx_imagine.cli import consistency as command
from mjx_imagine.config import REAL
from mjx_imagine.physics import guards, mjx_model
from mjx_imagine.studies.consistency import analysis, runs, scene
from mjx_imagine.studies.consistency.study import OUTPUTS

PX = constants.PIXELS_PER_METRE


@pytest.fixture(scope="module")
def setup():
    """The study's model and start state on the rectangles terrain."""
    _, model, start = scene.study_setup(scene.study_terrain("rectangles"), REAL, 0)
    return model, start


def test_start_state_has_a_limb_on_an_obstacle(setup):
    model, start = setup
    assert start.touches_obstacle
    assert scene.limb_contacts(model, start.data).sum() >= 1


def test_crop_keeps_every_obstacle_within_reach():
    whole = scene.study_terrain("rectangles")
    terrain, model, start = scene.study_setup(whole, REAL, 0)
    assert 0 < len(terrain.obstacles) < len(whole.obstacles)
    x = start.data.qpos[0]
    for o in whole.obstacles:
        if o.x_extent[1] > x - scene.REACH and o.x_extent[0] < x + scene.REACH:
            assert o in terrain.obstacles


def test_full_reset_gives_100_bitwise_identical_repeats_on_cpu(setup):
    model, start = setup
    touched = 0
    for rates in scene.trial_rates(0, 3):
        rec = runs.run_cpu(model, start, rates, 100, "full")
        assert rec.pose.shape == (100, runs.FRAMES + 1, 3)
        for a in (rec.pose, rec.angles, rec.contacts):
            assert np.array_equal(a, np.broadcast_to(a[:1], a.shape))  # bitwise, every frame
        touched += rec.contacts[:, 1:].sum()
        assert not rec.guard.any()
        stats = analysis.trial_stats(rec, rates)
        assert stats["identical"] and stats["distinct_outcomes"] == 1
        assert stats["dx_std_px"] == 0.0 and stats["dx_range_px"] == 0.0
        # and the running data object matches a brand new one started from the same state
        fresh = mujoco.MjData(model)
        state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(model, start.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_setState(model, fresh, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        fresh.ctrl[:] = rates
        for _ in range(round(constants.MOVE_SECONDS / model.opt.timestep)):
            mujoco.mj_step(model, fresh)
        assert fresh.qpos[0] - start.data.qpos[0] == rec.dx[0]
    assert touched > 0  # limbs touched things during the moves: contacts were exercised


def _spy(monkeypatch):
    calls = {"mj_step": 0, "mj_setState": 0}
    step, set_state = mujoco.mj_step, mujoco.mj_setState

    def counted_step(*a):
        calls["mj_step"] += 1
        return step(*a)

    def counted_set(*a):
        calls["mj_setState"] += 1
        return set_state(*a)

    monkeypatch.setattr(mujoco, "mj_step", counted_step)
    monkeypatch.setattr(mujoco, "mj_setState", counted_set)
    return calls


@pytest.mark.parametrize("solver", ["newton", "pgs"])
def test_partial_reset_spread_comes_from_real_repeats(setup, monkeypatch, solver):
    model, start = setup
    m = copy.copy(model)
    m.opt.solver = runs.SOLVERS[solver]
    rates = scene.trial_rates(0, 3)
    R = 6
    steps = round(constants.MOVE_SECONDS / m.opt.timestep)
    calls = _spy(monkeypatch)
    recs = [runs.run_cpu(m, start, r, R, "partial") for r in rates]
    # R one-second simulations per trial; the full state was set only before repeat 0, later repeats
    # continued in the same data object with only qpos and qvel written back
    assert calls["mj_step"] == len(rates) * R * steps
    assert calls["mj_setState"] == len(rates)
    stats = analysis.run_stats(recs, rates)
    assert stats["simulations"] == len(rates) * R
    for rec, t in zip(recs, stats["trials"]):
        assert t["repeats"] == R
        dev = (rec.dx - rec.dx[0]) * PX
        assert t["dx_std_px"] == float(np.std(dev)) and math.isfinite(t["dx_std_px"])
        assert t["dx_range_px"] == float(np.ptp(dev))
        assert t["distinct_outcomes"] == len({p.tobytes() for p in
                                              np.concatenate([rec.pose, rec.angles], 2)[:, -1]})
    # repeat 0 is the full reset's simulation in every mode
    full = runs.run_cpu(m, start, rates[0], 1, "full")
    assert np.array_equal(full.pose[0], recs[0].pose[0])
    # the run's largest spread is that of the trials' repeats, not a figure of its own
    assert stats["max_dx_std_px"] == max(t["dx_std_px"] for t in stats["trials"])


def test_perturbed_repeats_differ(setup):
    model, start = setup
    rec = runs.run_cpu(model, start, scene.trial_rates(0, 1)[0], 4, "perturbed")
    assert analysis.trial_stats(rec, np.zeros(4))["distinct_outcomes"] == 4


# ------------------------------------------------------------------------------------------------
# guards


def _variant(model, kv=None, forcerange=None, solref=None):
    m = copy.copy(model)
    if kv is not None:
        m.actuator_gainprm[:, 0] = kv
        m.actuator_biasprm[:, 2] = -kv
        m.actuator_forcerange[:] = [-1e9, 1e9]
    if forcerange is not None:
        m.actuator_forcerange[:] = [-forcerange, forcerange]
    if solref is not None:
        m.geom_solref[:] = solref
    return m


UNSTABLE = {  # configuration -> the guard that must trip
    "absurd kv": (dict(kv=1e4), "speed"),
    "tiny force range": (dict(forcerange=0.5), "saturation"),
    "mushy contacts": (dict(solref=(0.3, 1.0)), "penetration"),
}
RATES = np.array([6.0, -6.0, 6.0, -6.0])


def _cpu_move(m, start, rates=RATES):
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, start.data, state, spec)
    mujoco.mj_setState(m, d, state, spec)
    d.ctrl[:] = rates
    saturated = guards.fresh(m)
    for _ in range(round(constants.MOVE_SECONDS / m.opt.timestep)):
        mujoco.mj_step(m, d)
        ok, reason, saturated = guards.check(m, d, saturated)
        if not ok:
            return reason
    return None


def test_guard_quiet_on_the_normal_robot(setup):
    model, start = setup
    for rates in scene.trial_rates(1, 5):
        assert _cpu_move(model, start, rates) is None


@pytest.mark.parametrize("name", list(UNSTABLE))
def test_guard_trips_on_unstable_configuration_cpu(setup, name):
    model, start = setup
    edit, reason = UNSTABLE[name]
    why = _cpu_move(_variant(model, **edit), start)
    assert why is not None and why.startswith(reason), why


def test_guard_trips_on_nonfinite_and_on_a_diverged_reset():
    m = world.real_world(terrain.flat())
    d = world.start(m)
    ok, why, _ = guards.check(m, d, guards.fresh(m))
    assert ok and why is None
    d.qvel[2] = np.nan
    ok, why, _ = guards.check(m, d, guards.fresh(m))
    assert not ok and why.startswith("nonfinite")
    d = world.start(m)
    d.qacc_warmstart[:] = 0
    d.qvel[:] = 1e30  # C MuJoCo resets the simulation: the state looks finite again
    mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos))
    ok, why, _ = guards.check(m, d, guards.fresh(m))
    assert not ok and why.startswith("nonfinite")


def test_saturation_needs_a_continuous_half_second():
    m = world.real_world(terrain.flat())
    d = world.start(m)
    d.actuator_force[:] = m.actuator_forcerange[:, 1]
    steps = guards.fresh(m)
    limit = round(guards.SATURATION_SECONDS / m.opt.timestep)
    for _ in range(limit):
        ok, _, steps = guards.check(m, d, steps)
        assert ok
    ok, why, steps = guards.check(m, d, steps)
    assert not ok and why.startswith("saturation")
    d.actuator_force[:] = 0.0  # a break resets the count
    ok, _, steps = guards.check(m, d, steps)
    assert ok and not steps.any()


# ------------------------------------------------------------------------------------------------
# mjx: one compilation for the module (batch of 2 robots, model values traced)


@pytest.fixture(scope="module")
def mjx_study(setup):
    model, start = setup
    return runs.MjxStudy(model, start)


@pytest.mark.slow  # its study compiles (36 s on 2 cores); the cpu backend's repeats run, and mjx's flags below
def test_mjx_full_reset_repeats_identical_and_close_to_cpu(setup, mjx_study):
    model, start = setup
    rates = scene.trial_rates(0, 2)
    recs = mjx_study.run(rates, 2, "full")
    for rec, r in zip(recs, rates):
        assert np.array_equal(rec.pose[0], rec.pose[1])
        assert not rec.guard.any()
        cpu = runs.run_cpu(model, start, r, 1, "full")
        assert abs(rec.dx[0] - cpu.dx[0]) * PX < 2.0  # float32 MJX within 2 px of float64 C
    gap = analysis.gap_stats([runs.run_cpu(model, start, r, 1, "full") for r in rates], recs)
    assert len(gap["trials"]) == 2 and gap["max_abs_dx_diff_px"] < 2.0


@pytest.mark.slow  # a compile per variant (35 s on 2 cores); the guards on the cpu backend above
@pytest.mark.parametrize("name", list(UNSTABLE))
def test_guard_trips_on_unstable_configuration_mjx(setup, mjx_study, name):
    model, start = setup
    edit, reason = UNSTABLE[name]
    study = runs.MjxStudy(_variant(model, **edit), start)
    rec = study.run(np.stack([RATES, RATES]), 1, "full")[0]
    assert guards.REASONS[int(rec.guard[0])] == reason


def test_mjx_step_flags_nonfinite(setup):
    import jax.numpy as jnp

    model, start = setup
    mjx = mjx_model.import_mjx()
    mx = mjx.put_model(model)
    d = mjx.put_data(model, start.data)
    sat = jnp.zeros(model.nu, jnp.int32)
    code, _ = guards.step_flags(mx, d, sat)
    assert int(code) == guards.OK
    code, _ = guards.step_flags(mx, d.replace(qvel=d.qvel.at[0].set(jnp.nan)), sat)
    assert guards.REASONS[int(code)] == "nonfinite"
    code, _ = guards.step_flags(mx, d.replace(qvel=d.qvel.at[0].set(99.0)), sat)
    assert guards.REASONS[int(code)] == "speed"
    assert float(guards.penetration(d)) <= 0.0


# ------------------------------------------------------------------------------------------------
# the command line


def test_cli_tiny_run_writes_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    rc = command.main(["--out", str(out), "--trials", "2", "--repeats", "3", "--backends", "cpu",
                 "--sweep-moves", "2"])
    assert rc == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(set(OUTPUTS) | {"notes.txt"})
    assert (out / "notes.txt").read_text() == "keep me"
    for name in OUTPUTS:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    s = json.loads((out / "summary.json").read_text())
    assert set(s["runs"]) == {f"{e}/{m}" for e in ("cpu", "cpu-pgs") for m in runs.MODES}
    for run in s["runs"].values():
        assert run["simulations"] == 6 and len(run["trials"]) == 2
        assert all(math.isfinite(t["dx_std_px"]) for t in run["trials"])
    assert s["runs"]["cpu/full"]["trials_identical"] == 2
    assert len(s["forcerange_sweep"]) == len(analysis.FORCERANGES)
    md = (out / "summary.md").read_text()
    assert "Is MuJoCo's motion repeatable?" in md and "Not measured on this CPU machine" in md
    err = capsys.readouterr().err
    assert "cpu full: trial 2/2" in err


@pytest.mark.parametrize("args, words", [
    (["--trials", "0"], "--trials"),
    (["--repeats", "1"], "at least 2"),
    (["--backends", "gpu"], "unknown backend gpu"),
    (["--modes", "half"], "unknown mode half"),
    (["--terrain", "nowhere"], "unknown terrain"),
    (["--terrain", "missing.json"], "does not exist"),
    (["--cpu-solvers", "pgs"], "must include newton"),
    (["--seed", "-1"], "--seed"),
])
def test_cli_refuses_bad_input(tmp_path, capsys, args, words):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        command.main(["--out", str(out), "--backends", "cpu"] + args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists()


def test_cli_refuses_an_out_path_that_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(SystemExit) as e:
        command.main(["--out", str(f)])
    assert e.value.code == 2
    assert "is a file" in capsys.readouterr().err
    assert f.read_text() == "x"


def test_servo_saturation_from_states_matches_the_engine(setup):
    """The cpu imagination only has states (mujoco.rollout): saturation computed from ctrl and qvel
    must agree with C MuJoCo's own actuator forces, step by step."""
    model, start = setup
    for forcerange in (0.5, 30.0):
        m = _variant(model, forcerange=forcerange)
        d = copy.copy(start.data)
        d.ctrl[:] = RATES
        engine, qvel = [], []
        for _ in range(300):
            qvel.append(d.qvel.copy())  # the force of a step comes from the velocity before it
            mujoco.mj_step(m, d)
            engine.append(guards.saturated(m, d))
        engine = np.array(engine)
        states = guards.servo_saturation(m, np.broadcast_to(RATES, (300, 4)), np.array(qvel))
        assert np.array_equal(engine, states)
        assert guards.saturated_too_long(states, m.opt.timestep) == (forcerange < 1)


def test_saturated_too_long_counts_continuous_steps_only():
    dt = 0.0025
    limit = round(guards.SATURATION_SECONDS / dt)
    s = np.zeros((3, 2 * limit + 10, 4), bool)
    s[0, :limit, 1] = True  # exactly 0.5 s: not too long
    s[1, :limit + 1, 2] = True  # just over
    s[2, :limit, 0] = True  # two stretches split by a break
    s[2, limit + 1:2 * limit + 1, 0] = True
    assert guards.saturated_too_long(s, dt).tolist() == [False, True, False]


def test_gpu_runs_are_merged_into_a_cpu_summary(tmp_path, capsys):
    main, gpu, empty = tmp_path / "main", tmp_path / "gpu", tmp_path / "empty"
    assert command.main(["--out", str(main), "--trials", "2", "--repeats", "2", "--backends", "cpu",
                   "--modes", "full", "--cpu-solvers", "newton", "--sweep-moves", "0"]) == 0
    summary = json.loads((main / "summary.json").read_text())
    # A GPU study's summary (as `--backends mjx` on a GPU writes it), made from this one.
    other = json.loads(json.dumps(summary))
    other["config"] |= {"device": "Test GPU", "xla_flags": "--xla_gpu_deterministic_ops=true"}
    other["gpu_run_to_run"] = {"mjx/full": {"trials_identical": 1, "trials": 2, "max_abs_dx_diff_px": 0.25}}
    other["runs"] = {"mjx/full": summary["runs"]["cpu/full"]}
    gpu.mkdir()
    (gpu / "summary.json").write_text(json.dumps(other))
    empty.mkdir()
    (empty / "summary.json").write_text(json.dumps(summary))
    before = (main / "summary.md").read_text()

    with pytest.raises(SystemExit) as e:
        command.main(["--out", str(main), "--gpu-runs", str(empty)])
    assert e.value.code == 2 and "no GPU run-to-run results" in capsys.readouterr().err
    assert (main / "summary.md").read_text() == before  # nothing rewritten

    assert command.main(["--out", str(main), "--gpu-runs", str(gpu)]) == 0
    md = (main / "summary.md").read_text()
    assert "Not measured" not in md
    assert "On Test GPU (XLA_FLAGS=--xla_gpu_deterministic_ops=true" in md
    assert "1/2 trials bitwise identical between two runs, largest dx difference 0.25 px" in md
    merged = json.loads((main / "summary.json").read_text())
    assert merged["runs"] == summary["runs"] and merged["gpu_runs"][0]["device"] == "Test GPU"


def test_ctrl_c_mid_study_is_one_line_and_exit_130(tmp_path):
    from ctrl_c import interrupted

    out = tmp_path / "out"
    status, lines, seconds = interrupted("consistency", "--out", out, "--trials", "50", "--repeats",
                                         "2", "--backends", "cpu", "--sweep-moves", "0",
                                         after="cpu full")
    assert status == 130 and seconds < 10 and not any("Traceback" in s for s in lines), lines
    assert lines[-1] == f"python -m mjx_imagine.consistency: interrupted: nothing written to {out}"
    assert not (out / "summary.json").exists()
