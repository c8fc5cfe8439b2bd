"""The UGV's prediction model agrees with the env it predicts."""

from __future__ import annotations

import pickle

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
import torch

from sb3_dvmpc.mpc import MpcSettings, MpcSolver, PredictionModel, check_prediction_model
from sb3_dvmpc.mpc.interface import ModelView
from ugv_envs.model import control_point
from ugv_envs.prediction import UGVPredictionModel


def _env(path: str = "curves", tau: float = 0.0, reward: str = "dense") -> gym.Env:
    return gym.make("ugv_envs:UGV/PathTracking-v0", path=path, turn_time_constant=tau, reward=reward)


def test_implements_the_protocol_and_pickles() -> None:
    model = UGVPredictionModel()
    check_prediction_model(model)
    assert isinstance(model, PredictionModel)
    assert pickle.loads(pickle.dumps(model)) == model
    assert _env().unwrapped.prediction_model() == model


def test_split_observation_places_the_control_point_at_the_error() -> None:
    env = _env(path="random")
    model = ModelView(env.unwrapped.prediction_model())  # the numpy form of observation_function
    obs, _ = env.reset(seed=3)
    x0, ref = model.split_observation(obs, 20)
    px, py = control_point(x0, model.params)
    assert (px, py, x0[2]) == pytest.approx(tuple(obs[:3]), abs=1e-6)
    np.testing.assert_allclose(x0[3:], obs[5:7], atol=1e-7)
    assert ref.shape == (21, 5) and np.all(ref[0, :3] == 0)
    np.testing.assert_allclose(ref[1:, :3].ravel(), obs[7:], atol=1e-7)
    with pytest.raises(ValueError, match="1..20"):
        model.split_observation(obs, 21)


def test_reference_rates_by_hand() -> None:
    """A preview along a circle of radius 2 m at 0.5 m/s: speed 0.5 m/s, turn rate 0.25 rad/s at every stage; the
    last stage of a full-length horizon repeats the rate before it."""
    model = UGVPredictionModel(preview_steps=4)
    t = 0.1 * np.arange(1, 5)
    angle = 0.25 * t
    preview = np.column_stack([2 * np.sin(angle), 2 * (1 - np.cos(angle)), angle]).ravel()
    obs = np.concatenate([[0.1, -0.2, 0.05, 0.4, 0.3], [0.45, 0.2], preview])
    chord = 2 * 2 * np.sin(0.025 / 2) / 0.1  # |P_(k+1) - P_k| / dt on the circle
    for horizon in (2, 4):
        _, ref = ModelView(model).split_observation(obs, horizon)
        np.testing.assert_allclose(ref[:, 3], chord, rtol=1e-6)
        np.testing.assert_allclose(ref[:, 4], 0.25, rtol=1e-6)
    # The value input: the command (0.45, 0.2) relative to those rates.
    np.testing.assert_allclose(model.value_input_from_obs(obs), [0.1, -0.2, 0.05, 0.45 - chord, 0.2 - 0.25], atol=1e-6)
    absolute = UGVPredictionModel(preview_steps=4, value_rates="absolute")
    np.testing.assert_allclose(absolute.value_input_from_obs(obs), [0.1, -0.2, 0.05, 0.45, 0.2])
    assert model.value_input_goal == (0.0,) * 5 and absolute.value_input_goal == (0.0, 0.0, 0.0, 0.5, 0.0)
    with pytest.raises(ValueError, match="value_rates"):
        UGVPredictionModel(value_rates="curvature")


def test_unpickled_old_model_keeps_absolute_rates() -> None:
    model = UGVPredictionModel()
    state = dict(model.__dict__)
    del state["value_rates"]  # a model pickled before the option
    old = UGVPredictionModel.__new__(UGVPredictionModel)
    old.__setstate__(state)
    assert old.value_rates == "absolute"


def test_value_input_torch_matches_numpy() -> None:
    env = _env(path="random")
    model = env.unwrapped.prediction_model()
    obs, _ = env.reset(seed=4)
    batch = np.stack([obs, env.step(np.array([0.3, 0.5]))[0]])
    np.testing.assert_allclose(
        model.value_input_from_obs(torch.as_tensor(batch)).numpy(), model.value_input_from_obs(batch), atol=1e-6
    )




def test_value_input_and_reward_match_the_env() -> None:
    for reward in ("dense", "sparse"):
        env = _env(path="random", reward=reward)
        model = ModelView(env.unwrapped.prediction_model())
        x, u, r = ca.SX.sym("x", 5), ca.SX.sym("u", 2), ca.SX.sym("r", model.nr)
        value_input = ca.Function("s", [x, r], [model.value_input(x, r)])
        reward_fn = ca.Function("rw", [x, u, r], [model.reward(x, u, r)])
        obs, _ = env.reset(seed=1)
        rng = np.random.default_rng(0)
        for _ in range(15):
            obs, rew, *_ = env.step(rng.uniform(-1, 1, 2))
            x0, ref = model.split_observation(obs, 20)
            np.testing.assert_allclose(np.array(value_input(x0, ref[0])).ravel(), model.value_input_from_obs(obs), atol=1e-6)
            # The reward of a step is the reward of the state it reached: the new observation's.
            assert float(reward_fn(x0, np.zeros(2), ref[0])) == pytest.approx(rew, abs=1e-6)


