"""The cart-pole swing-up env: API checks, rewards, the mirror property, the integrator, the mismatch knob, episode end."""

from __future__ import annotations

import math
import pickle
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import cartpole_envs
from cartpole_envs.model import CartPoleParams, energy, lagged_force, nominal_step, plant_step
from cartpole_envs.rewards import dense_residuals, dense_reward, sparse_reward
from cartpole_envs.swingup_env import CartPoleSwingUpEnv
from cartpole_envs.symmetry import mirror_action, mirror_obs, mirror_state

IDS = list(cartpole_envs.ENV_IDS)
HANGING = [0.0, 0.0, math.pi, 0.0]


# ---------------------------------------------------------------------------- API checkers
@pytest.mark.parametrize("env_id", IDS)
def test_checkers_pass_without_warnings(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(f"cartpole_envs:{env_id}", force_time_constant=0.1)
        gym_check_env(env.unwrapped)
        sb3_check_env(CartPoleSwingUpEnv(reward=cartpole_envs.ENV_IDS[env_id]), warn=True)
        env.close()


def test_ids_differ_in_the_reward_default() -> None:
    assert gym.make("cartpole_envs:CartPole/SwingUp-v0").unwrapped.reward_type == "dense"
    assert gym.make("cartpole_envs:CartPole/SwingUpSparse-v0").unwrapped.reward_type == "sparse"
    assert gym.make("CartPole/SwingUpSparse-v0", reward="dense").unwrapped.reward_type == "dense"


def test_spaces_and_attributes() -> None:
    env = CartPoleSwingUpEnv(force_time_constant=0.1, dt=0.02, force_max=15.0, episode_duration=4.0)
    assert env.params.dt == 0.02 and env.params.force_max == 15.0 and env.tau == 0.1 and env.n_steps == 200
    assert env.action_space.shape == (1,) and env.action_space.low[0] == -1 and env.action_space.high[0] == 1
    high = env.observation_space.high
    assert env.observation_space.shape == (7,) and np.all(np.isfinite(high)) and np.all(env.observation_space.low == -high)
    assert tuple(high[[1, 2, 5, 6]]) == (1.0, 1.0, 15.0, 15.0) and high[0] > 2.4


def test_reset_hangs_the_pole_with_a_seeded_perturbation_and_fresh_objects() -> None:
    env = CartPoleSwingUpEnv()
    obs, info = env.reset(seed=7)
    obs2, info2 = env.reset(seed=7)
    np.testing.assert_array_equal(obs, obs2)
    assert obs is not obs2 and info is not info2 and info["state"] is not info2["state"]
    s = info["state"]
    assert np.all(np.abs(s[[0, 1, 3]]) <= 0.05) and abs(s[2] - math.pi) <= 0.05
    assert obs[1] < -0.99 and obs[5] == obs[6] == 0.0
    assert not np.array_equal(env.reset(seed=8)[0], obs)
    obs, _ = env.reset(options={"state": [0.5, 0.1, 0.2, -0.3]})
    np.testing.assert_allclose(obs, [0.5, math.cos(0.2), math.sin(0.2), 0.1, -0.3, 0, 0], rtol=1e-6)


# ---------------------------------------------------------------------------- rewards
def test_rewards_at_chosen_states() -> None:
    # (x, cos, sin, x_dot, theta_dot)
    assert dense_reward(0.0, 1.0, 0.0, 0.0, 0.0) == 0.0  # upright, centred, at rest
    assert dense_reward(0.0, -1.0, 0.0, 0.0, 0.0) == pytest.approx(-0.7)  # hanging at rest
    # 0.7 * 1/2 + 0.1 * (1.2 / 2.4)^2 + 0.1 * 1/2 + 0.1 * 16 / 32
    assert dense_reward(1.2, 0.0, 1.0, 1.0, 4.0) == pytest.approx(-0.475)
    assert dense_reward(-2.4, -1.0, 0.0, 1e6, -1e6) == pytest.approx(-1.0, abs=1e-9)  # the worst on the rails
    rho = dense_residuals(1.2, 0.0, 1.0, 1.0, 4.0)
    assert rho.shape == (5,) and -np.sum(rho**2) == pytest.approx(-0.475)
    c = math.cos(0.3)  # 0.955: inside the target
    assert sparse_reward(0.2, c, 0.3, 5.0, 5.0) == 0.0
    assert sparse_reward(0.25, c, 0.3, 0.0, 0.0) == -1.0  # the border is outside
    assert sparse_reward(0.0, math.cos(0.33), 0.3, 0.0, 0.0) == -1.0  # cos 0.33 = 0.946
    np.testing.assert_array_equal(sparse_reward(np.array([0.0, 1.0]), np.array([1.0, 1.0]), 0, 0, 0), [0.0, -1.0])


@pytest.mark.parametrize("reward", ["dense", "sparse"])
def test_the_env_pays_the_reward_of_the_state_it_reaches(reward: str) -> None:
    env = CartPoleSwingUpEnv(reward=reward, force_time_constant=0.05)
    env.reset(seed=0, options={"state": [0.1, 0.0, 0.05, 0.0]})
    fn = dense_reward if reward == "dense" else sparse_reward
    for a in (0.3, -0.8, 1.0, 0.0):
        obs, r, *_, info = env.step(np.array([a], dtype=np.float32))
        x, x_dot, theta, theta_dot = info["state"]
        assert r == pytest.approx(fn(x, math.cos(theta), math.sin(theta), x_dot, theta_dot), abs=1e-12)
        assert isinstance(r, float) and info["upright"] == (r == 0.0 if reward == "sparse" else info["upright"])


# ---------------------------------------------------------------------------- the mirror property
@pytest.mark.parametrize("tau", [0.0, 0.1])
@pytest.mark.parametrize("reward", ["dense", "sparse"])
def test_mirrored_start_and_actions_give_mirrored_observations(tau: float, reward: str) -> None:
    env, mirror = (CartPoleSwingUpEnv(reward=reward, force_time_constant=tau) for _ in range(2))
    start = [0.3, -0.2, 2.5, 1.0]
    obs, _ = env.reset(options={"state": start})
    obs_m, _ = mirror.reset(options={"state": mirror_state(start)})
    np.testing.assert_allclose(obs_m, mirror_obs(obs), atol=1e-7)
    rng = np.random.default_rng(1)
    for _ in range(40):
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        obs, r, term, trunc, info = env.step(action)
        obs_m, r_m, term_m, trunc_m, info_m = mirror.step(mirror_action(action))
        np.testing.assert_allclose(obs_m, mirror_obs(obs), atol=1e-6)
        np.testing.assert_allclose(info_m["state"], mirror_state(info["state"]), atol=1e-12)
        assert r_m == pytest.approx(r, abs=1e-12) and (term_m, trunc_m) == (term, trunc)


def test_maps_on_batches_and_tensors() -> None:
    import torch

    obs = np.arange(14, dtype=np.float32).reshape(2, 7)
    np.testing.assert_array_equal(mirror_obs(obs), obs * np.array([-1, 1, -1, -1, -1, -1, -1], dtype=np.float32))
    assert mirror_obs(obs).dtype == np.float32
    np.testing.assert_array_equal(mirror_obs(mirror_obs(obs)), obs)  # an involution
    np.testing.assert_array_equal(mirror_obs(torch.as_tensor(obs)).numpy(), mirror_obs(obs))
    np.testing.assert_array_equal(mirror_action(np.array([[0.5], [-1.0]])), [[-0.5], [1.0]])
    with pytest.raises(ValueError, match="last dimension of 7"):
        mirror_obs(np.zeros(8))
    with pytest.raises(ValueError, match="last dimension of 1"):
        mirror_action(np.zeros(2))


# ---------------------------------------------------------------------------- the integrator and the mismatch knob
def test_free_swing_conserves_energy() -> None:
    # The frictionless model with F = 0: RK4 at dt = 0.05 s drifts by micro-joules over a 2 s swing through the bottom.
    env = CartPoleSwingUpEnv()
    _, info = env.reset(options={"state": [0.0, 0.0, math.pi / 2, 0.0]})
    e0 = info["energy"]
    assert e0 == pytest.approx(0.1 * 9.81 * 0.5)  # m_p g l (1 + cos) with the pole horizontal, at rest
    drift, momentum, reach = [], [], 0.0
    for _ in range(40):
        *_, info = env.step(np.zeros(1))
        x, x_dot, theta, theta_dot = info["state"]
        drift.append(info["energy"] - e0)
        momentum.append(1.1 * x_dot + 0.1 * 0.5 * math.cos(theta) * theta_dot)  # horizontal momentum, 0 at the start
        reach = max(reach, abs(x))
    assert max(map(abs, drift)) < 1e-4 and max(map(abs, momentum)) < 1e-4
    assert reach > 0.01  # the cart swings with the pole: it is not pinned


def test_energy_changes_by_the_force_work() -> None:
    # dE/dt = F x_dot: over one small sub-step the change matches the work F * dx.
    p = CartPoleParams(dt=1e-3)
    s = np.array([0.0, 0.5, 1.0, 2.0])
    s1 = nominal_step(s, 3.0, p)
    assert energy(s1, p) - energy(s, p) == pytest.approx(3.0 * (s1[0] - s[0]), rel=1e-5)


def test_zero_time_constant_is_the_nominal_model_exactly() -> None:
    p = CartPoleParams()
    env = CartPoleSwingUpEnv(force_time_constant=0.0)
    _, info = env.reset(seed=3)
    s = info["state"]
    for a in (0.5, -1.0, 0.2, 1.0, -0.3):
        *_, info = env.step(np.array([a]))
        s = nominal_step(s, 10.0 * a, p)
        np.testing.assert_array_equal(info["state"], s)
        assert info["force"] == 10.0 * a
    lagged = CartPoleSwingUpEnv(force_time_constant=0.1)
    _, info = lagged.reset(seed=3)
    *_, info = lagged.step(np.array([0.5]))
    assert info["force"] == pytest.approx(5.0 * (1 - math.exp(-0.5)))  # the exact lag over dt = 0.05 s
    assert not np.allclose(info["state"], nominal_step(lagged.reset(seed=3)[1]["state"], 5.0, p))


def test_lag_integration() -> None:
    assert lagged_force(2.0, 6.0, 0.0, 0.01) == 6.0
    assert lagged_force(2.0, 6.0, 0.2, 0.2) == pytest.approx(6.0 - 4.0 / math.e)
    p = CartPoleParams()
    s, f = plant_step(np.array(HANGING), 0.0, 10.0, p, 0.05)
    assert f == pytest.approx(10.0 * (1 - math.exp(-1.0)))
    # The horizontal momentum M x_dot + m_p l cos(theta) theta_dot gains the force's impulse F_cmd (dt - tau (1 - e^-1)).
    momentum = 1.1 * s[1] + 0.05 * math.cos(s[2]) * s[3]
    assert momentum == pytest.approx(10.0 * (0.05 - 0.05 * (1 - math.exp(-1.0))), rel=1e-6)
    # A very slow actuator barely pushes; the fastest one allowed (a sub-step) is nearly ideal.
    slow, _ = plant_step(np.array(HANGING), 0.0, 10.0, p, 1e3)
    fast, _ = plant_step(np.array(HANGING), 0.0, 10.0, p, 0.005)
    assert abs(slow[1]) < 1e-4 * abs(s[1])
    assert fast[1] == pytest.approx(nominal_step(np.array(HANGING), 10.0, p)[1], rel=0.11)  # the lag's 0.005 s of 0.05 s
    with pytest.raises(ValueError, match="tau=0.001 must be 0 or >= dt / 10"):
        plant_step(np.array(HANGING), 0.0, 10.0, p, 0.001)


# ---------------------------------------------------------------------------- episode end
def test_termination_at_the_rail_with_the_penalty() -> None:
    env = CartPoleSwingUpEnv()
    env.reset(options={"state": [2.3, 2.0, math.pi, 0.0]})
    k, terminated = 0, False
    while not terminated:
        _, r, terminated, truncated, info = env.step(np.ones(1))
        k += 1
        assert not truncated and k < 10
    assert abs(info["state"][0]) > 2.4
    assert info["termination_penalty"] == -(200 - k)
    assert r == pytest.approx(info["termination_penalty"] + dense_reward(info["state"][0], -1.0, 0, info["state"][1], 0),
                              abs=0.1)  # fmt: skip


def test_truncation_after_ten_seconds() -> None:
    env = gym.make("cartpole_envs:CartPole/SwingUpSparse-v0")
    env.reset(options={"state": HANGING})  # exactly hanging at rest: an equilibrium
    for k in range(1, 201):
        _, r, terminated, truncated, info = env.step(np.zeros(1))
        assert not terminated and truncated == (k == 200) and r == -1.0
    assert info["time"] == pytest.approx(10.0) and info["termination_penalty"] == 0.0


# ---------------------------------------------------------------------------- errors, pickling, rendering
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"reward": "shaped"}, "unknown reward 'shaped'; allowed: dense, sparse"),
        ({"force_time_constant": -0.1}, "force_time_constant=-0.1 must be a finite number >= 0"),
        ({"force_time_constant": float("nan")}, "force_time_constant=nan"),
        ({"force_time_constant": 0.001}, "force_time_constant=0.001 must be 0 (ideal) or >= dt / 10 = 0.005 s"),
        ({"dt": 0.0}, "dt=0.0 must be a finite number > 0"),
        ({"force_max": -5.0}, "force_max=-5.0 must be"),
        ({"episode_duration": 0.01}, "episode_duration=0.01 must be a finite number >= 0.05"),
        ({"init_noise": 1.0}, "init_noise=1.0 must be in"),
        ({"render_mode": "human"}, "unknown render_mode 'human'; allowed: None, rgb_array"),
    ],
)
def test_bad_arguments_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace(")", r"\)")):
        CartPoleSwingUpEnv(**kwargs)


