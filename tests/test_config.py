"""The physics settings (config.py): what Physics refuses, and what describe records."""

import pytest

from mjx_imagine.config import IMAGINED, Physics, describe


@pytest.mark.parametrize("bad", [{"max_geom_pairs": 0}, {"max_contact_points": -2},
                                 {"max_contact_points": 2.5}])
def test_physics_refuses_bad_contact_caps(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        Physics(**bad)


def test_physics_refuses_an_unknown_chassis_and_records_the_box_as_before():
    with pytest.raises(ValueError, match="chassis"):
        Physics(chassis="sphere")
    assert "chassis" not in describe(IMAGINED)  # stored sweeps still resume
    assert describe(Physics(chassis="capsule"))["chassis"] == "capsule"


@pytest.mark.parametrize("bad", [(3,), (0, 1), (3, 1, 1), (3.0, 1), 3, "31"])
def test_physics_refuses_a_bad_mjx_solver(bad):
    with pytest.raises(ValueError, match="mjx_solver"):
        Physics(mjx_solver=bad)
