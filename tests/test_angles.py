"""The shared angle wrap (robot_common.angles): exact values, and the numpy and CasADi forms in agreement."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from robot_common.angles import nearest_turns, wrap_angle


def test_wrap_angle_by_hand() -> None:
    angles = np.array([0.0, math.pi, -math.pi, 3 * math.pi / 2, -3 * math.pi / 2, 7.0, -0.25])
    expected = np.array([0.0, math.pi, math.pi, -math.pi / 2, math.pi / 2, 7.0 - 2 * math.pi, -0.25])
    np.testing.assert_allclose(wrap_angle(angles), expected, atol=1e-15)
    assert wrap_angle(-math.pi) == math.pi and isinstance(wrap_angle(1.0), float)  # (-pi, pi], a float for a float
    a = ca.SX.sym("a")
    symbolic = ca.Function("wrap", [a], [wrap_angle(a)])
    inside = angles[np.abs(np.abs(expected) - math.pi) > 1e-9]  # atan2 may give -pi at the wrap itself
    np.testing.assert_allclose(np.array(symbolic(inside.reshape(1, -1))).ravel(), wrap_angle(inside), atol=1e-12)


@pytest.mark.parametrize(("angle", "target", "turns"), [(0.1, 0.0, 0), (2 * math.pi + 0.1, 0.0, 1), (-7.0, 0.3, -1),
                                                         (math.pi, 0.0, 1), (-math.pi, 0.0, 0), (20.0, -2.0, 4)])  # fmt: skip
def test_nearest_turns_by_hand(angle: float, target: float, turns: int) -> None:
    # angle - 2 pi k nearest the target; a half turn goes up (floor(a + 1/2)), in numpy and in CasADi alike.
    assert nearest_turns(angle, target) == turns
    a, t = ca.SX.sym("a"), ca.SX.sym("t")
    assert float(ca.Function("k", [a, t], [nearest_turns(a, t)])(angle, target)) == turns
    assert abs(angle - 2 * math.pi * turns - target) <= math.pi
