"""What one control step of :class:`~sb3_dvmpc.mpc.sqp.MpcSolver` returns."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MpcResult:
    """What one control step returns (enough to apply, log and plot it)."""

    action: np.ndarray
    """Env action ``(n_act,)``; finite even when the solve failed."""
    status: str
    """``"solved"``, or the failure: ``"qp_inaccurate"`` (the QP step violates the linearised constraints, as any
    answer to an infeasible QP does), ``"non_finite"`` (NaN/inf in the step, the cost or the action) or
    ``"qp_failed"`` (the CasADi call itself returned an error)."""
    success: bool
    """True if every SQP iteration succeeded."""
    solve_time: float
    """Wall time of the whole step in seconds, Python included."""
    iterations: int
    """SQP iterations (QPs) run, the failed one included."""
    x_plan: np.ndarray
    """Planned states ``(N+1, nx)`` (on failure: the fallback plan)."""
    u_plan: np.ndarray
    """Planned inputs ``(N, nu)`` (on failure: the fallback plan)."""
    cost: float = math.nan
    """The cost (of the mode's objective) at the last linearisation point; NaN on failure."""
    warm_started: bool = False
    """True if the step started from the shifted previous plan."""
