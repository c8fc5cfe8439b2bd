"""Mirror symmetry of the swing-up about the rail's centre.

Reflecting the world in the vertical plane through the rail's centre maps a cart-pole to its mirror image: the state
``(x, x_dot, theta, theta_dot)`` becomes ``(-x, -x_dot, -theta, -theta_dot)`` and every force changes sign. The
dynamics are odd under that map (``cartpole_ode(-s, -F) = -cartpole_ode(s, F)``) and both rewards even, so a mirrored
start driven by mirrored actions gives the mirrored observations and the same rewards
(``tests/test_cartpole_env.py`` checks that property).

In the observation's coordinates ``cos theta`` is unchanged and everything else changes sign. The maps are linear
sign flips, their own inverses, and work on ``(OBS_DIM,)`` or ``(B, OBS_DIM)`` numpy arrays and torch tensors (the
replay buffer augments batches with them).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot_common.symmetry import apply_sign

OBS_DIM: int = 7
"""Length of the observation ``[x, cos theta, sin theta, x_dot, theta_dot, F, F_cmd]``."""
OBS_SIGN: np.ndarray = np.array([-1.0, 1.0, -1.0, -1.0, -1.0, -1.0, -1.0])
"""Signs of ``[x, cos theta, sin theta, x_dot, theta_dot, F, F_cmd]`` under the mirror map."""
STATE_SIGN: np.ndarray = np.array([-1.0, -1.0, -1.0, -1.0])
"""Signs of the state ``[x, x_dot, theta, theta_dot]``."""
ACTION_SIGN: np.ndarray = np.array([-1.0])
"""Sign of the action (the force command)."""


def mirror_obs(obs: Any) -> Any:
    """Mirror observations ``(..., 7)`` (numpy or torch; returns a new array of the same dtype)."""
    if obs.shape[-1] != OBS_DIM:
        raise ValueError(f"observations must have a last dimension of {OBS_DIM}, got shape {tuple(obs.shape)}")
    return apply_sign(obs, OBS_SIGN)


def mirror_action(action: Any) -> Any:
    """Mirror actions ``(..., 1)``: the force command changes sign."""
    if action.shape[-1] != ACTION_SIGN.size:
        raise ValueError(f"actions must have a last dimension of 1, got shape {tuple(action.shape)}")
    return apply_sign(action, ACTION_SIGN)


def mirror_state(state: Any) -> np.ndarray:
    """Mirror a state ``[x, x_dot, theta, theta_dot]`` (for ``reset(options={"state": ...})``)."""
    return np.asarray(state, dtype=float) * STATE_SIGN
