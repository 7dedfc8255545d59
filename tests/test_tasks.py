"""Tasks (issue #38): what a move's fitness is. forward is the paper's (the reference runs pin it bit
for bit); reach:X ends the episode at X; effort trades progress against the squared rates. One score
function, applied by every backend: here the cpu backend's against the formula. The cpu backend."""

import json

import numpy as np
import pytest

from mjx_imagine import task as tasks
from mjx_imagine import terrain, world
from mjx_imagine.cli import plan as plan_cli
from mjx_imagine.config import PlanConfig
from mjx_imagine.errors import TaskError


@pytest.mark.parametrize("spec, name, value", [
    ("forward", "forward", None), ("reach:3.5", "reach", 3.5), ("effort", "effort", tasks.EFFORT_WEIGHT),
    ("effort:0.01", "effort", 0.01)])
def test_a_task_parses_from_its_spec_and_back(spec, name, value):
    t = tasks.parse(spec)
    assert t.name == name and (t.target if name == "reach" else t.weight if name == "effort" else None) == value
    assert tasks.parse(t.spec) == t and PlanConfig(task=spec).task == t.spec


@pytest.mark.parametrize("spec, words", [
    ("fly", "unknown task"), ("reach", "needs its x"), ("reach:-1", "X > 0"), ("reach:x", "not a number"),
    ("effort:0", "(0, 10]"), ("forward:2", "takes no value"), ("reach:nan", "finite")])
def test_a_bad_task_is_refused_in_one_line(spec, words):
    with pytest.raises(TaskError) as e:
        tasks.parse(spec)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_the_cpu_backend_scores_a_population_with_the_task_function():
    from mjx_imagine.imagination.imagine import Imagination

    course = terrain.generate("flat", 0, length=3.0)
    rates = np.random.default_rng(1).uniform(-6, 6, (16, 4))
    scores = {}
    for spec in ("forward", "effort:0.01", "reach:0.4"):
        im = Imagination(course, backend="cpu", task=spec)
        state = world.capture(world.start(im.model))
        scores[spec] = im.imagine(state, rates)
        im.close()
    dx = scores["forward"].dx
    np.testing.assert_allclose(scores["forward"].fitness, dx, atol=1e-6)
    np.testing.assert_allclose(scores["effort:0.01"].fitness, dx - 0.01 * np.sum(rates**2, axis=1), atol=1e-5)
    x = scores["forward"].final[:, 0]
    np.testing.assert_allclose(scores["reach:0.4"].fitness, -np.abs(x - 0.4), atol=1e-5)


def test_reach_ends_the_episode_at_x_not_at_the_finish_line():
    from mjx_imagine.planning.episode import run_episode

    record = run_episode(terrain.generate("flat", 0, length=3.0),
                         PlanConfig(generations=2, population=8, backend="cpu", max_seconds=30.0, task="reach:1.5"))
    last = record["moves"][-1]
    assert record["finished"] and record["task"] == "reach:1.5"
    assert abs(last["x"] - 1.5) <= tasks.REACH_TOLERANCE and record["real_seconds"] == last["t"]
    assert all(abs(m["x"] - 1.5) > tasks.REACH_TOLERANCE for m in record["moves"][:-1])  # ended at the first
    assert last["imagined_dx"] is None and last["imagined_fitness"] > -tasks.REACH_TOLERANCE - 0.5


def _squared_rates(record):
    rates = np.array([m["rates"] for m in record["moves"] if m["kind"] == "plan"])
    return float(np.mean(np.sum(rates**2, axis=1)))


def test_the_effort_task_lowers_the_squared_rates_against_forward_on_the_same_seeds():
    from mjx_imagine.planning.episode import run_episode

    course = terrain.generate("flat", 0, length=8.0)
    for seed in (0, 1):
        runs = {t: run_episode(course, PlanConfig(generations=2, population=16, seed=seed, backend="cpu",
                                                  max_seconds=6.0, task=t)) for t in ("forward", "effort")}
        assert _squared_rates(runs["effort"]) < _squared_rates(runs["forward"]), seed
        assert runs["effort"]["task"] == f"effort:{tasks.EFFORT_WEIGHT:g}" and "task" not in runs["forward"]


BAD_TASKS = [("reach:9", "beyond the course's length 8 m"), ("fly", "unknown task"), ("reach", "needs its x"),
             ("effort:-1", "(0, 10]")]


@pytest.mark.parametrize("spec, words", BAD_TASKS)
@pytest.mark.parametrize("command", ["plan", "trials"])
def test_a_bad_task_exits_2_in_one_line_and_writes_nothing(tmp_path, capsys, spec, words, command):
    from mjx_imagine.cli import trials as trials_cli

    out = tmp_path / "run"
    argv = ["--task", spec, "--backend", "cpu", "--out", str(out)]
    with pytest.raises(SystemExit) as e:
        if command == "plan":
            plan_cli.main(["--terrain", "flat", *argv])
        else:
            trials_cli.main(["--terrains", "flat", "--trials", "1", "--configs", "1x4", *argv])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and words in err[0] and not out.exists()


def test_plan_runs_a_reach_task_and_run_json_holds_it(tmp_path):
    out = tmp_path / "run"
    status = plan_cli.main(["--terrain", "flat", "--task", "reach:0.6", "--backend", "cpu", "-p", "4", "-g", "1",
                            "--max-seconds", "10", "--out", str(out), "--quiet"])
    record = json.loads((out / "run.json").read_text())
    assert status == 0 and record["task"] == "reach:0.6" and record["finished"] == \
        (abs(record["moves"][-1]["x"] - 0.6) <= tasks.REACH_TOLERANCE)
