"""The LQR prior of the value's envelope (sb3_dvmpc.mpc.lqr): the Riccati fixed point, its map into the value's scaled
input, and what it is for: a 5-step plan that swings the cart-pole up and keeps it."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from cartpole_envs.prediction import CartPolePredictionModel
from cartpole_envs.success import held_upright
from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import run_episode
from sb3_dvmpc.mpc.lqr import discounted_riccati, goal_equilibrium, lqr_cost_to_go, lqr_envelope


def test_scalar_riccati_is_the_golden_ratio() -> None:
    # x' = x + u, cost x'^2 + u^2, undiscounted: P = (1 + P) / (2 + P), so P^2 + P - 1 = 0.
    p = discounted_riccati(np.eye(1), np.eye(1), np.eye(1), np.eye(1), gamma=1.0)
    assert p[0, 0] == pytest.approx((math.sqrt(5) - 1) / 2, abs=1e-9)


def test_riccati_fixed_point_is_the_bellman_equation() -> None:
    rng = np.random.default_rng(0)
    a, b = np.eye(3) + 0.1 * rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    q, r, gamma = np.diag([1.0, 2.0, 0.5]), 0.3 * np.eye(2), 0.95
    p = discounted_riccati(a, b, q, r, gamma)
    w = q + gamma * p
    # V(x) = min_u (Ax+Bu)^T W (Ax+Bu) + u^T R u at the minimiser u = -K x.
    k = np.linalg.solve(r + b.T @ w @ b, b.T @ w @ a)
    closed = a - b @ k
    np.testing.assert_allclose(p, closed.T @ w @ closed + k.T @ r @ k, atol=1e-8)
    assert np.linalg.eigvalsh(p).min() > 0


def test_the_envelope_carries_beta_times_the_cost_to_go_near_the_goal() -> None:
    model = CartPolePredictionModel(value_energy=True)
    goal, scale = np.array(model.value_input_goal), np.array(model.value_input_scale)
    x_eq, u_eq = goal_equilibrium(model, goal, scale)
    np.testing.assert_allclose(np.r_[x_eq, u_eq], 0.0, atol=1e-9)  # the upright rest, no force
    m = lqr_envelope(model, goal, scale, gamma=0.99, weight=0.3)
    assert np.linalg.eigvalsh(m).min() > -1e-9
    np.testing.assert_allclose(m[[1, 5]], 0.0, atol=1e-12)  # cos and the energy error are flat at the goal
    one = lqr_envelope(model, goal, scale, gamma=0.99, weight=1.0)
    np.testing.assert_allclose(m, 0.3 * one, rtol=1e-12)
    # A small state offset delta = [x, x_dot, theta, theta_dot] enters the scaled input to first order as
    # [x, 0, theta, x_dot, theta_dot, 0] / scale; the envelope there is beta delta^T P delta, P the cost-to-go.
    delta = np.array([0.3, -0.2, 0.1, 0.5])
    s_tilde = np.array([delta[0], 0.0, delta[2], delta[1], delta[3], 0.0]) / scale
    p, _ = lqr_cost_to_go(model, goal, scale, gamma=0.99)
    assert 0.5 * s_tilde @ one @ s_tilde == pytest.approx(delta @ p @ delta, rel=1e-9)
    # The pole's tilt costs more than the cart's offset, and the cart's offset is coupled to the tilt (cart under pole).
    assert p[2, 2] > p[0, 0] > 0 and abs(p[0, 2]) > 0.1 * math.sqrt(p[0, 0] * p[2, 2])


def test_the_lqr_prior_is_refused_where_it_has_no_meaning() -> None:
    sparse = CartPolePredictionModel(reward="sparse", value_energy=True)
    with pytest.raises(ValueError, match="not differentiable"):
        lqr_envelope(sparse, np.array(sparse.value_input_goal), np.array(sparse.value_input_scale), 0.99, 0.2)
    dense = CartPolePredictionModel(value_energy=False)
    with pytest.raises(ValueError, match="no equilibrium"):  # the pole held still at 90 degrees is no equilibrium
        goal_equilibrium(dense, np.array([0.0, 0.0, 1.0, 0.0, 0.0]), np.ones(5))
    env = gym.make("cartpole_envs:CartPole/SwingUp-v0")
    with pytest.raises(ValueError, match="value_lqr_weight=-1"):
        DVMPC("MpcPolicy", env, policy_kwargs={"value_lqr_weight": -1})


@pytest.mark.parametrize(("beta", "held"), [(0.0, False), (0.2, True)])
def test_a_five_step_plan_keeps_the_pole_up_only_with_the_lqr_prior(beta: float, held: bool) -> None:
    # The untrained value with the energy input swings the pole up at N = 5 (0.25 s); what keeps it up is the LQR
    # prior's coupling of the cart and the pole at the goal.
    env = gym.make("cartpole_envs:CartPole/SwingUp-v0")
    kwargs = {"prediction_model": CartPolePredictionModel(value_energy=True), "horizon": 5, "value_envelope": 1.0,
              "warm_start_tolerance": 1.0, "value_lqr_weight": beta}  # fmt: skip
    policy = DVMPC("MpcPolicy", env, gamma=0.99, policy_kwargs=kwargs, seed=0).policy
    for seed in (1000, 1001):
        record = run_episode(policy, env, seed=seed, info_keys=("theta",))
        assert held_upright(record.trace("theta"), record.length, record.terminated) is held
