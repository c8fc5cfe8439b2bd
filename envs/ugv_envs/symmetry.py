"""Mirror symmetry of the path-tracking task about the reference path.

Reflecting the world about the reference (the path's curvature negated) maps a robot to its mirror image: the
error state ``(x_e, y_e, psi_e, v, omega)`` becomes ``(x_e, -y_e, -psi_e, v, -omega)``, the command
``(v_cmd, omega_cmd)`` becomes ``(v_cmd, -omega_cmd)``, every preview pose ``(dx_j, dy_j, dpsi_j)`` becomes
``(dx_j, -dy_j, -dpsi_j)``, and the action ``(a_v, a_omega)`` becomes ``(a_v, -a_omega)``. The dynamics and both
rewards are invariant, so a mirrored start on :meth:`~ugv_envs.paths.ReferencePath.mirrored` driven by mirrored
actions gives the mirrored observations and the same rewards (``tests/test_symmetry.py`` checks that property).

The maps are linear sign flips, their own inverses, and work on any observation: ``(obs_dim,)`` or
``(B, obs_dim)`` numpy arrays and torch tensors (the replay buffer augments batches with them).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot_common.symmetry import apply_sign
from ugv_envs.frenet import PREVIEW_START, preview_steps_from_dim

ERR_CMD_SIGN: np.ndarray = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
"""Signs of ``[x_e, y_e, psi_e, v, omega, v_cmd, omega_cmd]`` under the mirror map."""
PREVIEW_SIGN: np.ndarray = np.array([1.0, -1.0, -1.0])
"""Signs of one preview pose ``(dx_j, dy_j, dpsi_j)``."""
ACTION_SIGN: np.ndarray = np.array([1.0, -1.0])
"""Signs of the action ``(linear, turning)``."""


def obs_mirror_sign(obs_dim: int) -> np.ndarray:
    """The sign vector ``(obs_dim,)`` of the observation mirror map."""
    return np.concatenate([ERR_CMD_SIGN, np.tile(PREVIEW_SIGN, preview_steps_from_dim(obs_dim))])


def mirror_obs(obs: Any) -> Any:
    """Mirror observations ``(..., obs_dim)`` (numpy or torch; returns a new array of the same dtype)."""
    return apply_sign(obs, obs_mirror_sign(obs.shape[-1]))


def mirror_action(action: Any) -> Any:
    """Mirror actions ``(..., 2)``: the turning command changes sign."""
    if action.shape[-1] != ACTION_SIGN.size:
        raise ValueError(f"actions must have a last dimension of 2, got shape {tuple(action.shape)}")
    return apply_sign(action, ACTION_SIGN)


def mirror_error_state(error: Any) -> np.ndarray:
    """Mirror a start state ``[x_e, y_e, psi_e, v, omega]`` (for ``reset(options={"start_error": ...})``)."""
    return np.asarray(error, dtype=float) * ERR_CMD_SIGN[:5]


assert PREVIEW_START == ERR_CMD_SIGN.size
