"""The warm start's shift for a model whose extra state is measured: a lag's state is read, not predicted."""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca


def with_measured_state(shift: ca.Function, nx: int, obs_dim: int, n_states: int, index: int,
                        measured: Callable[[ca.SX], ca.SX]) -> ca.Function:  # fmt: skip
    """``shift`` (a model's ``Function([x (nx, n_states), obs_prev, obs_next], [x_shifted])``) with the shifted plan's
    first state ``index`` replaced by ``measured(obs_next)``, what the next observation measures of it.

    A lagged model (the UGV's turning rate, the cart-pole's force) carries a state that the nominal shift would
    predict; the warm start's check then compares what the model predicts with what the plant did, so a lag the
    model does not predict yet (at its prior) would turn every warm start cold. Reading it from the observation keeps
    the shifted plan as the nominal model's.
    """
    x = ca.SX.sym("x", nx, n_states)
    obs_prev, obs_next = ca.SX.sym("obs_prev", obs_dim), ca.SX.sym("obs_next", obs_dim)
    out = shift(x, obs_prev, obs_next)
    out[index, 0] = measured(obs_next)
    return ca.Function("shift_state", [x, obs_prev, obs_next], [out], ["x", "obs_prev", "obs_next"], ["x_shifted"])
