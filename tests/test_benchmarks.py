"""Smoke tests of the benchmark scripts' building blocks (the benchmarks themselves are not timed here)."""

import dataclasses
import json
import pathlib
import sys

import numpy as np
import pytest

# The scripts import their shared helpers as `_common`, from benchmarks/ on sys.path (as when run).
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "benchmarks"))

import _common  # noqa: E402
import tuning  # noqa: E402

from mjx_imagine.config import IMAGINED


def test_pymunk_robot_is_read_from_the_mjcf():
    pytest.importorskip("pymunk")
    import pymunk_baseline as pb

    spec = pb.robot_spec()
    assert spec["chassis"]["half"] == pytest.approx((0.25, 0.1)) and spec["chassis"]["mass"] == 5.0
    assert [limb["mass"] for limb in spec["limbs"]] == [0.5] * 4
    assert [limb["radius"] for limb in spec["limbs"]] == pytest.approx([0.03] * 4)
    assert sorted(limb["joint_pos"][0] for limb in spec["limbs"] if limb["parent"] == "chassis") == \
        pytest.approx([-0.2, 0.2])
    assert {limb["max_torque"] for limb in spec["limbs"]} == {30.0}


def test_pymunk_layouts_agree_and_the_gait_moves_forward():
    pytest.importorskip("pymunk")
    import pymunk_baseline as pb

    spec, flat = pb.robot_spec(), pb.terrain_spec("flat")
    state = pb.settle(spec, flat, 0.0)
    rates = np.array([[1.4, -1.4, 6.0, 5.8], [0.0, 0.0, 0.0, 0.0]])
    sep = pb.imagine_separate(spec, flat, state, rates, 4)
    shared = pb.imagine_shared(spec, flat, state, rates, 4)
    np.testing.assert_allclose(sep, shared, atol=1e-9)  # robots in one space never touch
    assert sep[0] > 0.1 and abs(sep[1]) < 0.02


def test_agreement_metrics():
    ref = np.linspace(-1, 1, 50)
    same = tuning.agreement(ref, ref, ref, ref, np.zeros(50, bool))
    assert same["spearman"] == pytest.approx(1) and same["top1"] and same["regret"] == 0
    flipped = tuning.agreement(ref, ref, -ref, -ref, np.zeros(50, bool))
    assert flipped["spearman"] == pytest.approx(-1) and not flipped["top10_hit"]
    assert flipped["regret"] == pytest.approx(2.0)


def test_tuning_smoke_run_writes_json_and_table(tmp_path):
    tuning.main(["--starts", "0,2", "--candidates", "8", "--settings", "0.01/2/4,0.005/2/2/elliptic",
                 "--reference", "0.005/8/8", "--out", str(tmp_path), "--no-cache"])
    doc = json.loads((tmp_path / "tuning.json").read_text())
    assert {r["role"] for r in doc["rows"]} == {"reference", "floor", "real", "grid"}
    table = (tmp_path / "table.md").read_text()
    assert "dt 0.01, it 2, ls 4, pyr" in table and "dt 0.005, it 2, ls 2, ell" in table


