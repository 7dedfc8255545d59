"""Robots (issue #38): the contract each robot file is checked against on load, one check with the
fused kernel's, and the crawler, the second shipped robot, crossing flat ground and spheres under the
default search on the cpu backend and on mjx. Bad robot files exit 2 with one line and write nothing."""

import json
import re

import mujoco
import numpy as np
import pytest

from mjx_imagine import robot as robots
from mjx_imagine import terrain, world
from mjx_imagine.cli import plan as plan_cli
from mjx_imagine.config import IMAGINED, PlanConfig
from mjx_imagine.errors import RobotError
from mjx_imagine.physics.fused import model as fmodel
from mjx_imagine.terrain import Obstacle, Terrain

CRAWLER = (robots.ROBOT_DIR / "crawler.xml").read_text()
SMALL = dict(algo="random", generations=2, population=8, seed=0, max_seconds=40.0, robot="crawler")


def test_the_shipped_robots_load_and_the_tumblebot_is_todays():
    bot, crawler = robots.resolve(), robots.resolve("crawler")
    assert robots.available() == ["crawler", "tumblebot"]
    assert bot.motors == world.MOTORS and bot.low == (-6.0,) * 4 and bot.high == (6.0,) * 4
    assert bot.reach == 0.85 and robots.fit_caps(IMAGINED, bot) is IMAGINED  # today's window and caps
    assert crawler.motor_count == 6 and crawler.chassis == "chassis"
    assert crawler.low == (-6.0, -5.0) * 3 and crawler.high == (6.0, 5.0) * 3  # from ctrlrange
    fitted = robots.fit_caps(IMAGINED, crawler)  # from its own six limbs
    assert dict(fitted.pair_caps)["capsule-box"] == 12 and fitted.max_contact_points == 12


def _edit(old, new):
    assert old in CRAWLER
    return CRAWLER.replace(old, new, 1)


BAD = [
    (_edit('name="front_knee" type="hinge"', 'name="front_knee" type="ball"'), "a ball or free joint"),
    (_edit('<joint name="root_x" type="slide" axis="1 0 0" armature="0" damping="0"/>',
           '<freejoint name="root"/>').replace('<joint name="root_z" type="slide" axis="0 0 1" armature="0" damping="0"/>', "")
     .replace('<joint name="root_pitch" type="hinge" axis="0 1 0" armature="0" damping="0"/>', ""), "ball or free joint"),
    (_edit('name="middle_hip" type="hinge" axis="0 1 0"', 'name="middle_hip" type="hinge" axis="1 0 0"'),
     "joint middle_hip turns out of the x-z plane"),
    (_edit('name="root_z" type="slide" axis="0 0 1"', 'name="root_z" type="slide" axis="0 1 0"'),
     "joint root_z slides out of the x-z plane"),
    (re.sub(r"<actuator>.*</actuator>", "", CRAWLER, flags=re.S), "no actuators"),
    (_edit('<joint name="root_x" type="slide" axis="1 0 0" armature="0" damping="0"/>', ""), "no root slide joints"),
    (_edit('<velocity name="front_hip" joint="front_hip" kv="3"', '<position name="front_hip" joint="front_hip" kp="3"'),
     "actuator front_hip has a position term"),
    ("<mujoco><worldbody><body", "cannot be read"),
]


@pytest.mark.parametrize("text, words", BAD, ids=[w.split(":")[0][:28] for _, w in BAD])
def test_a_robot_outside_the_contract_is_refused_naming_the_first_thing_wrong(tmp_path, text, words):
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(RobotError) as e:
        robots.load(path)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_the_contract_and_the_fused_model_check_are_one_check():
    spec = world.build_spec(terrain.resolve("flat"), IMAGINED, "crawler")
    spec.joint("rear_knee").axis = [0, 0, 1]
    model = spec.compile()
    problem = robots.structure_problem(model)
    with pytest.raises(fmodel.NotPlanar) as e:
        fmodel.read(model)
    assert problem == str(e.value) == "joint rear_knee turns out of the x-z plane (its axis is not y)"
    assert robots.structure_problem(world.imagination_model(terrain.resolve("flat"), robot="crawler")) is None


@pytest.mark.parametrize("given, words", [("nosuch", "unknown robot 'nosuch'"), ("{tmp}/missing.xml", "no such file")]
                         + [(f"{{tmp}}/bad{i}.xml", words) for i, (_, words) in enumerate(BAD)])
