"""Bad input gets an error or a warning that names the value and what is allowed (issue 20, item 3)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sb3_dvmpc import DVMPC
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
