"""The value's goal derived from the reward, for prediction models that do not name one (``value_input_goal``).

The default value peaks at the task's goal (:mod:`sb3_dvmpc.mpc.value`): that is what DMPC steers to, and what the
data pin down least. A model may name the goal; when it does not, the reward still defines it: the goal is the state
the robot can *stay* in with the highest reward, the optimal steady state of economic MPC. Here that is

``max_(x, u) r(x, u, ref)``  subject to  ``s(F(x, u)) = s(x)`` and the model's bounds,

with ``s`` the value input, ``F`` the model's one-period map and ``ref`` a reference at rest at the origin (zeros: the
value input of a tracking task is an error, so a moving reference changes nothing in error coordinates). A value
input with more entries than ``(x, u)`` has (one derived from the others) would over-determine that constraint;
such a model's steady state is its equilibrium ``F(x, u) = x`` instead. Where the
reward leaves a choice (the UGV's reward does not weigh the heading), a second solve takes the smallest scaled input
``|s / scale|`` with the same reward. Both are solved by CasADi's ipopt, the first from several starts, keeping the
best; a reward that is not differentiable (a sparse one) gives ipopt no gradient, so none is derived there.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .interface import ModelView, PredictionModel

REWARD_SLACK: float = 1e-10
"""How far below the best reward (relative to ``1 + |r*|``) the tie-break may go: the tie-break changes no reward."""
START_BOX: float = 2.0
"""Starts are drawn within the bounds, each clipped to +-this (bounds such as the UGV's pose are only nominal)."""
_OPTS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 300, "ipopt.tol": 1e-12,
         "ipopt.bound_relax_factor": 0.0}  # no relaxed bounds: the tie-break must keep the reward


def _problems(model: PredictionModel, scale: np.ndarray) -> tuple[ca.Function, ca.Function, ca.Function]:
    """The best steady state's problem, the tie-break's (smallest scaled input with the reward kept), the value input."""
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    ref = ca.DM.zeros(model.nr)
    s = model.value_input(x, ref)
    x_next = model.discrete_dynamics()(x, u)
    # More value inputs than unknowns (a value input with a derived entry, such as the cart-pole's energy) would
    # over-determine "the value input stays put"; the model's own equilibrium says the same there, in nx equations.
    steady = model.value_input(x_next, ref) - s if model.n_value <= model.nx + model.nu else x_next - x
    reward, z = model.reward(x, u, ref), ca.vertcat(x, u)
    best = ca.nlpsol("steady_goal", "ipopt", {"x": z, "f": -reward, "g": steady}, _OPTS)
    tie = ca.nlpsol("steady_goal_tie", "ipopt", {"x": z, "f": ca.sumsqr(s / ca.DM(scale)), "g": ca.vertcat(steady, reward)},
                    _OPTS)  # fmt: skip
    return best, tie, ca.Function("s", [x], [s])


def derive_value_goal(model: PredictionModel, scale: np.ndarray | None = None, n_starts: int = 12, seed: int = 0):  # type: ignore[no-untyped-def]
    """The value input of the model's best steady state (see the module), as floats ``(n_value,)``, or ``None`` when
    the reward is not differentiable or no start converged.

    :param model: the prediction model
    :param scale: the value input's scale (the tie-break's metric); ones if ``None``
    :param n_starts: ipopt starts, drawn uniformly within the (clipped) bounds
    :param seed: seed of the starts
    """
    if not ModelView(model).reward_is_differentiable:
        return None
    scale = np.ones(model.n_value) if scale is None else np.asarray(scale, dtype=float)
    solver, tie, value_input = _problems(model, scale)
    x_lb, x_ub, u_lb, u_ub = (np.asarray(b, dtype=float) for b in model.bounds())
    lb, ub = np.concatenate([x_lb, u_lb]), np.concatenate([x_ub, u_ub])
    rng = np.random.default_rng(seed)
    best: tuple[float, np.ndarray] | None = None
    for _ in range(n_starts):
        guess = rng.uniform(np.clip(lb, -START_BOX, START_BOX), np.clip(ub, -START_BOX, START_BOX))
        sol = solver(x0=guess, lbx=lb, ubx=ub, lbg=0.0, ubg=0.0)
        if solver.stats()["success"] and (best is None or float(sol["f"]) < best[0] - 1e-9):
            best = (float(sol["f"]), np.array(sol["x"]).ravel())
    if best is None:
        return None
    # Where the reward leaves a choice (the UGV's heading), the smallest scaled input with the same reward.
    n_s, r_min = tie.size1_in("lbg") - 1, -best[0] - REWARD_SLACK * (1 + abs(best[0]))  # the steady equations, then the reward
    sol = tie(x0=best[1], lbx=lb, ubx=ub, lbg=np.r_[np.zeros(n_s), r_min], ubg=np.r_[np.zeros(n_s), np.inf])
    z = np.array(sol["x"]).ravel() if tie.stats()["success"] else best[1]
    return tuple(float(v) for v in np.array(value_input(z[: model.nx])).ravel())
