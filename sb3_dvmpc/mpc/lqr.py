"""An LQR prior for the value's curvature at the goal: the cost-to-go of the model linearised there.

The default value's envelope is isotropic in the scaled input (:mod:`sb3_dvmpc.mpc.value`). Near an unstable goal,
such as the cart-pole's upright pole, that is the wrong shape for a short plan: what keeps the pole up is the coupling
between the cart and the pole (move the cart under the pole before centring it), which the true value has near the
goal and a diagonal quadratic has not. A plan of a few steps that ends on such a value lets the pole fall. The
model knows the coupling: its linearisation at the goal and the reward's curvature there give the discounted LQR
cost-to-go ``delta^T P delta``, the true value's quadratic approximation at the goal (for a reward that is locally
quadratic), which is the terminal cost of classical stabilising MPC.

:func:`lqr_envelope` turns ``P`` into an envelope matrix in the value's scaled input (``ValueSpec.envelope_matrix``),
so that the untrained value starts with that curvature at the goal and the net learns the rest. A global quadratic
also charges what the LQR does not see (the cart-pole's fast swing at the bottom), so it enters with a weight
``beta`` (``MpcPolicy(value_lqr_weight=beta)``), chosen per robot; 0 switches it off.

The pieces:

* the goal's equilibrium ``(x*, u*)``: the model state whose value input is the goal and that the model keeps,
  ``F(x*, u*) = x*`` (ipopt; a goal without an equilibrium, such as a path that moves, has no LQR prior);
* ``A, B``: the Jacobians of the one-period map at ``(x*, u*)``;
* stage costs ``delta^T Q delta + du^T R du`` on the state reached and the input, from the reward's Hessian
  (``Q = -1/2 d2r/dx2``, ``R = -1/2 d2r/du2 + input_weight + LQR_INPUT_RIDGE``); a reward that is not differentiable
  (a sparse one) has no curvature to give, and no LQR prior;
* ``P`` from the discounted Riccati recursion to its fixed point;
* ``M = 2 beta S^T P S`` with ``S = pinv(ds/dx) diag(scale)`` (the state offset of a scaled value input), so that
  ``1/2 s~^T M s~ = beta delta^T P delta``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .interface import ModelView, PredictionModel, model_name

LQR_INPUT_RIDGE: float = 1e-3
"""Added to the LQR's input weight ``R`` (reward units per input unit squared): a reward that does not weigh the input
(the cart-pole's) would leave the Riccati recursion without one."""
_OPTS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12, "ipopt.max_iter": 500}


