"""Gossip with line of sight (`controller_config={"r_c": ..., "line_of_sight": True}`): walls
block radio. In the hallway, robots 0.4 apart on either side of the 0.2-thick wall at
x = 4.5..4.7 (below y = 1.3) hear each other through it by distance alone, not with line of
sight; robots in the same corridor still do."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.controllers import get_controller
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.scenarios import get_scenario

THROUGH_WALL = np.array([[4.4, 0.5], [4.8, 0.5]])  # either side of the wall x = 4.5..4.7
SAME_SIDE = np.array([[4.4, 0.9]])  # in sight of robot 0, 0.4 from it


@pytest.fixture(scope="module")
def hallway():
    return get_scenario("hallway", h=0.35).domain


def _comm(domain, line_of_sight):
    x = np.vstack([THROUGH_WALL, SAME_SIDE])
    assert domain.contains(x).all()
    ctrl = get_controller("gossip", r_c=0.5, line_of_sight=line_of_sight)
    rng = np.random.default_rng(0)
    state = ctrl.init(x, domain, rng)
    state = ctrl.share(state, np.array([0.1, 0.2, 0.3]), 0.02, rng)
    return state.comm, [len(h) for h in ctrl.histories(state)]


def test_walls_block_radio_with_line_of_sight(hallway):
    comm, sizes = _comm(hallway, line_of_sight=False)
    assert comm[0, 1] and comm[1, 0]  # 0.4 apart: within r_c, through the wall
    assert sizes == [3, 2, 2]  # robot 1 and 2 are 0.57 apart: out of range
    comm, sizes = _comm(hallway, line_of_sight=True)
    assert not comm[0, 1] and not comm[1, 0]
    assert comm[0, 2] and comm[2, 0]  # the same corridor: in sight
    assert sizes == [2, 1, 2]


def test_line_of_sight_off_by_default_and_checked():
    assert get_controller("gossip").config.line_of_sight is False
    with pytest.raises(UserInputError, match="line_of_sight must be True or False, got 'yes'"):
        get_controller("gossip", line_of_sight="yes")
