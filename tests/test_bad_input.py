"""Bad input gets an error or a warning that names the value and what is allowed (issue 20, item 3)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from test_sqp import DoubleIntegrator

from sb3_dvmpc import DVMPC
from sb3_dvmpc.mpc import check_prediction_model
from sb3_dvmpc.policies import parse_net_arch

UGV = "ugv_envs:UGV/PathTracking-v0"


def make_model(env: gym.Env | None = None, **kwargs) -> DVMPC:
    env = env if env is not None else gym.make(UGV, max_episode_steps=30)
    defaults = dict(learning_starts=10, batch_size=8, seed=0, n_steps=3, policy_kwargs={"net_arch": [8]})
    return DVMPC("MpcPolicy", env, **{**defaults, **kwargs})


# ------------------------------------------------------------------------------------------------- predict_value
def test_predict_value_tracks_no_gradient() -> None:
    model = make_model()
    obs = model.observation_space.sample()
    for target in (False, True):
        value = model.policy.predict_value(obs, target=target)
        assert value.requires_grad is False and value.grad_fn is None
        assert value.shape == ()


# ------------------------------------------------------------------------------------------------------ net_arch
@pytest.mark.parametrize(
    ("given", "widths"),
    [(64, (64,)), ([64, 64], (64, 64)), ((32,), (32,)), ([], ()), (np.int64(8), (8,)), ({"vf": [16, 8]}, (16, 8))],
)
def test_net_arch_forms(given, widths) -> None:
    assert parse_net_arch(given) == widths


@pytest.mark.parametrize("bad", ["64", "[64, 64]", [64, "64"], [0], [-8], 0, 2.5, True, [64.0], None])
def test_bad_net_arch_is_refused_by_value(bad) -> None:
    with pytest.raises(ValueError, match=r"net_arch=.*is invalid; allowed: an int \(one hidden layer\), a list or tuple"):
        parse_net_arch(bad)


@pytest.mark.parametrize("bad", [{"pi": [64], "vf": [64]}, {"pi": [64], "qf": [64]}, {"qf": [64]}])
def test_sb3_dicts_other_than_vf_say_the_policy_has_only_a_value_net(bad) -> None:
    with pytest.raises(ValueError, match=r"MpcPolicy has only a value net V\(s\).*the only dict key is 'vf'"):
        parse_net_arch(bad)


def test_net_arch_is_checked_at_construction() -> None:
    with pytest.raises(ValueError, match=r"net_arch='64' is invalid"):
        make_model(policy_kwargs={"net_arch": "64"})
    model = make_model(policy_kwargs={"net_arch": {"vf": [16]}})
    assert model.policy.net_arch == (16,) and model.policy.value_spec.net_arch == (16,)


# --------------------------------------------------------------------------------------- the prediction model
class NoRewardFlag(DoubleIntegrator):
    """A model that lacks ``reward_is_differentiable``."""

    def __getattribute__(self, name: str):
        if name == "reward_is_differentiable":
            raise AttributeError(name)
        return super().__getattribute__(name)


class WrongNx(DoubleIntegrator):
    nx = 3  # the dynamics have 2 states


class ValuePastNx(DoubleIntegrator):
    def value_input(self, x, ref):
        return x[2:4]  # reads past nx = 2


class WrongNValue(DoubleIntegrator):
    n_value = 3  # value_input gives 2


class WrongBounds(DoubleIntegrator):
    def bounds(self):
        return -np.ones(2), np.ones(2), -np.ones(2), np.ones(2)  # nu = 1


def double_integrator_env() -> gym.Env:
    from gymnasium.envs.classic_control import PendulumEnv

    env = PendulumEnv()
    env.observation_space = gym.spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)
    env.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    return env


def test_a_missing_member_is_named_by_dvmpc() -> None:
    with pytest.raises(TypeError, match=r"NoRewardFlag is not a PredictionModel: it lacks \['reward_is_differentiable'\]"):
        DVMPC("MpcPolicy", double_integrator_env(), policy_kwargs={"prediction_model": NoRewardFlag()})


@pytest.mark.parametrize(
    ("model", "message"),
    [
        (WrongNx(), r"WrongNx.discrete_dynamics\(\) is .*x of 2, u of 1, x_next of 2 entries.*nx=3, nu=1"),
        (ValuePastNx(), r"ValuePastNx.value_input\(x \(2,\), ref \(1,\)\) failed on CasADi symbols.*out of bounds"),
        (WrongNValue(), r"WrongNValue.value_input\(x, ref\) has 2 entries, but WrongNValue.n_value=3"),
        (WrongBounds(), r"WrongBounds.bounds\(\) gives u_lb of 2 entries; expected 1"),
    ],
)
def test_inconsistent_sizes_are_named(model, message) -> None:
    with pytest.raises(ValueError, match=message):
        check_prediction_model(model)
    with pytest.raises(ValueError, match=message):
        DVMPC("MpcPolicy", double_integrator_env(), policy_kwargs={"prediction_model": model})


def test_the_robots_conform() -> None:
    from cartpole_envs.prediction import CartPolePredictionModel
    from ugv_envs.prediction import UGVPredictionModel

    for reward in ("dense", "sparse"):
        check_prediction_model(UGVPredictionModel(reward=reward))
        check_prediction_model(CartPolePredictionModel(reward=reward))
    check_prediction_model(DoubleIntegrator())
