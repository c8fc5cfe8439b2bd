"""The value's goal derived from the reward (sb3_dvmpc.mpc.goal) for models that name none."""

from __future__ import annotations

import warnings

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from test_sqp import DoubleIntegrator

from cartpole_envs.prediction import CartPolePredictionModel
from dvmpc_experiments.hintless import CartPoleWithoutGoal, UGVWithoutGoal, without_goal
from sb3_dvmpc import DVMPC
from sb3_dvmpc.mpc.goal import derive_value_goal
from ugv_envs.prediction import UGVPredictionModel


class Parking(DoubleIntegrator):
    """Park at 1.5 m: reward ``-(p - 1.5)^2 - 0.1 v^2``; the only steady states are at rest, so the goal is (1.5, 0)."""

    def reward(self, x: ca.SX, u: ca.SX, ref: ca.SX) -> ca.SX:
        return -((x[0] - 1.5) ** 2) - 0.1 * x[1] ** 2


def test_the_goal_is_the_best_steady_state() -> None:
    # (the tie-break may give up 1e-10 of reward: 1e-5 m here)
    np.testing.assert_allclose(derive_value_goal(Parking()), [1.5, 0.0], atol=2e-5)
    # The robots' derived goals are the ones their models name.
    for model in (UGVPredictionModel(), CartPolePredictionModel()):
        np.testing.assert_allclose(derive_value_goal(model, np.asarray(model.value_input_scale)), model.value_input_goal,
                                   atol=1e-6)  # fmt: skip


def test_a_reward_that_is_not_differentiable_gives_no_goal() -> None:
    assert derive_value_goal(CartPolePredictionModel(reward="sparse")) is None


def test_hintless_models_learn_around_the_derived_goal(tmp_path) -> None:
    env = gym.make("ugv_envs:UGV/PathTracking-v0", max_episode_steps=20)
    hinted = DVMPC("MpcPolicy", env, seed=0, learning_starts=10, batch_size=8)
    with pytest.warns(UserWarning, match=r"UGVWithoutGoal names no value_input_goal: the value's goal is derived"):
        hintless = DVMPC("MpcPolicy", env, seed=0, learning_starts=10, batch_size=8,
                         policy_kwargs={"prediction_model": without_goal(env.unwrapped.prediction_model())})  # fmt: skip
    assert not hasattr(hintless.policy.prediction_model, "value_input_goal")
    assert hintless.policy.value_spec.goal_peak and hinted.policy.value_spec.goal_peak
    np.testing.assert_allclose(hintless.policy.value_spec.offset, hinted.policy.value_spec.offset, atol=1e-6)
    hintless.learn(30)
    hintless.save(tmp_path / "hintless.zip")
    # The derived goal is saved with the policy: the loaded one neither derives nor warns again.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loaded = DVMPC.load(tmp_path / "hintless.zip", env=env)
    assert loaded.policy.value_spec == hintless.policy.value_spec


def test_no_derivable_goal_is_said_and_the_value_has_no_peak() -> None:
    env = gym.make("cartpole_envs:CartPole/SwingUpSparse-v0", max_episode_steps=20)
    model = CartPoleWithoutGoal.__new__(CartPoleWithoutGoal)
    model.__dict__.update(env.unwrapped.prediction_model().__dict__)
    with pytest.warns(UserWarning, match="cannot be derived from its reward"):
        algo = DVMPC("MpcPolicy", env, seed=0, policy_kwargs={"prediction_model": model})
    assert not algo.policy.value_spec.goal_peak and np.all(algo.policy.value_spec.offset == 0)
    with pytest.raises(TypeError, match="no goal-less variant"):
        without_goal(Parking())
    assert isinstance(without_goal(UGVPredictionModel()), UGVWithoutGoal)
