"""DeepMind Control's cart-pole rewards (``dm_control/suite/cartpole.py``, ``Balance._get_reward``), per DMC step, for
numpy and CasADi.

Both are functions of the task coordinates ``(x, cos theta, sin theta, x_dot, theta_dot)`` (m, -, -, m/s, rad/s; the
observation's first five entries, ``theta = 0`` upright) and of the control ``a`` in ``[-1, 1]`` (the force over the
gear, 10 N), evaluated at the state a DMC step reaches with the control of that step:

| name       | DMC reward, in ``[0, 1]``                                                                          |
|------------|----------------------------------------------------------------------------------------------------|
| ``dense``  | ``(1 + cos) / 2 * (4 + 1 - a^2) / 5 * (1 + 0.1^((theta_dot / 5)^2)) / 2 * (1 + 0.1^((x / 2)^2)) / 2`` |
| ``sparse`` | ``1`` while ``cos theta >= 0.995`` and ``|x| <= 0.25`` m (borders inside), else ``0``              |

**No approximation of ``rewards.tolerance`` is needed.** DMC's dense terms are ``tolerance`` with ``bounds = (0, 0)``
and a margin, whose in-bounds branch is the single point where its sigmoid is 1 already: the Gaussian sigmoid is
``exp(ln(0.1) (d / margin)^2)`` (value 0.1 at the margin) and the control's quadratic one ``1 - a^2`` on ``|a| <= 1``
(the env clips the action, the MPC bounds the force). So :func:`dense_reward` is DMC's reward to round-off, and smooth.
The sparse target is ``tolerance`` with margin 0, an indicator.

The prediction model's reward of a control period (``dmc_envs.prediction``) is built from these; its approximations
(one evaluation per period, and which input it reads) are stated there.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from cartpole_envs.model import _is_casadi
from cartpole_envs.rewards import REWARD_TYPES

__all__ = ["REWARD_TYPES", "REWARD_FUNCTIONS", "dense_reward", "sparse_reward", "in_target"]

LN_MARGIN_VALUE: float = math.log(0.1)
"""``ln`` of ``tolerance``'s default ``value_at_margin`` (0.1), the Gaussian sigmoid's value at its margin."""
CENTRE_MARGIN: float = 2.0
"""Margin of the cart's centring term, in m."""
POLE_SPEED_MARGIN: float = 5.0
"""Margin of the pole's speed term, in rad/s."""
TARGET_COS: float = 0.995
"""The sparse target's ``cos theta`` bound (``Balance._ANGLE_COSINE_RANGE``), inclusive: within 5.7 degrees."""
TARGET_X: float = 0.25
"""The sparse target's ``|x|`` bound in m (``Balance._CART_RANGE``), inclusive."""


def _gaussian(v: Any, margin: float) -> Any:
    # rewards.tolerance(v, margin=margin): exp(ln(0.1) (v / margin)^2), 1 at v = 0 and 0.1 at the margin.
    exp = ca.exp if _is_casadi(v) else np.exp
    return exp(LN_MARGIN_VALUE * (v / margin) ** 2)


def dense_reward(x: Any, cos: Any, sin: Any, x_dot: Any, theta_dot: Any, a: Any) -> Any:
    """DMC's smooth swing-up reward: upright ``(1 + cos) / 2`` times small control ``(4 + 1 - a^2) / 5`` times small
    pole speed ``(1 + g(theta_dot / 5)) / 2`` times centred ``(1 + g(x / 2)) / 2``, ``g(d) = 0.1^(d^2)``."""
    del sin, x_dot
    upright = (cos + 1) / 2
    small_control = (4 + (1 - a**2)) / 5
    small_velocity = (1 + _gaussian(theta_dot, POLE_SPEED_MARGIN)) / 2
    centred = (1 + _gaussian(x, CENTRE_MARGIN)) / 2
    return upright * small_control * small_velocity * centred


def in_target(x: Any, cos: Any) -> Any:
    """Whether DMC's sparse reward pays 1: ``cos theta >= 0.995`` and ``|x| <= 0.25`` m."""
    if _is_casadi(x, cos):
        return ca.logic_and(cos >= TARGET_COS, ca.fabs(x) <= TARGET_X)
    return (np.asarray(cos) >= TARGET_COS) & (np.abs(x) <= TARGET_X)


def sparse_reward(x: Any, cos: Any, sin: Any, x_dot: Any, theta_dot: Any, a: Any) -> Any:
    """DMC's sparse swing-up reward: 1 in the target (:func:`in_target`), else 0; speeds and control do not count."""
    del sin, x_dot, theta_dot, a
    if _is_casadi(x, cos):
        return ca.if_else(in_target(x, cos), 1.0, 0.0)
    return np.where(in_target(x, cos), 1.0, 0.0)


REWARD_FUNCTIONS: dict[str, Callable[..., Any]] = {"dense": dense_reward, "sparse": sparse_reward}
"""DMC's per-step reward of ``(x, cos, sin, x_dot, theta_dot, a)`` for every name in ``REWARD_TYPES``."""

assert tuple(REWARD_FUNCTIONS) == REWARD_TYPES
