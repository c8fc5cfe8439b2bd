"""The swing-up rewards, written once for the env (numpy) and its prediction model (CasADi).

Both rewards are functions of the task coordinates ``(x, cos theta, sin theta, x_dot, theta_dot)`` (m, -, -, m/s,
rad/s), the observation's first five entries; ``theta = 0`` is upright.

| name       | reward                                                                                   | range      |
|------------|------------------------------------------------------------------------------------------|------------|
| ``dense``  | ``-(0.7 (1 - c) / 2 + 0.1 (x / 2.4)^2 + 0.1 v^2 / (v^2 + 1) + 0.1 w^2 / (w^2 + 16))``    | ``(-1, 0]`` |
| ``sparse`` | ``0`` while ``cos theta > 0.95`` and ``|x| < 0.25`` m, else ``-1``                         | ``{-1, 0}`` |

(``c = cos theta``, ``v = x_dot``, ``w = theta_dot``; the dense range holds on the rails.)

The dense reward is a weighted sum of four terms, each in ``[0, 1]`` on the rails (``w = theta_dot``): the pole's
height (``(1 - cos theta) / 2``: 0 upright, 1 hanging), the cart's offset from the centre, and the two speeds,
saturated (``v^2 / (v^2 + s^2)``, ``s`` = 1 m/s and 4 rad/s) so that the fast swings of a swing-up cost at most their
weight while a resting pole is still asked to be still. It is a sum of squares, ``-|rho|^2`` (:func:`dense_residuals`),
which the MPC's Gauss-Newton curvature uses. The sparse one is the pole within about 18 degrees of upright and the
cart within 0.25 m of the centre.

Every function takes numpy arrays (or floats) or CasADi symbols and returns the same kind.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from cartpole_envs.model import _is_casadi

REWARD_TYPES: tuple[str, ...] = ("dense", "sparse")
"""Allowed values of the env's and the prediction model's ``reward`` argument."""

W_UPRIGHT: float = 0.7
"""Weight of the pole's height ``(1 - cos theta) / 2``."""
W_CENTRE: float = 0.1
"""Weight of the cart's offset ``(x / X_SCALE)^2``."""
W_CART_SPEED: float = 0.1
"""Weight of the saturated cart speed."""
W_POLE_SPEED: float = 0.1
"""Weight of the saturated pole speed."""
X_SCALE: float = 2.4
"""The rail's half-length in m: the centre term is 1 at the rail's ends."""
CART_SPEED_SCALE: float = 1.0
"""``s`` of the cart speed's saturation ``v^2 / (v^2 + s^2)``, in m/s (half its weight at 1 m/s)."""
POLE_SPEED_SCALE: float = 4.0
"""``s`` of the pole speed's saturation, in rad/s."""
SPARSE_COS: float = 0.95
"""The sparse reward is 0 while ``cos theta`` exceeds this (the pole within 18.2 degrees of upright) ..."""
SPARSE_X: float = 0.25
"""... and ``|x|`` is below this, in m."""
SPARSE_PENALTY: float = -1.0
"""Sparse reward outside the target."""
WORST_REWARD: float = -1.0
"""The lowest per-step reward of either type while the cart is on the rails (the dense terms' weights sum to 1)."""


def _sqrt_sat(v: Any, scale: float) -> Any:
    # v / sqrt(v^2 + s^2): its square is the saturated speed term, smooth everywhere.
    if _is_casadi(v):
        return v / ca.sqrt(v**2 + scale**2)
    return v / np.sqrt(np.square(v) + scale**2)


def dense_residuals(x: Any, cos: Any, sin: Any, x_dot: Any, theta_dot: Any) -> Any:
    """``rho`` with ``dense_reward = -|rho|^2``: ``sqrt(0.7) / 2 [1 - cos, sin]`` (``(1 - cos)^2 + sin^2 = 2 (1 - cos)``),
    ``sqrt(0.1) x / 2.4``, and the two square-rooted speed terms. CasADi: a column ``(5,)``; numpy: ``(..., 5)``."""
    parts = (
        np.sqrt(W_UPRIGHT) / 2 * (1 - cos),
        np.sqrt(W_UPRIGHT) / 2 * sin,
        np.sqrt(W_CENTRE) * x / X_SCALE,
        np.sqrt(W_CART_SPEED) * _sqrt_sat(x_dot, CART_SPEED_SCALE),
        np.sqrt(W_POLE_SPEED) * _sqrt_sat(theta_dot, POLE_SPEED_SCALE),
    )
    if _is_casadi(x, cos, sin, x_dot, theta_dot):
        return ca.vertcat(*parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def dense_reward(x: Any, cos: Any, sin: Any, x_dot: Any, theta_dot: Any) -> Any:
    """``-(0.7 (1 - cos) / 2 + 0.1 (x / 2.4)^2 + 0.1 x_dot^2 / (x_dot^2 + 1) + 0.1 theta_dot^2 / (theta_dot^2 + 16))``.

    ``cos`` and ``sin`` are of ``theta``; ``sin`` is not needed by the value itself (``cos^2 + sin^2 = 1``).
    """
    del sin
    if _is_casadi(x, cos, x_dot, theta_dot):
        sq = lambda v, s: v**2 / (v**2 + s**2)  # noqa: E731
    else:
        sq = lambda v, s: np.square(v) / (np.square(v) + s**2)  # noqa: E731
    return -(
        W_UPRIGHT * (1 - cos) / 2
        + W_CENTRE * (x / X_SCALE) ** 2
        + W_CART_SPEED * sq(x_dot, CART_SPEED_SCALE)
        + W_POLE_SPEED * sq(theta_dot, POLE_SPEED_SCALE)
    )


def in_target(x: Any, cos: Any) -> Any:
    """Whether the sparse reward pays 0: ``cos theta > 0.95`` and ``|x| < 0.25`` (borders outside)."""
    if _is_casadi(x, cos):
        return ca.logic_and(cos > SPARSE_COS, ca.fabs(x) < SPARSE_X)
    return (np.asarray(cos) > SPARSE_COS) & (np.abs(x) < SPARSE_X)


def sparse_reward(x: Any, cos: Any, sin: Any, x_dot: Any, theta_dot: Any) -> Any:
    """``0`` while ``cos theta > 0.95`` and ``|x| < 0.25``, else ``-1`` (the velocities do not count)."""
    del sin, x_dot, theta_dot
    if _is_casadi(x, cos):
        return ca.if_else(in_target(x, cos), 0.0, SPARSE_PENALTY)
    return np.where(in_target(x, cos), 0.0, SPARSE_PENALTY)


REWARD_FUNCTIONS: dict[str, Callable[..., Any]] = {"dense": dense_reward, "sparse": sparse_reward}
"""The reward of ``(x, cos theta, sin theta, x_dot, theta_dot)`` for every name in :data:`REWARD_TYPES`."""


assert tuple(REWARD_FUNCTIONS) == REWARD_TYPES
assert abs(W_UPRIGHT + W_CENTRE + W_CART_SPEED + W_POLE_SPEED + WORST_REWARD) < 1e-12
