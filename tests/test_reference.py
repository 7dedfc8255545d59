"""The cpu backend's behaviour is pinned by reference runs (tests/reference/record.py): every
episode, the trials mini-grid and the small repeatability study repeat move for move, bit for bit."""

import json
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).parent / "reference"))
import record  # noqa: E402


def stored(name):
    return json.loads((record.HERE / f"{name}.json").read_text())


def test_this_is_the_mujoco_the_references_were_recorded_with():
    # Bit for bit holds for one MuJoCo version only (4.2 moves the contacts): on another, the
    # episodes below fail for that reason, and this says so. pyproject.toml pins the version.
    import mujoco

    recorded = stored("consistency")["config"]["mujoco"]
    assert mujoco.__version__ == recorded, (
        f"the references are C MuJoCo {recorded}'s, this is {mujoco.__version__}: "
        f"install mujoco=={recorded}, or re-record them (tests/reference/record.py) and say why")


@pytest.mark.parametrize("name,kind,kwargs", record.EPISODES, ids=[e[0] for e in record.EPISODES])
def test_episode_repeats_its_reference(name, kind, kwargs):
    assert record.canonical(record.episode(kind, kwargs)) == stored(name)


def test_trials_minigrid_repeats_its_reference():
    assert record.canonical(record.trials()) == stored("trials")


def test_consistency_study_repeats_its_reference():
    assert record.canonical(record.consistency()) == stored("consistency")
