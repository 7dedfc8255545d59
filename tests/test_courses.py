"""Hand-written courses (issue #38): a file of kind custom with boxes, spheres and capsules, checked
on load (each breach one line), drawn, planned on and run in trials as the same course every trial;
a wall too tall to climb ends at the time cap with its stuck events in a whole run.json. The cpu
backend, tiny sizes."""

import json

import mujoco
import numpy as np
import pytest

from mjx_imagine import terrain, world
from mjx_imagine.cli import plan as plan_cli
from mjx_imagine.cli import terrain as terrain_cli
from mjx_imagine.cli import trials as trials_cli
from mjx_imagine.errors import TerrainError
from mjx_imagine.imagination import window as windowing

MIXED = {"format": terrain.FORMAT, "name": "mixed", "kind": "custom", "seed": 0, "length": 3.0,
         "obstacles": [{"shape": "box", "x": 1.4, "z": 0.05, "size": [0.15, 0.05]},
                       {"shape": "sphere", "x": 2.0, "z": 0.0, "size": [0.12]},
                       {"shape": "capsule", "x": 2.5, "z": 0.04, "size": [0.06, 0.2]}]}
TINY = ["--backend", "cpu", "-p", "4", "-g", "1"]


def course_file(tmp_path, course=MIXED, name="mixed.json"):
    path = tmp_path / name
    path.write_text(json.dumps(course))
    return path


def test_a_custom_course_loads_its_capsules_and_the_worlds_build_them(tmp_path):
    t = terrain.load(course_file(tmp_path))
    capsule = t.obstacles[2]
    assert t.kind == "custom" and capsule.shape == "capsule" and capsule.x_extent == pytest.approx((2.24, 2.76))
    assert terrain.loads(terrain.dumps(t), "again") == t
    model = world.real_world(t)
    g = model.geom("obstacle2")
    assert g.size[:2] == pytest.approx([0.06, 0.2]) and np.allclose(model.geom_aabb[g.id, 3:], [0.06, 0.06, 0.26])
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    axis = data.geom_xmat[g.id].reshape(3, 3)[:, 2]  # a capsule's axis is its own z
    assert np.allclose(np.abs(axis), [1, 0, 0], atol=1e-9)  # lying along x


def test_the_window_places_capsules_in_their_own_slots(tmp_path):
    t = terrain.load(course_file(tmp_path))
    slots = windowing.slots_for(t)
    assert slots == (1, 1, 1)
    model = world.imagination_model(windowing.slot_terrain(t, slots))
    w = windowing.Window(t, model)
    fields = w.fields(2.5)
    g = w.capsule_ids[0]
    assert tuple(fields["geom_pos"][g]) == (2.5, 0.0, 0.04) and tuple(fields["geom_size"][g][:2]) == (0.06, 0.2)
    assert fields["geom_rbound"][g] == pytest.approx(0.26)
    far = w.fields(40.0)  # nothing within reach: every slot parked below the floor
    assert far["geom_pos"][g][2] == windowing.PARK_Z


def _bad(**change):
    d = json.loads(json.dumps(MIXED))
    obstacles = change.pop("obstacles", None)
    if obstacles is not None:
        d["obstacles"] = obstacles
    return d | change


BAD = [
    (_bad(obstacles=[{"shape": "box", "x": 0.5, "z": 0.1, "size": [0.2, 0.1]}]), "obstacle 0 (box from x = 0.3 to 0.7 m) overlaps the start area"),
    (_bad(obstacles=[{"shape": "sphere", "x": 2.0, "z": 0.0, "size": [-0.2]}]), "obstacle 0: size -0.2 is negative"),
    (_bad(obstacles=[{"shape": "capsule", "x": 2.9, "z": 0.0, "size": [0.1, 0.2]}]), "lies beyond the course length 3 m"),
    (_bad(obstacles=[{"shape": "sphere", "x": 2.0, "z": 0.0, "size": [0.1]}] * (terrain.MAX_OBSTACLES + 1)),
     f"too many obstacles ({terrain.MAX_OBSTACLES + 1:,}): a course holds at most {terrain.MAX_OBSTACLES:,}"),
    (_bad(kind="spheres"), "obstacle 2: shape must be one of box, sphere (capsules: in a course of kind custom)"),
    (_bad(kind="cave"), "unknown terrain kind 'cave'"),
]