def test_shifted_plan_state_matches_the_next_observation_at_tau_zero() -> None:
    """At tau = 0 the nominal model is the plant, so the shifted plan's state 1 is the next initial state."""
    env = _env(path="curves")
    model = ModelView(env.unwrapped.prediction_model())
    solver = MpcSolver(model.model, MpcSettings(mode="expert"))
    shift = model.shift_function(20)
    obs, _ = env.reset(seed=0)
    for k in range(30):
        result = solver.step(obs, episode_start=k == 0)
        next_obs, *_ = env.step(result.action)
        shifted = np.array(shift(result.x_plan[1:].T, obs, next_obs)).T  # (20, 5)
        x0_next, _ = model.split_observation(next_obs, 20)
        np.testing.assert_allclose(shifted[0], x0_next, atol=1e-4)
        obs = next_obs


def test_actions_by_hand() -> None:
    model = ModelView(UGVPredictionModel())  # action_from_plan: the numpy form of action_function
    # v0 + a dt = 0.5 + 1 * 0.1 = 0.6 m/s -> (0.6 - 0.25) / 0.75; omega 0.2 + 3 * 0.1 = 0.5 -> 0.5 / 1.5.
    np.testing.assert_allclose(
        model.action_from_plan(np.array([0, 0, 0, 0.5, 0.2]), np.array([1.0, 3.0])), [0.35 / 0.75, 1 / 3]
    )
    # Braking from (0.5, -1.0): v -> 0.4 (a_max dt = 0.1), omega -> -0.7 (alpha_max dt = 0.3).
    np.testing.assert_allclose(model.safe_action(np.array([0, 0, 0, 0.5, -1.0])), [0.15 / 0.75, -0.7 / 1.5])
    # Braking never overshoots zero.
    np.testing.assert_allclose(model.safe_action(np.array([0, 0, 0, 0.05, 0.1])), [-0.25 / 0.75, 0.0])
    with pytest.raises(ValueError, match="reward"):
        UGVPredictionModel(reward="shaped")


def test_mirror_maps_make_the_mpc_equivariant() -> None:
    """The mirrored observation gets the mirrored action: the model's mirror maps match its dynamics and costs."""
    env = _env(path="random")
    model = env.unwrapped.prediction_model()
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        action = MpcSolver(model, MpcSettings(mode="expert")).step(obs).action
        mirrored = MpcSolver(model, MpcSettings(mode="expert")).step(model.mirror_obs(obs)).action
        np.testing.assert_allclose(model.mirror_action(mirrored), action, atol=1e-6)
        np.testing.assert_allclose(model.mirror_obs(model.mirror_obs(obs)), obs)


def test_shift_function_re_expresses_a_plan_in_the_next_frame() -> None:
    """Positions rotate into preview pose 1's frame by hand; headings move by dpsi and whole turns, the first one to
    within pi of the next observation's heading error (plans some turns away re-wrap too)."""
    env = _env(path="random")
    model = env.unwrapped.prediction_model()
    shift = model.shift_function(21)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=2)
    for _ in range(10):
        next_obs, *_ = env.step(rng.uniform(-1, 1, 2))
        x = rng.normal(size=(21, 5))
        x[:, 2] += rng.uniform(-10, 10)
        out = np.array(shift(x.T, obs, next_obs)).T  # (21, 5)
        dx, dy, dpsi = obs[7:10].astype(float)  # preview pose 1, as CasADi reads it (float64)
        c, s = np.cos(dpsi), np.sin(dpsi)
        np.testing.assert_allclose(out[:, 0], c * (x[:, 0] - dx) + s * (x[:, 1] - dy), atol=1e-12)
        np.testing.assert_allclose(out[:, 1], -s * (x[:, 0] - dx) + c * (x[:, 1] - dy), atol=1e-12)
        turns = (x[:, 2] - dpsi - out[:, 2]) / (2 * np.pi)
        np.testing.assert_allclose(turns, np.round(turns[0]), atol=1e-9)  # one whole number of turns for the plan
        assert abs(out[0, 2] - next_obs[2]) <= np.pi + 1e-9
        np.testing.assert_array_equal(out[:, 3:], x[:, 3:])
        obs = next_obs
    with pytest.raises(ValueError, match="1..20"):
        model.observation_function(21)
