"""The cart-pole's prediction model agrees with the env it predicts, and the MPC plans with it (``nr = 0``)."""

from __future__ import annotations

import math
import pickle

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
import torch

from cartpole_envs.model import CartPoleParams, cartpole_ode, nominal_step
from cartpole_envs.prediction import CartPolePredictionModel
from cartpole_envs.rewards import dense_reward, sparse_reward
from cartpole_envs.symmetry import mirror_obs
from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import run_episode
from sb3_dvmpc.mpc import MpcSettings, MpcSolver, PredictionModel, check_prediction_model
from sb3_dvmpc.mpc.interface import ModelView


def _env(tau: float = 0.0, reward: str = "dense") -> gym.Env:
    return gym.make("cartpole_envs:CartPole/SwingUp-v0", force_time_constant=tau, reward=reward)


STATES = np.array([[0.3, -0.5, 2.0, 1.5], [-1.0, 2.0, -0.4, -6.0], [0.0, 0.0, math.pi, 0.0], [2.2, 0.1, 7.0, 3.0]])


def test_implements_the_protocol_and_pickles() -> None:
    model = CartPolePredictionModel()
    check_prediction_model(model)
    assert isinstance(model, PredictionModel)
    assert (model.nx, model.nu, model.nr, model.n_value) == (4, 1, 0, 6)
    assert pickle.loads(pickle.dumps(model)) == model
    assert _env().unwrapped.prediction_model() == model
    assert _env(reward="sparse").unwrapped.prediction_model() == CartPolePredictionModel(reward="sparse")
    with pytest.raises(ValueError, match="reward='shaped' is not allowed"):
        CartPolePredictionModel(reward="shaped")