@pytest.mark.parametrize("course, words", BAD, ids=[w[:24] for _, w in BAD])
def test_a_course_file_that_breaks_a_rule_is_refused_in_one_line(tmp_path, course, words):
    with pytest.raises(TerrainError) as e:
        terrain.load(course_file(tmp_path, course))
    assert words in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("course, words", BAD, ids=[w[:24] for _, w in BAD])
@pytest.mark.parametrize("command", ["plan", "show", "trials"])
def test_each_command_refuses_a_bad_course_file_with_status_2_and_writes_nothing(tmp_path, capsys, command,
                                                                                  course, words):
    path = course_file(tmp_path, course, "bad.json")
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        if command == "plan":
            plan_cli.main(["--terrain", str(path), *TINY, "--out", str(out)])
        elif command == "show":
            out = tmp_path / "x.png"
            terrain_cli.main(["show", str(path), "--out", str(out)])
        else:
            trials_cli.main(["--terrains", f"flat,{path}", "--configs", "1x4", "--trials", "1", "--backend", "cpu",
                             "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and words in err[0] and not out.exists()


def test_terrain_show_draws_a_custom_course(tmp_path):
    out = tmp_path / "course.png"
    assert terrain_cli.main(["show", str(course_file(tmp_path)), "--out", str(out)]) in (0, None)
    assert out.stat().st_size > 1000


def test_plan_crosses_a_custom_course(tmp_path):
    out = tmp_path / "run"
    assert plan_cli.main(["--terrain", str(course_file(tmp_path)), *TINY, "--max-seconds", "30", "--out", str(out),
                          "--quiet"]) == 0
    record = json.loads((out / "run.json").read_text())
    assert record["terrain_kind"] == "custom" and record["finished"]


def test_a_wall_two_metres_high_ends_at_the_time_cap_with_its_stuck_events_recorded(tmp_path):
    wall = _bad(obstacles=[{"shape": "box", "x": 1.2, "z": 1.0, "size": [0.1, 1.0]}])
    out = tmp_path / "run"
    assert plan_cli.main(["--terrain", str(course_file(tmp_path, wall, "wall.json")), *TINY, "--max-seconds", "16",
                          "--out", str(out), "--quiet"]) == 0
    record = json.loads((out / "run.json").read_text())  # whole: it parses, every move in it
    assert not record["finished"] and record["real_seconds"] == 16.0 and len(record["moves"]) == 16
    assert record["stuck_events"] >= 1 and sum(m["stuck"] for m in record["moves"]) == record["stuck_events"]
    assert any(m["kind"] == "recovery" for m in record["moves"]) and max(m["x"] for m in record["moves"]) < 1.1


def test_trials_runs_a_course_file_as_the_same_course_every_trial(tmp_path, capsys):
    path = course_file(tmp_path)
    out = tmp_path / "sweep"
    argv = ["--terrains", f"{path},flat", "--configs", "1x4", "--algos", "random", "--trials", "2",
            "--backend", "cpu", "--max-seconds", "4", "--length", "3", "--out", str(out), "--no-report", "--no-moves"]
    assert trials_cli.main(argv) == 0
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    mixed = [r for r in rows if r["terrain"] == "mixed"]
    assert len(rows) == 4 and len(mixed) == 2 and {r["seed"] for r in mixed} == {0, 1}
    assert len({r["terrain_sha256"] for r in mixed}) == 1 and {r["terrain_file"] for r in mixed} == {"terrains/mixed.json"}
    assert terrain.load(out / "terrains" / "mixed.json") == terrain.load(path)
    spec = json.loads((out / "sweep.json").read_text())
    assert spec["terrains"] == ["mixed", "flat"] and list(spec["courses"]) == ["mixed"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:  # the same folder, another robot: another sweep
        trials_cli.main(argv + ["--robot", "crawler"])
    assert e.value.code == 2 and "holds a different sweep (robot" in capsys.readouterr().err
