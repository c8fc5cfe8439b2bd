"""The swing-up task's success measure, shared by the tests and the experiment (``dvmpc_experiments.cartpole``).

A swing-up succeeds when the episode runs its full length on the rail (not terminated) and the pole stays near
upright, ``cos theta > 0.95`` (within 18.2 degrees, the sparse reward's angle), during its whole last 5 s. Passing
through upright is not enough: the pole has to be caught and held.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from cartpole_envs.rewards import SPARSE_COS

HOLD_SECONDS: float = 5.0
"""The final stretch of the episode the pole has to stay upright for, in s."""
HOLD_COS: float = SPARSE_COS
"""``cos theta`` has to exceed this at every step of that stretch."""
EPISODE_STEPS: int = 200
"""Steps of a full default episode (10 s at dt = 0.05 s)."""
DT: float = 0.05
"""The default control period in s."""


def held_upright(
    theta: Sequence[float] | np.ndarray,
    length: int | None = None,
    terminated: bool = False,
    *,
    episode_steps: int = EPISODE_STEPS,
    dt: float = DT,
    hold_seconds: float = HOLD_SECONDS,
    cos_min: float = HOLD_COS,
) -> bool:
    """Whether an episode swung the pole up and held it: full length, not terminated, ``cos theta > cos_min`` at each
    of the last ``hold_seconds / dt`` steps.

    :param theta: the pole angle after every step of the episode (rad, ``0`` upright; the env's ``info["theta"]``)
    :param length: the episode's steps (default: ``len(theta)``)
    :param terminated: whether the episode ended by leaving the rail
    :param episode_steps: steps of a full episode (the env's ``n_steps``)
    """
    theta = np.asarray(theta, dtype=float).reshape(-1)
    length = len(theta) if length is None else int(length)
    hold = math.ceil(hold_seconds / dt - 1e-9)
    if terminated or length < episode_steps or len(theta) < hold:
        return False
    return bool(np.cos(theta[-hold:]).min() > cos_min)


def first_upright_time(theta: Sequence[float] | np.ndarray, dt: float = DT, cos_min: float = HOLD_COS) -> float:
    """Time in s of the first step after which ``cos theta > cos_min`` (NaN if never)."""
    up = np.flatnonzero(np.cos(np.asarray(theta, dtype=float).reshape(-1)) > cos_min)
    return float((up[0] + 1) * dt) if up.size else math.nan