def test_settings_carry_contact_caps_into_physics():

    s = tuning.parse_setting("0.005/4/4/pyramidal/16/24")
    assert s.capped and s.key == "0.005/4/4/pyramidal/16/24" and "caps 16/24" in s.label
    p = s.physics()
    assert (p.iterations, p.max_geom_pairs, p.max_contact_points) == (4, 16, 24)
    plain = tuning.parse_setting("0.005/4/4")
    assert not plain.capped and plain.key == "0.005/4/4/pyramidal"
    with pytest.raises(ValueError):
        tuning.parse_setting("0.005/4/4/pyramidal/16")
    paired = tuning.parse_setting("0.005/4/4/pyramidal/16/8/box-box=4+capsule-box=8")
    assert paired.key == "0.005/4/4/pyramidal/16/8/box-box=4+capsule-box=8"
    assert paired.physics().pair_caps == (("box-box", 4), ("capsule-box", 8))
    assert paired.physics().planar == ()
    box_only = tuning.parse_setting("0.005/4/4/pyramidal/16/8/planar/box-box=4+capsule-box=8").physics()
    assert box_only.planar == ("box-box",)
    current = tuning.parse_setting("0.005/4/4/pyramidal/16/8/allplanar/box-box=4+capsule-box=8")
    assert current.physics() == dataclasses.replace(IMAGINED, mjx_solver=())  # as C MuJoCo runs it
    assert current.key == tuning.CURRENT.key and tuning.CURRENT.physics() == current.physics()
    assert "planar contacts" in current.label
    on_mjx = tuning.parse_setting("0.005/3/1/pyramidal/16/8/allplanar/box-box=4+capsule-box=8")
    assert on_mjx.physics() == IMAGINED.on_mjx and on_mjx.key == tuning.CURRENT_MJX.key
    assert _common.imagination_physics("0.005/3/1/16/8/allplanar/unrolled:cholesky/box-box=4+capsule-box=8") == IMAGINED.on_mjx
    library = _common.imagination_physics("0.005/3/1/16/8/allplanar/box-box=4+capsule-box=8")
    assert library == dataclasses.replace(IMAGINED.on_mjx, unrolled=())
    both = _common.imagination_physics("0.005/3/1/16/8/unrolled:dot+cholesky")
    assert both.unrolled == ("cholesky", "dot")
    assert _common.imagination_physics("0.005/4/4/16/8/planar/unrolled:cholesky/box-box=4+capsule-box=8") == box_only
    for bad in ("0.005/4/4/box-box=4", "0.005/4/4/pyramidal/16/8/box-box"):
        with pytest.raises(ValueError):
            tuning.parse_setting(bad).physics()


def test_mjx_rule_judges_by_the_mjx_accuracy():
    def row(key, cpu_spearman, mjx_spearman, isps, top10=1.0):
        s = tuning.parse_setting(key)
        acc = {"flagged": 0.0, "top10_hit": top10}
        return {"key": s.key, "role": "grid", "label": s.label, "iterations": s.iterations,
                "ls_iterations": s.ls_iterations, "spearman": cpu_spearman, "mjx_isps": isps, **acc,
                "mjx": {"agreement": acc | {"spearman": mjx_spearman}}}

    current = tuning.CURRENT_MJX
    rows = [row(current.key, 0.99, 0.99, 1000.0),
            # twice as fast and as good on the cpu columns, but the mjx backend ranks worse
            row("0.01/4/4/pyramidal/16/24", 0.98, 0.95, 2000.0)]
    assert tuning.recommend(rows, "mjx_isps")["key"] == current.key
    rows[1]["mjx"]["agreement"]["spearman"] = 0.985
    assert tuning.recommend(rows, "mjx_isps")["key"] == "0.01/4/4/pyramidal/16/24"


def test_scaling_cycle_wall_leaves_out_runs_that_compiled():
    import scaling

    rows = [{"cycle_wall_seconds": 5.0, "includes_compile": True}, {"cycle_wall_seconds": 1.0},
            {"cycle_wall_seconds": 2.0, "includes_compile": False}]
    assert scaling.cycle_wall(rows) == pytest.approx(1.5)
    assert scaling.cycle_wall(rows[:1]) == pytest.approx(5.0)  # nothing else to go by


def test_throughput_smoke_run_compares_physics_settings(tmp_path):
    import rollout_throughput

    out = tmp_path / "rows.json"
    rollout_throughput.main(["--backends", "cpu", "--populations", "4", "--terrains", "flat",
                             "--physics", "default,0.005/8/8/-1/-1", "--repeats", "1", "--raw",
                             "--threads", "1", "--json", str(out)])
    rows = json.loads(out.read_text())["rows"]
    assert [(r["physics"], r["solver"]) for r in rows] == [("default", "4/4"), ("0.005/8/8/-1/-1", "8/8")]
    assert all(r["isps"] > 0 and r["vs_raw"] > 0 for r in rows)


