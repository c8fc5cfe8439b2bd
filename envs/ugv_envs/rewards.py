"""The tracking rewards of paper Appendix B, written once for the env (numpy) and its prediction model (CasADi).

Both rewards depend only on the control point's position error ``(x_e, y_e)`` (m) w.r.t. the reference pose:

| name       | reward                                                         | range        |
|------------|----------------------------------------------------------------|--------------|
| ``dense``  | ``-(x_e^2 + y_e^2)``                                           | ``(-inf, 0]`` |
| ``sparse`` | ``0`` inside the box ``|x_e|, |y_e| <= 0.1`` m, else ``-0.5`` | ``{-0.5, 0}`` |

Every function takes numpy arrays (or floats) or CasADi symbols and returns the same kind.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from ugv_envs.model import _is_casadi

REWARD_TYPES: tuple[str, ...] = ("dense", "sparse")
"""Allowed values of the env's and the prediction model's ``reward`` argument."""
SPARSE_BOX: float = 0.1
"""Half-width in m of the box around the reference inside which the sparse reward is 0."""
SPARSE_PENALTY: float = -0.5
"""Sparse reward outside the box."""


def inside_box(x_e: Any, y_e: Any) -> Any:
    """Whether the error lies inside the sparse reward's box, ``|x_e| <= 0.1`` and ``|y_e| <= 0.1`` (borders inside)."""
    if _is_casadi(x_e, y_e):
        return ca.logic_and(ca.fabs(x_e) <= SPARSE_BOX, ca.fabs(y_e) <= SPARSE_BOX)
    return (np.abs(x_e) <= SPARSE_BOX) & (np.abs(y_e) <= SPARSE_BOX)


def dense_reward(x_e: Any, y_e: Any) -> Any:
    """Paper Appendix B: ``-(x_e^2 + y_e^2)``."""
    if _is_casadi(x_e, y_e):
        return -(x_e**2 + y_e**2)
    return -(np.square(x_e) + np.square(y_e))


def sparse_reward(x_e: Any, y_e: Any) -> Any:
    """Paper Appendix B: ``-0.5`` if ``|x_e| > 0.1`` or ``|y_e| > 0.1``, else ``0``."""
    if _is_casadi(x_e, y_e):
        return ca.if_else(inside_box(x_e, y_e), 0.0, SPARSE_PENALTY)
    return np.where(inside_box(x_e, y_e), 0.0, SPARSE_PENALTY)


REWARD_FUNCTIONS: dict[str, Callable[[Any, Any], Any]] = {"dense": dense_reward, "sparse": sparse_reward}
"""The reward of ``(x_e, y_e)`` for every name in :data:`REWARD_TYPES`."""


def worst_on_track_reward(reward: str, max_track_error: float) -> float:
    """The lowest per-step reward while ``sqrt(x_e^2 + y_e^2) <= max_track_error``: the env's termination penalty per
    remaining step, so that leaving the track never pays better than staying on it."""
    return -(max_track_error**2) if reward == "dense" else SPARSE_PENALTY


assert tuple(REWARD_FUNCTIONS) == REWARD_TYPES
