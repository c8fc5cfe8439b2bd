"""Angle wrapping, written once for numpy and CasADi: what an observation does to an angle and how a plan follows it.

An observation wraps its angles (the UGV's heading error, the cart-pole's pole angle as ``cos``/``sin``) while a plan
does not, so a plan shifted to the next control step must move its angles by the multiple of ``2 pi`` that puts its
first one nearest the next observation's (:func:`nearest_turns`).
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np

_CASADI = (ca.SX, ca.MX, ca.DM)


def wrap_angle(angle: Any) -> Any:
    """Wrap angles to ``(-pi, pi]``.

    On CasADi symbols it is ``atan2(sin, cos)``: smooth everywhere but at the wrap itself, so an NLP may use it. On
    numbers and numpy arrays it is exact modular arithmetic (``pi`` stays ``pi``, ``-pi`` becomes ``pi``), which
    ``atan2`` is not at ``-pi``; a float in gives a float out.
    """
    if isinstance(angle, _CASADI):
        return ca.atan2(ca.sin(angle), ca.cos(angle))
    out = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(out) if np.ndim(out) == 0 else out


def nearest_turns(angle: Any, target: Any) -> Any:
    """The whole number ``k`` of turns with ``angle - 2 pi k`` nearest ``target``: ``floor((angle - target) / 2 pi +
    1/2)``.

    ``floor(a + 1/2)`` rather than ``round(a)`` (half to even) so that the numpy and the CasADi forms (``ca.floor``,
    for a plan shifted inside a CasADi function) agree at the half turn too.
    """
    a = (angle - target) / (2.0 * math.pi) + 0.5
    return ca.floor(a) if isinstance(a, _CASADI) else np.floor(a)