@pytest.mark.parametrize("command", ["plan", "trials"])
def test_a_bad_robot_exits_2_in_one_line_and_writes_nothing(tmp_path, capsys, given, words, command):
    from mjx_imagine.cli import trials as trials_cli

    for i, (text, _) in enumerate(BAD):
        (tmp_path / f"bad{i}.xml").write_text(text)
    out = tmp_path / "run"
    argv = ["--robot", given.format(tmp=tmp_path), "--backend", "cpu", "--out", str(out)]
    with pytest.raises(SystemExit) as e:
        plan_cli.main(argv) if command == "plan" else trials_cli.main(argv + ["--trials", "1", "--configs", "1x4"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and words in err[0] and not out.exists()


def _rates_ok(record, robot):
    rates = np.array([m["rates"] for m in record["moves"]])
    return rates.shape[1] == robot.motor_count and np.all(rates >= robot.low) and np.all(rates <= robot.high)


@pytest.mark.parametrize("kind", ["flat", "spheres"])
def test_the_crawler_crosses_flat_and_spheres_on_the_cpu_backend(kind):
    from mjx_imagine.planning.episode import run_episode

    course = terrain.generate(kind, 1, length=4.0)
    record = run_episode(course, PlanConfig(backend="cpu", **SMALL))
    assert record["finished"] and record["robot"] == "crawler" and "task" not in record
    assert _rates_ok(record, robots.resolve("crawler"))  # six motors, the knees within [-5, 5]


@pytest.mark.slow
def test_the_crawler_crosses_flat_and_spheres_on_mjx_and_imagines_capsules_there():
    """One compiled program (about a minute to compile on a 2-core CPU, hence slow; the cpu test
    above covers the planner's logic): the slots of a spheres course with one capsule slot,
    retargeted to flat and to a course with a capsule, whose imagined dx agree with the cpu
    backend's."""
    from mjx_imagine.imagination.imagine import Imagination
    from mjx_imagine.planning.episode import run_episode

    spheres = Terrain("custom", 0, 2.5, (Obstacle("sphere", 1.4, 0.0, (0.2,)), Obstacle("sphere", 2.0, 0.05, (0.25,))),
                      "spheres-2")
    config = PlanConfig(backend="mjx", **dict(SMALL, population=4, generations=1))
    im = Imagination(spheres, config.imagined_physics, "mjx", robot="crawler", slots=(0, 2, 1))
    for course in (spheres, terrain.generate("flat", 0, length=2.5)):
        im.retarget(course)
        record = run_episode(course, config, imagination=im)
        assert record["finished"], course.name
        assert _rates_ok(record, im.robot)
    capsule = Terrain("custom", 0, 4.0, (Obstacle("capsule", 0.75, 0.08, (0.1, 0.3)),), "capsule")
    im.retarget(capsule)
    cpu = Imagination(capsule, backend="cpu", robot="crawler")
    state = world.capture(world.start(cpu.model))
    rates = np.random.default_rng(0).uniform(cpu.robot.low, cpu.robot.high, (4, 6))
    a, b = im.imagine(state, rates), cpu.imagine(state, rates)
    cpu.close()
    assert not a.flagged.any() and np.max(np.abs(a.dx - b.dx)) < 0.05
    assert any(im.model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in im.window.capsule_ids)


@pytest.mark.slow
def test_the_crawler_runs_on_the_fused_backend_as_on_the_cpu_backend():
    """Warp compiles the crawler's kernel (about 2 minutes on a 2-core CPU): slow."""
    from mjx_imagine.imagination.imagine import Imagination

    course = terrain.generate("spheres", 1, length=4.0)
    fused, cpu = Imagination(course, backend="fused", robot="crawler"), Imagination(course, backend="cpu", robot="crawler")
    state = world.capture(world.start(cpu.model))
    rates = np.random.default_rng(0).uniform(cpu.robot.low, cpu.robot.high, (64, 6))
    a, b = fused.imagine(state, rates), cpu.imagine(state, rates)
    cpu.close()
    assert np.max(np.abs(a.dx - b.dx)) < 1e-3


def test_plan_runs_a_robot_file_and_run_json_names_it(tmp_path):
    path = tmp_path / "mine.xml"
    path.write_text(CRAWLER)
    out = tmp_path / "run"
    status = plan_cli.main(["--robot", str(path), "--terrain", "flat", "--backend", "cpu", "-p", "4", "-g", "1",
                            "--max-seconds", "2", "--out", str(out), "--quiet"])
    record = json.loads((out / "run.json").read_text())
    assert status == 0 and record["robot"] == str(path) and len(record["moves"]) == 2
    assert all(len(m["rates"]) == 6 for m in record["moves"])