def goal_equilibrium(model: PredictionModel, goal: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(x* (nx,), u* (nu,))``: a model equilibrium ``F(x*, u*) = x*`` whose value input (under a zero reference) is
    ``goal``; ``ValueError`` if there is none."""
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    ref = ca.DM.zeros(model.nr)
    miss = (model.value_input(x, ref) - ca.DM(goal)) / ca.DM(scale)
    nlp = {"x": ca.vertcat(x, u), "f": ca.sumsqr(miss), "g": model.discrete_dynamics()(x, u) - x}
    solver = ca.nlpsol("goal_equilibrium", "ipopt", nlp, _OPTS)
    x_lb, x_ub, u_lb, u_ub = (np.asarray(b, dtype=float) for b in model.bounds())
    lb, ub = np.concatenate([x_lb, u_lb]), np.concatenate([x_ub, u_ub])
    sol = solver(x0=np.clip(np.zeros(len(lb)), lb, ub), lbx=lb, ubx=ub, lbg=0.0, ubg=0.0)
    z = np.array(sol["x"]).ravel()
    if not solver.stats()["success"] or float(sol["f"]) > 1e-10:
        raise ValueError(
            f"{model_name(model)} has no equilibrium F(x, u) = x whose value input is the goal {tuple(goal)} (the "
            f"closest misses it by {float(sol['f']) ** 0.5:.3g} scaled units): an LQR prior needs one."
        )
    return z[: model.nx], z[model.nx :]


def discounted_riccati(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, gamma: float,
                       tol: float = 1e-10, max_iter: int = 100_000) -> np.ndarray:  # fmt: skip
    """``P (nx, nx)`` of the cost-to-go ``V(x) = x^T P x = min_u (x'^T Q x' + u^T R u + gamma V(x'))``, ``x' = A x + B u``
    (the stage cost on the state reached, as the MPC's reward stages), by the Riccati recursion from ``P = 0``.

    :raises ValueError: if it does not converge (the pair ``(A, B)`` is not stabilisable under the discount)
    """
    p = np.zeros_like(q)
    for _ in range(max_iter):
        w = q + gamma * p
        gain = np.linalg.solve(r + b.T @ w @ b, b.T @ w @ a)  # (nu, nx)
        p_next = a.T @ w @ a - a.T @ w @ b @ gain
        p_next = (p_next + p_next.T) / 2
        if np.max(np.abs(p_next - p)) <= tol * (1 + np.max(np.abs(p_next))):
            return p_next
        p = p_next
    raise ValueError(f"the discounted Riccati recursion did not converge in {max_iter} iterations (gamma={gamma}).")


def _stage_weights(model: PredictionModel, x_eq: np.ndarray, u_eq: np.ndarray, input_weight: float):  # type: ignore[no-untyped-def]
    """``(Q, R)`` of the LQR stage cost at the equilibrium, from the reward's curvature (see the module docstring)."""
    if not ModelView(model).reward_is_differentiable:
        raise ValueError(
            f"{model_name(model)}'s reward is not differentiable (reward_is_differentiable=False): it has no "
            "curvature for an LQR prior; use value_lqr_weight=0."
        )
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    r = model.reward(x, u, ca.DM.zeros(model.nr))
    q = -0.5 * np.array(ca.Function("hx", [x, u], [ca.hessian(r, x)[0]])(x_eq, u_eq))
    r_u = -0.5 * np.array(ca.Function("hu", [x, u], [ca.hessian(r, u)[0]])(x_eq, u_eq))
    r_u = r_u + (input_weight + LQR_INPUT_RIDGE) * np.eye(model.nu)
    return (q + q.T) / 2, (r_u + r_u.T) / 2


def lqr_cost_to_go(model: PredictionModel, goal: np.ndarray, scale: np.ndarray, gamma: float,
                   input_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``(P (nx, nx), x* (nx,))``: the discounted LQR cost-to-go ``delta^T P delta`` of the model linearised at the
    goal's equilibrium ``x*`` (see the module docstring; the arguments as :func:`lqr_envelope`'s)."""
    x_eq, u_eq = goal_equilibrium(model, goal, scale)
    x, u = ca.SX.sym("x", model.nx), ca.SX.sym("u", model.nu)
    f = model.discrete_dynamics()(x, u)
    a = np.array(ca.Function("a", [x, u], [ca.jacobian(f, x)])(x_eq, u_eq))
    b = np.array(ca.Function("b", [x, u], [ca.jacobian(f, u)])(x_eq, u_eq))
    q, r = _stage_weights(model, x_eq, u_eq, input_weight)
    return discounted_riccati(a, b, q, r, gamma), x_eq


def lqr_envelope(model: PredictionModel, goal: np.ndarray, scale: np.ndarray, gamma: float, weight: float,
                 input_weight: float = 0.0) -> np.ndarray:  # fmt: skip
    """The envelope matrix ``M (n_value, n_value)`` in the scaled value input with ``1/2 s~^T M s~ = weight delta^T P
    delta`` near the goal (see the module docstring).

    :param model: the prediction model
    :param goal: the value input of the goal ``(n_value,)`` (the value's input offset)
    :param scale: the value input's scale ``(n_value,)``
    :param gamma: the discount of the cost-to-go (the MPC's)
    :param weight: ``beta >= 0``, the share of the LQR cost-to-go in the envelope
    :param input_weight: the MPC's ``input_weight`` (its stage cost on the input)
    """
    goal, scale = np.asarray(goal, dtype=float), np.asarray(scale, dtype=float)
    p, x_eq = lqr_cost_to_go(model, goal, scale, gamma, input_weight)
    x = ca.SX.sym("x", model.nx)
    jac_s = np.array(ca.Function("js", [x], [ca.jacobian(model.value_input(x, ca.DM.zeros(model.nr)), x)])(x_eq))
    s_map = np.linalg.pinv(jac_s) @ np.diag(scale)  # (nx, n_value): the state offset of a scaled value input
    m = 2.0 * weight * s_map.T @ p @ s_map
    return (m + m.T) / 2