def test_numpy_and_casadi_dynamics_agree() -> None:
    model, p = CartPolePredictionModel(), CartPoleParams()
    f, f_d = model.dynamics(), model.discrete_dynamics()
    for s, force in zip(STATES, (3.0, -10.0, 0.0, 7.5), strict=True):
        np.testing.assert_allclose(np.array(f(s, force)).ravel(), cartpole_ode(s, force, p), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(np.array(f_d(s, force)).ravel(), nominal_step(s, force, p), rtol=1e-13, atol=1e-13)
    # Batched numpy rows agree with single ones.
    np.testing.assert_allclose(cartpole_ode(STATES, np.ones((4, 1)), p)[1], cartpole_ode(STATES[1], 1.0, p))


def test_the_discrete_model_predicts_the_ideal_plant() -> None:
    env = _env()
    model = ModelView(env.unwrapped.prediction_model())  # split_observation: the numpy form of observation_function
    obs, _ = env.reset(seed=4)
    f_d = model.discrete_dynamics()
    for a in (0.7, -1.0, 0.1, 0.9):
        x0, ref = model.split_observation(obs, 10)
        assert ref.shape == (11, 0)
        predicted = np.array(f_d(x0, 10.0 * a)).ravel()
        obs, *_ = env.step(np.array([a], dtype=np.float32))
        x1, _ = model.split_observation(obs, 10)
        np.testing.assert_allclose(x1, predicted, atol=1e-6)  # the observation's float32


def test_split_observation_and_value_input() -> None:
    env = _env(tau=0.1)
    model = ModelView(env.unwrapped.prediction_model())
    env.reset(seed=0, options={"state": [0.4, -0.3, 2.9, 1.2]})
    obs, *_ = env.step(np.array([0.5], dtype=np.float32))
    s = env.unwrapped.plant_state
    x0, _ = model.split_observation(obs, 5)
    np.testing.assert_allclose(x0, [s[0], s[1], math.atan2(math.sin(s[2]), math.cos(s[2])), s[3]], atol=1e-6)
    value_in = np.array(model.value_input(ca.DM(x0), ca.DM(0, 1))).ravel()
    np.testing.assert_allclose(value_in, model.value_input_from_obs(obs), atol=1e-6)
    np.testing.assert_array_equal(model.value_input_from_obs(torch.as_tensor(obs[None])).numpy()[0, :5], obs[:5])
    assert model.value_input_goal == (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    goal_obs = np.array([*model.value_input_goal[:5], 0.0, 0.0])
    np.testing.assert_array_equal(model.value_input_from_obs(mirror_obs(goal_obs)), model.value_input_goal)
    with pytest.raises(ValueError, match="1..200"):
        model.split_observation(obs, 201)
    with pytest.raises(ValueError, match="shape"):
        model.split_observation(obs[:5], 5)


def test_the_energy_value_input() -> None:
    model = CartPolePredictionModel()
    assert model.n_value == 6 and model.value_input_goal == (0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    assert model != CartPolePredictionModel(value_energy=False) and pickle.loads(pickle.dumps(model)) == model
    c = 2 * 0.5 / (3 * 9.81)  # 2 l / (3 g) of the default pole
    obs = np.array([[0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # upright rest: e = 0
                    [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # hanging still: e = -2
                    [0.3, -1.0, 0.0, 0.5, math.sqrt(2 / c), 0.0, 0.0],  # a swing at the bottom that reaches the top
                    [0.3, 0.6, 0.8, -0.5, -2.0, 1.0, 0.0]])  # fmt: skip
    e = model.value_input_from_obs(obs)[:, 5]
    np.testing.assert_allclose(e, [0.0, -2.0, 0.0, c * 4.0 + 0.6 - 1.0], atol=1e-12)
    np.testing.assert_allclose(model.value_input_from_obs(torch.as_tensor(obs)).numpy(), model.value_input_from_obs(obs))
    np.testing.assert_allclose(model.value_input_from_obs(mirror_obs(obs))[:, 5], e)  # the mirror keeps the energy
    for row in obs:
        x0, ref = ModelView(model).split_observation(row, 5)
        np.testing.assert_allclose(np.array(model.value_input(ca.DM(x0), ca.DM(ref[0]))).ravel(),
                                   model.value_input_from_obs(row), atol=1e-12)  # fmt: skip
    old = CartPolePredictionModel.__new__(CartPolePredictionModel)
    old.__setstate__({"params": CartPoleParams(), "reward_type": "dense"})  # the state of a model pickled before the option
    assert not old.value_energy and old.n_value == 5
    with pytest.raises(ValueError, match="value_energy='yes'"):
        CartPolePredictionModel(value_energy="yes")


@pytest.mark.parametrize(("energy", "swing_first"), [(True, True), (False, False)])
def test_only_the_energy_lets_the_untrained_value_rank_a_swing_above_hanging_still(energy: bool, swing_first: bool) -> None:
    # The design's reason: a concave value of the five state entries prefers hanging still to the swing that reaches the
    # top; with the energy error among its inputs the same untrained value prefers the swing.
    env = _env()
    model = CartPolePredictionModel(value_energy=energy)
    policy = DVMPC("MpcPolicy", env, policy_kwargs={"prediction_model": model, "value_envelope": 1.0}, seed=0).policy
    swing = np.array([0.0, -1.0, 0.0, 0.0, math.sqrt(2 / model.energy_coefficient), 0.0, 0.0])
    hanging = np.array([0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    v_swing, v_hanging = policy.predict_value(np.stack([swing, hanging])).tolist()
    assert (v_swing > v_hanging) == swing_first


@pytest.mark.parametrize("reward", ["dense", "sparse"])
def test_the_model_reward_is_the_env_reward(reward: str) -> None:
    model = CartPolePredictionModel(reward=reward)
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    r_fn = ca.Function("r", [x, u], [model.reward(x, u, ca.SX(0, 1))])
    fn = dense_reward if reward == "dense" else sparse_reward
    for s in [*STATES, np.array([0.1, 0.0, 0.2, 0.0])]:
        expected = fn(s[0], math.cos(s[2]), math.sin(s[2]), s[1], s[3])
        assert float(r_fn(s, 0.0)) == pytest.approx(expected, abs=1e-12)
    rho = model.reward_residuals(x, u, ca.SX(0, 1))
    assert model.reward_is_differentiable == (reward == "dense") and (rho is None) == (reward == "sparse")
    if rho is not None:
        rho_fn = ca.Function("rho", [x], [rho])
        for s in STATES:
            assert -float(ca.sumsqr(rho_fn(s))) == pytest.approx(float(r_fn(s, 0.0)), abs=1e-12)


def test_tracking_error_bounds_and_actions() -> None:
    model = CartPolePredictionModel()
    x = ca.SX.sym("x", 4)
    err = ca.Function("e", [x], [model.tracking_error(x, ca.SX(0, 1), ca.SX(0, 1))])
    np.testing.assert_allclose(np.array(err([0.5, 1.0, math.pi, 2.0])).ravel(), [0.5, 2.0, 0.0, 1.0, 2.0], atol=1e-15)
    q, r, qn = model.expert_weights()
    assert q.shape == qn.shape == (5,) and r.shape == (1,) and np.all(q > 0) and np.all(r > 0)
    x_lb, x_ub, u_lb, u_ub = model.bounds()
    assert (x_lb[0], x_ub[0], u_lb[0], u_ub[0]) == (-2.4, 2.4, -10.0, 10.0) and np.all(np.isfinite(x_ub))
    view = ModelView(model)  # action_from_plan: the numpy form of action_function
    np.testing.assert_array_equal(view.action_from_plan(np.zeros(4), np.array([4.0])), [0.4])
    np.testing.assert_array_equal(view.action_from_plan(np.zeros(4), np.array([-40.0])), [-1.0])
    # The safe action brakes the cart: it opposes its velocity, within the limit.
    assert model.safe_action(np.array([0.0, 0.2, 0.0, 0.0]))[0] == pytest.approx(-1.1 * 0.2 / 0.05 / 10)
    assert model.safe_action(np.array([0.0, -5.0, 0.0, 0.0]))[0] == 1.0


def test_the_shift_rewraps_the_angle_only() -> None:
    model = CartPolePredictionModel()

    def shift(x: np.ndarray, prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:  # states as rows (K, 4)
        return np.array(model.shift_function(len(x))(x.T, prev, nxt)).T

    plan = np.array([[0.1, 0.2, 3.0, 2.0], [0.11, 0.2, 3.2, 2.0], [0.12, 0.2, 3.4, 2.0]])
    obs_prev = np.zeros(7)
    # The pole swung through the bottom: the next observation's angle is 3.2 - 2 pi.
    obs_next = np.array([0.11, math.cos(3.2), math.sin(3.2), 0.2, 2.0, 0, 0])
    shifted = shift(plan[1:], obs_prev, obs_next)
    np.testing.assert_allclose(shifted[:, 2], plan[1:, 2] - 2 * math.pi)
    np.testing.assert_array_equal(shifted[:, [0, 1, 3]], plan[1:, [0, 1, 3]])
    obs_same = np.array([0.1, math.cos(3.0), math.sin(3.0), 0.2, 2.0, 0, 0])
    np.testing.assert_array_equal(shift(plan[:1], obs_prev, obs_same), plan[:1])


@pytest.mark.parametrize("mode", ["expert", "naive"])
def test_the_mpc_plans_mirror_images_of_mirrored_observations(mode: str) -> None:
    env = _env(tau=0.1)
    model = env.unwrapped.prediction_model()
    solver, mirrored = (MpcSolver(model, MpcSettings(mode=mode, horizon=30)) for _ in range(2))
    obs, _ = env.reset(seed=1)
    for _ in range(15):
        res, res_m = solver.step(obs), mirrored.step(mirror_obs(obs))
        assert res.success and res_m.success
        np.testing.assert_allclose(res_m.action, -res.action, atol=1e-6)
        obs, *_ = env.step(res.action.astype(np.float32))


def test_modes_that_need_the_reward_refuse_the_sparse_model() -> None:
    with pytest.raises(ValueError, match="not differentiable"):
        MpcSolver(CartPolePredictionModel(reward="sparse"), MpcSettings(mode="naive"))
    MpcSolver(CartPolePredictionModel(reward="sparse"), MpcSettings(mode="expert"))


def test_expert_mpc_swings_the_pole_up_and_holds_it() -> None:
    """One hanging start (the full sweep is ``tests/test_cartpole_swingup.py``)."""
    env = _env()
    policy = DVMPC("MpcPolicy", env, policy_kwargs={"mode": "expert", "horizon": 40}).policy
    record = run_episode(policy, env, seed=0, info_keys=("theta",))
    cos = np.cos(record.trace("theta"))
    assert record.length == 200 and not record.terminated and record.mpc_failures == 0
    assert cos[0] < -0.99 and cos[-100:].min() > 0.95
