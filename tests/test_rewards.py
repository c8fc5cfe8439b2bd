"""The tracking rewards (ugv_envs.rewards): numpy and CasADi agree, and the box's borders count as inside."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from ugv_envs.rewards import REWARD_FUNCTIONS, REWARD_TYPES, SPARSE_BOX, SPARSE_PENALTY, inside_box, worst_on_track_reward

ERRORS = [(0.0, 0.0), (0.1, -0.1), (0.1000001, 0.0), (0.0, -0.1000001), (-0.05, 0.07), (0.3, -0.4), (-1.2, 0.9)]


@pytest.mark.parametrize("reward", REWARD_TYPES)
def test_numpy_matches_casadi(reward: str) -> None:
    x_e, y_e = ca.SX.sym("x_e"), ca.SX.sym("y_e")
    f = ca.Function("r", [x_e, y_e], [REWARD_FUNCTIONS[reward](x_e, y_e)])
    for e in ERRORS:
        assert float(f(*e)) == float(REWARD_FUNCTIONS[reward](*e))
    batch = np.array(ERRORS)
    np.testing.assert_array_equal(REWARD_FUNCTIONS[reward](batch[:, 0], batch[:, 1]), [float(f(*e)) for e in ERRORS])


def test_values_and_the_box() -> None:
    assert REWARD_FUNCTIONS["dense"](0.3, -0.4) == pytest.approx(-0.25)
    inside = [bool(inside_box(*e)) for e in ERRORS]
    assert inside == [True, True, False, False, True, False, False]
    assert [float(REWARD_FUNCTIONS["sparse"](*e)) for e in ERRORS] == [0.0 if i else SPARSE_PENALTY for i in inside]
    x_e, y_e = ca.SX.sym("x_e"), ca.SX.sym("y_e")
    f = ca.Function("inside", [x_e, y_e], [inside_box(x_e, y_e)])
    assert [bool(f(*e)) for e in ERRORS] == inside
    assert bool(inside_box(SPARSE_BOX, SPARSE_BOX))


def test_worst_on_track_reward_bounds_every_on_track_reward() -> None:
    radius = 1.5
    angles = np.linspace(0.0, 2 * np.pi, 101)
    for r in (0.0, 0.5, radius):
        x_e, y_e = r * np.cos(angles), r * np.sin(angles)
        for reward in REWARD_TYPES:
            assert np.all(REWARD_FUNCTIONS[reward](x_e, y_e) >= worst_on_track_reward(reward, radius) - 1e-12)
