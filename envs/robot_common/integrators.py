"""The integrator that a robot's simulator and its prediction model share, so that the MPC's model is the plant's
own discretisation (numpy and CasADi alike: it only adds and scales what ``f`` returns)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def rk4_step(f: Callable[[Any, float], Any], x: Any, h: float) -> Any:
    """One classical Runge-Kutta 4 step of ``x_dot = f(x, t)``.

    ``t`` is the time since the start of the step (``0, h/2, h/2, h`` at the four stages), so that a right-hand side
    may vary within the step (a lagged force, a ramped command); an input held over the step goes in ``f``'s closure.
    """
    k1 = f(x, 0.0)
    k2 = f(x + h / 2 * k1, h / 2)
    k3 = f(x + h / 2 * k2, h / 2)
    k4 = f(x + h * k3, h)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