def test_bad_params_steps_and_resets_are_named() -> None:
    with pytest.raises(ValueError, match="CartPoleParams.pole_mass=0.0"):
        CartPoleParams(pole_mass=0.0)
    with pytest.raises(ValueError, match="CartPoleParams.substeps=0"):
        CartPoleParams(substeps=0)
    env = CartPoleSwingUpEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape \\(1,\\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="unknown reset options \\['start'\\]"):
        env.reset(options={"start": HANGING})
    with pytest.raises(ValueError, match="off the rail"):
        env.reset(options={"state": [3.0, 0, 0, 0]})


def test_out_of_range_actions_are_clipped() -> None:
    env = CartPoleSwingUpEnv()
    env.reset(seed=0)
    *_, info = env.step(np.array([7.0]))
    assert info["force"] == 10.0


def test_pickle_round_trip_mid_episode() -> None:
    env = CartPoleSwingUpEnv(force_time_constant=0.1, render_mode="rgb_array")
    env.reset(seed=2)
    for a in (0.4, -0.9, 1.0):
        env.step(np.array([a]))
    env.render()
    clone = pickle.loads(pickle.dumps(env))
    o1, r1, *_ = env.step(np.array([0.3]))
    o2, r2, *_ = clone.step(np.array([0.3]))
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2


def test_render_rgb_array() -> None:
    env = CartPoleSwingUpEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([0.5]))
    frame = env.render()
    assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()
    env.close()
    assert CartPoleSwingUpEnv().render() is None


def test_render_without_matplotlib_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    from gymnasium.error import DependencyNotInstalled

    for name in ("matplotlib", "matplotlib.backends.backend_agg", "matplotlib.figure"):
        monkeypatch.setitem(sys.modules, name, None)  # None in sys.modules makes the import fail
    env = CartPoleSwingUpEnv(render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(DependencyNotInstalled, match=r"sb3-dvmpc\[plots\]"):
        env.render()