def test_interleaved_smoke_run_times_settings_round_by_round(tmp_path):
    import interleaved

    out = tmp_path / "rows.json"
    interleaved.main(["--backend", "cpu", "--terrain", "flat", "--population", "4", "--rounds", "2",
                      "--physics", "default,0.005/8/8/-1/-1", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert np.array(doc["walls"]).shape == (2, 2) and [r["solver"] for r in doc["rows"]] == ["4/4", "8/8"]
    base, other = doc["rows"]
    assert base["ratio_median"] == 1.0 and other["ratio_min"] <= other["ratio_median"] <= other["ratio_max"]
    assert base["spearman_vs_first"] == pytest.approx(1.0) and base["max_dfitness_vs_first"] == 0.0
    # more solver iterations on flat ground, where 4 already converge: the same ranking, within a mm
    assert other["spearman_vs_first"] == pytest.approx(1.0) and other["max_dfitness_vs_first"] < 1e-3
    assert all(r["isps"] > 0 and r["steps_per_s"] == pytest.approx(r["isps"] * 200) and r["compile_s"] >= 0
               for r in doc["rows"])


def test_scaling_smoke_run_writes_rows_table_and_figure(tmp_path, capsys):
    import scaling

    argv = ["--backend", "cpu", "--populations", "4", "--terrains", "flat", "--trials", "1",
            "-g", "1", "--max-seconds", "2", "--out", str(tmp_path)]
    scaling.main(argv)
    rows = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["real_seconds"] <= 2.0 + 1e-9 and rows[0]["compile_seconds"] >= 0
    assert (tmp_path / "scaling.png").read_bytes()[:4] == b"\x89PNG"
    scaling.main(argv)  # a rerun resumes: nothing new
    log = (tmp_path / "runs.jsonl").read_text()
    assert len(log.splitlines()) == 1
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:  # other settings are refused, not mixed in
        scaling.main([*argv, "-g", "2"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "generations differ" in err and err.count("\n") == 1
    assert (tmp_path / "runs.jsonl").read_text() == log


def test_step_profile_counts_kernels_outside_fused_computations():
    import step_profile

    hlo = """HloModule m
%fused_computation (p: f32[4]) -> f32[4] {
  %a = f32[4]{0} add(f32[4]{0} %p, f32[4]{0} %p)
  %b = f32[4]{0} copy(f32[4]{0} %a)
}
ENTRY %main (x: f32[4]) -> f32[4] {
  %f1 = f32[4]{0} fusion(f32[4]{0} %x), kind=kLoop, calls=%fused_computation
  %c = f32[4]{0} custom-call(f32[4]{0} %f1), custom_call_target="cublas"
  %f2 = f32[4]{0} fusion(f32[4]{0} %c), kind=kLoop, calls=%fused_computation
  %t = (f32[4]) tuple(f32[4]{0} %f2)
}
"""
    assert step_profile.kernel_count(hlo) == 3  # two fusions and a library call; fused ops are inside


def test_step_profile_loop_nudges_are_numerically_a_no_op():
    import jax
    import jax.numpy as jnp
    import step_profile

    def fn(m, d, s):
        return {"x": jnp.sin(d["x"]) * m, "n": d["n"] + 1}, s + 1

    d = {"x": jnp.linspace(-3, 3, 7, dtype=jnp.float32), "n": jnp.arange(7)}
    out, s = step_profile.looped(fn, 5, jax, jnp)(2.0, d, jnp.int32(0))
    # every iteration starts again from d (nudged by at most 4e-30): the loop repeats one call
    np.testing.assert_allclose(np.asarray(out["x"]), np.asarray(jnp.sin(d["x"]) * 2.0), rtol=1e-7, atol=1e-28)
    np.testing.assert_array_equal(np.asarray(out["n"]), np.arange(7) + 1)
    assert int(s) == 1


def test_settings_carry_the_chassis_collider():

    s = tuning.parse_setting("0.005/4/4/pyramidal/16/24/capsule")
    assert s.key == "0.005/4/4/pyramidal/16/24/capsule" and "capsule chassis" in s.label
    assert s.physics().chassis == "capsule"
    assert tuning.parse_setting("0.005/4/4/pyramidal/16/24").physics().chassis == "box"
    with pytest.raises(ValueError, match="chassis"):
        tuning.parse_setting("0.005/4/4/pyramidal/16/24/sphere")


def test_grid_schedule_replays_the_stacked_runner():
    import grid_schedule

    rows = [{"key": "a", "planned_moves": 3, "generations": 2, "population": 5},
            {"key": "b", "planned_moves": 1, "generations": 4, "population": 30}]
    s = grid_schedule.schedule(rows, floor=8)
    # a is live for 3 x (2 + 1) = 9 calls, b for 1 x (4 + 1) = 5.
    assert (s["calls"], s["robots"], s["longest"]) == (9, 35, "a")
    assert s["live"].tolist() == [35] * 5 + [5] * 4
    assert s["axis"].tolist() == [35] * 5 + [8] * 4  # never more than every robot; the floor below
    assert grid_schedule.cost(s["axis"], {8: 1.0, 35: 2.0}) == pytest.approx(5 * 2.0 + 4 * 1.0)
    # Size 8 compiles (3 s) behind 35 while 35's five calls run: only the first compilation waits.
    assert grid_schedule.wall(s["axis"], {8: 1.0, 35: 2.0}, 3.0, [35, 8]) == pytest.approx(3 + 14)
    # At 12 s it is ready at 24, 2 s after the five calls end (12 + 10): without the fallback to a
    # ready larger program, size 8's calls wait for it.
    assert grid_schedule.wall(s["axis"], {8: 1.0, 35: 2.0}, 12.0, [35, 8],
                              fallback=False) == pytest.approx(24 + 4)


def test_grid_schedule_replays_admission_longest_first():
    import grid_schedule

    # a: g = 2, 3 moves (9 calls); b: g = 4, 1 move (5 calls); c: g = 30, 1 move (31 calls)
    rows = [{"key": "a", "planned_moves": 3, "generations": 2, "population": 5},
            {"key": "b", "planned_moves": 1, "generations": 4, "population": 30},
            {"key": "c", "planned_moves": 1, "generations": 30, "population": 10}]
    s = grid_schedule.schedule(rows, floor=8, admit=40)
    # c first (g = 30), then b (10 + 30 fits 40); a waits until b ends at call 5
    assert s["start"] == [5, 0, 0]
    assert s["live"].tolist() == [40] * 5 + [15] * 9 + [10] * 17
    assert (s["calls"], s["longest"]) == (31, "c")
    # a planned move is executed beside its cycle's last call: b at call 4, c at 30, a at 7, 10, 13
    assert np.flatnonzero(s["moves"]).tolist() == [4, 7, 10, 13, 30]
    every = grid_schedule.schedule(rows, floor=8)
    assert every["start"] == [0, 0, 0] and every["live"][:5].tolist() == [45] * 5
    assert grid_schedule.schedule(rows, floor=8, admit=1)["start"] == [36, 31, 0]  # one at a time


def test_grid_schedule_runs_on_a_larger_ready_program():
    import grid_schedule

    axis = np.array([35] * 5 + [8] * 4)
    # Size 8 is ready at 24 s (12 s behind 35): calls 6 runs on 35 from 22 to 24, then 8's three.
    assert grid_schedule.wall(axis, {8: 1.0, 35: 2.0}, 12.0, [35, 8]) == pytest.approx(24 + 3)
    assert grid_schedule.wall(axis, {8: 1.0, 35: 2.0}, 12.0, [35, 8], fallback=False) == pytest.approx(28)
    times = []
    assert grid_schedule.wall(axis, {8: 1.0, 35: 2.0}, 3.0, [35, 8], np.array([0] * 8 + [2]), 0.5,
                              times=times) == pytest.approx(3 + 14 + 1)
    assert times[0] == pytest.approx(5) and len(times) == 9


def test_grid_schedule_refuses_bad_arguments(tmp_path, capsys):
    import grid_schedule

    rows = tmp_path / "trials.jsonl"
    rows.write_text('{"key": "a", "planned_moves": 1, "generations": 2, "population": 5}\n')
    for bad in (["--add", "30x5/flat/0/de"], ["--add", "flat/0/de=3"], ["--admit", "0"], ["--admit", "x"]):
        with pytest.raises(SystemExit) as e:
            grid_schedule.main([str(rows), *bad])
        assert e.value.code == 2
    assert grid_schedule.main([str(rows), "--add", "30x5/flat/0/de=2", "--admit", "all,8"]) == 0
    out = capsys.readouterr().out
    assert "admit all: 2 runs, 10 robots, 62 calls (last to end: 30x5/flat/0/de)" in out
    assert "admit 8:" in out
    assert grid_schedule.main([str(tmp_path / "none.jsonl")]) == 2


def test_real_moves_smoke(tmp_path, capsys):
    import real_moves

    out = tmp_path / "moves.json"
    assert real_moves.main(["--terrains", "flat", "--moves", "2", "--threads", "1,2", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["way"], r["threads"]) for r in rows] == [
        ("stepwise", 1), ("rollout", 1), ("rollout, many episodes", 1), ("rollout, many episodes", 2)]
    assert all(r["moves_per_s"] == pytest.approx(1000 / r["ms_per_move"]) for r in rows)  # one unit
    assert real_moves.main(["--moves", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err


def test_compile_ahead_refuses_bad_sizes(capsys):
    import compile_ahead

    for bad in (["--episodes", "0"], ["--length", "-1"]):
        assert compile_ahead.main(bad) == 2
        assert "must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        compile_ahead.main(["--terrain", "moon"])
    assert e.value.code == 2 and "invalid choice: 'moon'" in capsys.readouterr().err


def test_warp_throughput_refuses_bad_input(capsys):
    import warp_throughput

    for bad, words in ((["--repeats", "0"], "--repeats must be positive"),
                       (["--populations", "0"], "--populations must be positive"),
                       (["--check", "-1"], "--check must be 0 or more"),
                       (["--terrains", "moon"], "unknown terrain 'moon'")):
        with pytest.raises(SystemExit) as e:
            warp_throughput.main(bad)
        err = capsys.readouterr().err
        assert e.value.code == 2 and words in err and err.count("\n") == 1


def test_warp_throughput_names_the_missing_extra(capsys, monkeypatch):
    from mjx_imagine.physics import mjx_model

    monkeypatch.setattr(mjx_model.import_mjx().warp, "WARP_INSTALLED", False)
    import warp_throughput

    with pytest.raises(SystemExit) as e:
        warp_throughput.main(["--terrains", "flat"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "warp-lang is not installed" in err and err.count("\n") == 1


def test_setting_strings_are_refused_in_one_line(capsys, tmp_path):
    import box_box
    import interleaved
    import rollout_throughput

    cases = ((rollout_throughput.main, ["--physics", "0.005/4/4/16/8/foo"], "chassis = 'foo'"),
             (interleaved.main, ["--physics", "default"], "two or more --physics settings"),
             (interleaved.main, ["--physics", "default,0.005/4"], "a setting is default or"),
             (rollout_throughput.main, ["--physics", "0.005/4"], "a setting is default or"),
             (tuning.main, ["--quick", "--settings", "0.005/4/4/pyramidal/16/8/foo", "--out", str(tmp_path)],
              "chassis must be box, capsule, planar or allplanar"),
             (box_box.main, ["--variants", "foo"], "--variants must be some of mjx, planar, allplanar"))
    for main, argv, words in cases:
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and words in err and err.count("\n") == 1, err
    assert not any(tmp_path.iterdir())  # refused before anything was written


@pytest.mark.parametrize("argv, words", [(["--lanes", "3"], "a power of two"), (["--lanes", "eight"], "a power of two"),
                                         (["--populations", "0"], "must be positive"),
                                         (["--terrains", "moon"], "unknown terrain 'moon'")])
def test_fused_profile_refuses_bad_input(argv, words, capsys):
    import fused_profile

    with pytest.raises(SystemExit) as e:
        fused_profile.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and words in err and err.count("\n") == 1, err


@pytest.mark.parametrize("argv", [["--terrains", "nowhere"], ["--populations", "0"]])
def test_startup_refuses_bad_input(argv, capsys):
    import startup

    with pytest.raises(SystemExit) as e:
        startup.main(argv)
    assert e.value.code == 2 and capsys.readouterr().err.startswith("startup: ")


def test_elliptic_settings_build_an_elliptic_imagination():
    import mujoco

    physics = tuning.parse_setting("0.005/2/2/elliptic").physics()
    assert physics.cone == "elliptic" and tuning.setting_of(physics).key == "0.005/2/2/elliptic"
    im = tuning.make_imagination(_common.course("flat"), tuning.parse_setting("0.005/2/2/elliptic"), "cpu", 1)
    try:
        assert im.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    finally:
        im.close()


def test_soak_smoke_run_counts_cycles_crashes_and_memory(tmp_path):
    import soak

    out = tmp_path / "soak.json"
    code = soak.main(["--cycles", "3", "--warmup", "1", "--terrains", "flat", "--length", "1.5",
                      "--max-seconds", "4", "--margin", "1.0", "--json", str(out)])
    row = json.loads(out.read_text())["rows"][0]
    assert code == 0 and row["crashes"] == 0 and row["cycles"] >= 3 and row["episodes"] >= 1
    assert 0 < row["rss_start_mb"] and 0 < row["rss_end_mb"] and row["flat"]
