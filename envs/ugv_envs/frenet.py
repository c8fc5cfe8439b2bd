"""Error (Frenet) coordinates of the control point, the reference preview, and the observation layout.

Sign conventions (paper Appendix "Error Coordinates"):

* The control point P lies a distance ``l`` ahead of the axle centre along the heading ``psi``.
* ``x_e`` is P's error along the reference heading (positive: P is *ahead* of the reference pose),
  ``y_e`` the error to the reference's *left* (a robot 0.3 m left of the path has ``y_e = +0.3``),
  ``psi_e = wrap(psi - psi_ref)`` in ``(-pi, pi]``.

Observation layout (float32), ``P = preview_steps``:

| slice              | entries                                  | meaning                                              |
|--------------------|------------------------------------------|------------------------------------------------------|
| ``0:5``            | ``x_e, y_e, psi_e, v, omega``            | error of P, measured body velocities                 |
| ``5:7``            | ``v_cmd, omega_cmd``                     | the last velocity command (physical units)           |
| ``7:7+3P``         | ``dx_j, dy_j, dpsi_j`` for ``j = 1..P``  | reference pose at ``t + j dt`` in the current        |
|                    |                                          | reference frame, interleaved; ``dpsi_j`` unwrapped   |
"""

from __future__ import annotations

from typing import Any

import numpy as np

from robot_common.angles import wrap_angle

N_ERR: int = 5
"""Number of error-state entries ``[x_e, y_e, psi_e, v, omega]`` at the start of the observation."""
ERR_SLICE: slice = slice(0, N_ERR)
"""Observation slice of the error state."""
CMD_SLICE: slice = slice(5, 7)
"""Observation slice of the last velocity command ``[v_cmd, omega_cmd]``."""
PREVIEW_START: int = 7
"""Index of the first preview entry ``dx_1``."""
ERR_NAMES: tuple[str, ...] = ("x_e", "y_e", "psi_e", "v", "omega")
CMD_NAMES: tuple[str, ...] = ("v_cmd", "omega_cmd")


def obs_dim(preview_steps: int) -> int:
    """Length of an observation with ``preview_steps`` preview poses."""
    return PREVIEW_START + 3 * preview_steps


def preview_steps_from_dim(dim: int) -> int:
    """Inverse of :func:`obs_dim`; raises ``ValueError`` for a length that is no valid observation."""
    if dim < PREVIEW_START or (dim - PREVIEW_START) % 3:
        raise ValueError(f"observation length {dim} is not {PREVIEW_START} + 3 * preview_steps")
    return (dim - PREVIEW_START) // 3


def preview_view(obs: Any) -> Any:
    """The preview of observations ``(..., obs_dim)`` as ``(..., P, 3)`` rows ``(dx_j, dy_j, dpsi_j)`` (a view)."""
    p = preview_steps_from_dim(obs.shape[-1])
    return obs[..., PREVIEW_START:].reshape(*obs.shape[:-1], p, 3)


def frenet_error(pose: Any, ref_pose: Any, l: float) -> np.ndarray:  # noqa: E741 (the paper names it l)
    """Error ``[x_e, y_e, psi_e]`` of the control point of ``pose`` w.r.t. ``ref_pose`` (paper appendix).

    ``x^M = x + l cos psi - x_ref``, ``y^M = y + l sin psi - y_ref``;
    ``x_e = x^M cos psi_ref + y^M sin psi_ref``, ``y_e = -x^M sin psi_ref + y^M cos psi_ref``,
    ``psi_e = wrap(psi - psi_ref)``.

    :param pose: axle-centre pose ``(..., 3)`` = ``(x, y, psi)`` in the map frame
    :param ref_pose: reference pose ``(..., 3)`` in the map frame
    :param l: control-point offset in m
    :return: ``(..., 3)``
    """
    pose = np.asarray(pose, dtype=float)
    ref_pose = np.asarray(ref_pose, dtype=float)
    psi, psi_r = pose[..., 2], ref_pose[..., 2]
    xm = pose[..., 0] + l * np.cos(psi) - ref_pose[..., 0]
    ym = pose[..., 1] + l * np.sin(psi) - ref_pose[..., 1]
    c, s = np.cos(psi_r), np.sin(psi_r)
    return np.stack([xm * c + ym * s, -xm * s + ym * c, wrap_angle(psi - psi_r)], axis=-1)


def pose_from_error(ref_pose: Any, error: Any, l: float) -> np.ndarray:  # noqa: E741
    """Axle-centre pose ``(3,)`` whose control-point error w.r.t. ``ref_pose`` is ``error = (x_e, y_e, psi_e)``.

    The inverse of :func:`frenet_error` (up to the wrapping of the heading).
    """
    xr, yr, psir = (float(v) for v in np.asarray(ref_pose, dtype=float))
    xe, ye, psie = (float(v) for v in np.asarray(error, dtype=float)[:3])
    c, s = np.cos(psir), np.sin(psir)
    px, py = xr + c * xe - s * ye, yr + s * xe + c * ye
    psi = psir + psie
    return np.array([px - l * np.cos(psi), py - l * np.sin(psi), psi])


def to_frame(poses: Any, frame: Any) -> np.ndarray:
    """Express map-frame poses ``(..., 3)`` in the frame whose origin and x axis are the pose ``frame`` ``(3,)``.

    Angles are differences ``psi - psi_frame``, not wrapped, so a continuous (unwrapped) input stays continuous.
    """
    poses = np.asarray(poses, dtype=float)
    x0, y0, psi0 = (float(v) for v in np.asarray(frame, dtype=float))
    c, s = np.cos(psi0), np.sin(psi0)
    dx, dy = poses[..., 0] - x0, poses[..., 1] - y0
    return np.stack([c * dx + s * dy, -s * dx + c * dy, poses[..., 2] - psi0], axis=-1)


def preview(ref_now: Any, ref_future: Any) -> np.ndarray:
    """Preview entries ``(3P,)``: the future reference poses ``(P, 3)`` in the frame of ``ref_now`` ``(3,)``, interleaved."""
    return to_frame(ref_future, ref_now).reshape(-1)
