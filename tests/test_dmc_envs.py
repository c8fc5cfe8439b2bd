"""DeepMind Control's cart-pole (dmc_envs): the env's API and episode rules, the prediction model against MuJoCo's own
step, DMC's rewards in CasADi against DMC's, and DVMPC and ``dvmpc-zoo`` training on it."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_zoo import run_zoo, scalar_tags

import dmc_envs
from cartpole_envs.symmetry import mirror_action, mirror_obs
from dmc_envs import model as mj
from dmc_envs.cartpole_env import DMCCartPoleEnv
from dmc_envs.prediction import DMCCartPolePredictionModel
from dmc_envs.rewards import dense_reward, sparse_reward
from sb3_dvmpc.mpc.interface import ModelView, check_prediction_model

SPARSE_ID = "dmc_envs:DMC/CartPoleSwingUpSparse-v0"
DENSE_ID = "dmc_envs:DMC/CartPoleSwingUp-v0"
MEASURED_DAMPING_ERROR = 2e-4
"""One-step (0.05 s) prediction error bound with MuJoCo's joint damping, in the state's units (measured: at most 9e-5
rad/s and 5e-5 m/s on the states below; the damping forces, at most 5e-4 N s/m * 2 m/s and 2e-6 N m s/rad * 8 rad/s,
give about that over 0.05 s)."""


def random_states(n: int, seed: int = 0) -> np.ndarray:
    """``[x, x_dot, theta, theta_dot]`` away from the rail's ends: 0.05 s at <= 2 m/s cannot reach |x| = 1.8 m."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-1.2, 1.2, n), rng.uniform(-2, 2, n), rng.uniform(-math.pi, math.pi, n),
                     rng.uniform(-8, 8, n)], axis=1)  # fmt: skip


def set_state(env: DMCCartPoleEnv, s: np.ndarray, a: float = 0.0) -> None:
    physics = env.dmc.physics
    with physics.reset_context():
        physics.data.qpos[:] = [s[0], s[2]]
        physics.data.qvel[:] = [s[1], s[3]]
    physics.data.ctrl[:] = a


@pytest.fixture
def env() -> DMCCartPoleEnv:
    e = DMCCartPoleEnv("swingup")
    e.reset(seed=0)
    return e


# ---------------------------------------------------------------------------- API
@pytest.mark.parametrize("env_id", list(dmc_envs.ENV_IDS))
def test_checkers_pass_without_warnings(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(f"dmc_envs:{env_id}")
        gym_check_env(env.unwrapped)
        sb3_check_env(DMCCartPoleEnv(dmc_envs.ENV_IDS[env_id]), warn=True)
        assert env.unwrapped.task == dmc_envs.ENV_IDS[env_id]


@pytest.mark.parametrize(
    "kwargs, match",
    [({"task": "balance"}, "unknown task"), ({"action_repeat": 0}, "action_repeat"),
     ({"action_repeat": True}, "action_repeat"), ({"episode_steps": 999}, "multiple"),
     ({"reward_offset": math.nan}, "reward_offset"), ({"value_energy": 1}, "value_energy=1 must be True or False")],
)  # fmt: skip
def test_invalid_arguments_are_named(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DMCCartPoleEnv(**kwargs)


def test_actions_are_clipped_and_must_be_finite(env: DMCCartPoleEnv) -> None:
    obs_far = env.step(np.array([3.0]))[0]
    env.reset(seed=0)
    assert np.array_equal(env.step(np.array([1.0]))[0], obs_far)
    assert obs_far[5] == obs_far[6] == 10.0  # the motor's force: gear 10 times the clipped action
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.array([math.nan]))
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"state": [0, 0, 0, 0]})


# ---------------------------------------------------------------------------- episode, repeat, seeding
def test_episode_truncates_at_1000_dmc_steps_and_reports_dmc_return() -> None:
    env = gym.make(SPARSE_ID)
    env.reset(seed=1)
    total, steps, rng = 0.0, 0, np.random.default_rng(0)
    while True:
        _, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 1))
        total, steps = total + reward, steps + 1
        assert not terminated and reward == pytest.approx(info["dmc_reward"] - 5)
        if truncated:
            break
    assert steps == 200 and info["time"] == pytest.approx(10.0)
    assert info["dmc_return"] == pytest.approx(total + 1000)  # no termination: the shift is 1000 per episode


def test_action_repeat_sums_dmc_rewards() -> None:
    repeat5, repeat1 = DMCCartPoleEnv("swingup", action_repeat=5), DMCCartPoleEnv("swingup", action_repeat=1)
    repeat5.reset(seed=7), repeat1.reset(seed=7)
    for a in (0.8, -0.3, 1.0):
        obs5, r5, *_, info5 = repeat5.step(np.array([a]))
        parts = [repeat1.step(np.array([a])) for _ in range(5)]
        assert info5["dmc_reward"] == pytest.approx(sum(p[4]["dmc_reward"] for p in parts), abs=1e-12)
        assert r5 == pytest.approx(sum(p[1] for p in parts), abs=1e-12)
        assert np.array_equal(obs5, parts[-1][0])
    assert repeat1.n_steps == 1000 and repeat5.n_steps == 200


def test_seeded_resets_are_reproducible() -> None:
    a, b = DMCCartPoleEnv("swingup_sparse"), DMCCartPoleEnv("swingup_sparse")
    assert np.array_equal(a.reset(seed=3)[0], b.reset(seed=3)[0])
    assert np.array_equal(a.reset()[0], b.reset()[0])  # the next episode continues np_random on both
    assert not np.array_equal(a.reset(seed=3)[0], a.reset(seed=4)[0])
    # DMC's start: the pole hangs (theta = pi + 0.01 N(0, 1)), the cart near the centre, the motor off.
    obs = a.reset(seed=5)[0]
    assert obs[1] < -0.99 and abs(obs[0]) < 0.05 and obs[5] == obs[6] == 0.0


def test_mujoco_cartpole_is_mirror_symmetric() -> None:
    # The zoo entries' replay augmentation assumes it: a mirrored state under mirrored actions gives mirrored
    # observations and the same rewards.
    a, b = DMCCartPoleEnv("swingup"), DMCCartPoleEnv("swingup")
    a.reset(seed=0), b.reset(seed=0)
    s = np.array([0.3, -0.5, 2.0, 1.5])
    set_state(a, s), set_state(b, -s)
    for action in (np.array([0.7]), np.array([-0.2])):
        obs_a, r_a, *_ = a.step(action)
        obs_b, r_b, *_ = b.step(mirror_action(action))
        np.testing.assert_allclose(obs_b, mirror_obs(obs_a), atol=1e-6)
        assert r_a == pytest.approx(r_b, abs=1e-9)


# ---------------------------------------------------------------------------- the model's parameters and its step
def test_model_constants_are_mujocos(env: DMCCartPoleEnv) -> None:
    m = env.dmc.physics.model
    assert m.opt.timestep == mj.TIMESTEP and list(m.body_mass[1:]) == [mj.CART_MASS, mj.POLE_MASS]
    assert m.body_ipos[2][2] == pytest.approx(mj.POLE_LENGTH / 2)
    assert m.body_inertia[2][0] == pytest.approx(mj.capsule_inertia(), rel=1e-9)  # transverse, about the centre
    assert list(m.dof_damping) == [mj.SLIDER_DAMPING, mj.HINGE_DAMPING] and m.actuator_gear[0][0] == mj.GEAR
    assert list(m.jnt_range[0]) == [-mj.RAIL, mj.RAIL] and list(m.actuator_ctrlrange[0]) == [-1.0, 1.0]
    assert -m.opt.gravity[2] == mj.GRAVITY


def test_equivalent_rod_keeps_mass_first_moment_and_hinge_inertia() -> None:
    cart, pole, half = mj.equivalent_rod()
    assert cart + pole == pytest.approx(1.1)
    assert pole * half == pytest.approx(0.1 * 0.5)
    assert 4 / 3 * pole * half**2 == pytest.approx(mj.capsule_inertia() + 0.1 * 0.5**2)
    # A thin capsule is nearly the uniform rod: I_c = m L^2 / 12 = 0.00833 plus the radius' share.
    assert 0.1 / 12 < mj.capsule_inertia() < 0.1 / 12 * 1.15


def one_step_errors(env: DMCCartPoleEnv, states: np.ndarray) -> np.ndarray:
    """``|MuJoCo - model|`` after one env step from each state, the action drawn per state."""
    step = env.prediction_model().discrete_dynamics()
    actions = np.random.default_rng(1).uniform(-1, 1, len(states))
    errors = []
    for s, a in zip(states, actions, strict=True):
        set_state(env, s)
        env.step(np.array([a]))
        errors.append(np.abs(env.plant_state - np.asarray(step(s, 10 * a)).ravel()))
    return np.array(errors)


def test_one_step_prediction_matches_mujoco_up_to_damping(env: DMCCartPoleEnv) -> None:
    states = random_states(12)
    # MuJoCo's RK4 at 0.01 s is the model's integrator: without the joint damping, the same numbers to round-off.
    env.dmc.physics.model.dof_damping[:] = 0.0
    assert one_step_errors(env, states).max() < 1e-12
    env.dmc.physics.model.dof_damping[:] = [mj.SLIDER_DAMPING, mj.HINGE_DAMPING]
    errors = one_step_errors(env, states)
    assert 1e-7 < errors.max() < MEASURED_DAMPING_ERROR


def test_soft_rail_is_not_in_the_model(env: DMCCartPoleEnv) -> None:
    # At the rail's end MuJoCo's soft limit brakes the cart, which the frictionless model does not know.
    s = np.array([1.78, 2.0, math.pi, 0.0])
    set_state(env, s)
    env.step(np.array([0.0]))
    predicted = np.asarray(env.prediction_model().discrete_dynamics()(s, 0.0)).ravel()
    assert env.plant_state[1] < predicted[1] - 0.5 and predicted[0] > mj.RAIL


def test_observation_is_what_the_model_reads(env: DMCCartPoleEnv) -> None:
    model = env.prediction_model()
    check_prediction_model(model)
    obs, *_ = env.step(np.array([0.4]))
    x0, ref = ModelView(model).split_observation(obs.astype(float), horizon=20)
    s = env.plant_state
    np.testing.assert_allclose(x0, [s[0], s[1], math.atan2(math.sin(s[2]), math.cos(s[2])), s[3]], atol=1e-5)
    assert ref.shape == (21, 0) and model.obs_dim == obs.shape[0]
    np.testing.assert_array_equal(mirror_obs(np.array(model.value_input_goal + (0.0, 0.0))),
                                  np.array(model.value_input_goal + (0.0, 0.0)))  # fmt: skip


def test_prediction_models_compare_by_their_settings() -> None:
    dense, sparse = DMCCartPolePredictionModel("dense"), DMCCartPolePredictionModel("sparse")
    assert dense.reward_is_differentiable and not sparse.reward_is_differentiable
    assert dense == DMCCartPolePredictionModel() and hash(dense) == hash(DMCCartPolePredictionModel())
    assert dense != sparse and dense != DMCCartPolePredictionModel(action_repeat=4)
    assert dense.dt == pytest.approx(0.05) and DMCCartPolePredictionModel(action_repeat=8).params.substeps == 8
    assert gym.make(SPARSE_ID).unwrapped.prediction_model() == sparse
    # The env's value_energy reaches its model: the value input gains the energy error (5 entries to 6).
    energy = gym.make(SPARSE_ID, value_energy=True).unwrapped.prediction_model()
    assert energy == DMCCartPolePredictionModel("sparse", value_energy=True) != sparse
    assert (sparse.n_value, energy.n_value) == (5, 6)


# ---------------------------------------------------------------------------- rewards
def sampled_states(n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(2)
    states = np.stack([rng.uniform(-1.8, 1.8, n), rng.uniform(-3, 3, n), rng.uniform(-math.pi, math.pi, n),
                       rng.uniform(-10, 10, n)], axis=1)  # fmt: skip
    states[:5, 2] = rng.uniform(-0.1, 0.1, 5)  # some near upright, inside the sparse target
    states[:5, 0] = rng.uniform(-0.25, 0.25, 5)
    return states, rng.uniform(-1, 1, n)


def task_coordinates(s: np.ndarray) -> tuple[float, ...]:
    return s[0], math.cos(s[2]), math.sin(s[2]), s[1], s[3]


def test_dense_and_sparse_rewards_are_dmcs(env: DMCCartPoleEnv) -> None:
    sparse_env = DMCCartPoleEnv("swingup_sparse")
    sparse_env.reset(seed=0)
    states, actions = sampled_states(30)
    dense_fn, sparse_fn = dense_env_reward_function(), sparse_env_reward_function()
    for s, a in zip(states, actions, strict=True):
        set_state(env, s, a), set_state(sparse_env, s, a)
        assert dense_reward(*task_coordinates(s), a) == pytest.approx(env.dmc.task.get_reward(env.dmc.physics), abs=1e-12)
        assert sparse_reward(*task_coordinates(s), a) == sparse_env.dmc.task.get_reward(sparse_env.dmc.physics)
        # The prediction models' CasADi rewards: DMC's per DMC step, times the repeat, shifted by -1 per DMC step.
        assert float(dense_fn(s, 10 * a)) == pytest.approx(5 * (dense_reward(*task_coordinates(s), a) - 1), abs=1e-12)
        assert float(sparse_fn(s, 10 * a)) == 5 * (sparse_reward(*task_coordinates(s), a) - 1)
    assert {float(sparse_reward(*task_coordinates(s), 0.0)) for s in states} == {0.0, 1.0}


def dense_env_reward_function() -> ca.Function:
    return _reward_function(DMCCartPolePredictionModel("dense"))


def sparse_env_reward_function() -> ca.Function:
    return _reward_function(DMCCartPolePredictionModel("sparse"))


def _reward_function(model: DMCCartPolePredictionModel) -> ca.Function:
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    return ca.Function("r", [x, u], [model.reward(x, u, ca.SX(0, 1))])


def test_sparse_target_borders_are_inside() -> None:
    # rewards.tolerance's bounds are inclusive: |x| = 0.25 and cos theta = 0.995 still pay.
    assert sparse_reward(0.25, 0.995, 0.0, 0.0, 0.0, 0.0) == 1.0
    assert sparse_reward(0.2501, 1.0, 0.0, 0.0, 0.0, 0.0) == sparse_reward(0.0, 0.9949, 0.0, 0.0, 0.0, 0.0) == 0.0
    # The dense reward's factors at hand-computed points: upright at rest, centred, no force pays 1; the margins 0.1.
    assert dense_reward(0.0, 1.0, 0.0, 0.0, 0.0, 0.0) == pytest.approx(1.0)
    assert dense_reward(2.0, 1.0, 0.0, 0.0, 5.0, 1.0) == pytest.approx(0.8 * 0.55 * 0.55)


def test_one_evaluation_per_period_is_within_six_percent(env: DMCCartPoleEnv) -> None:
    # The model's reward of a period evaluates DMC's at the period's end state only (a rectangle rule over 5 steps).
    fn, gaps = dense_env_reward_function(), []
    for s, a in zip(*sampled_states(20), strict=True):
        set_state(env, s)
        reward = env.step(np.array([a]))[1]
        gaps.append(abs(reward - float(fn(env.plant_state, 10 * a))))
    assert max(gaps) < 0.3  # of a period's reward range of 5 (measured: at most 0.24, mean 0.09, on 200 such states)


# ---------------------------------------------------------------------------- training
def test_dvmpc_trains_on_the_sparse_env() -> None:
    from sb3_dvmpc import DVMPC

    model = DVMPC("MpcPolicy", gym.make(SPARSE_ID), learning_starts=100, policy_kwargs={"mode": "dmpc", "horizon": 10})
    model.learn(total_timesteps=150)
    assert model.num_timesteps == 150 and model.n_updates > 0


def test_zoo_trains_the_sparse_entry_with_tensorboard_logs(tmp_path: Path) -> None:
    args = ["train", "--algo", "dvmpc", "--env", SPARSE_ID, "-n", "200", "-f", "logs", "-tb", "runs", "--seed", "0",
            "--num-threads", "1", "--eval-freq", "-1", "--log-interval", "1", "-params", "learning_starts:100"]  # fmt: skip
    run_zoo(args, tmp_path)
    assert list((tmp_path / "logs" / "dvmpc").glob("DMC-CartPoleSwingUpSparse-v0_1/*.zip"))
    assert {"rollout/ep_rew_mean", "train/critic_loss"} <= scalar_tags(tmp_path / "runs")


def test_no_rendering_backend_is_needed() -> None:
    # Without MUJOCO_GL dm_control would probe GLFW at import (a warning on a headless machine); the env disables it.
    code = ("import os, gymnasium as gym; env = gym.make('dmc_envs:DMC/CartPoleSwingUp-v0'); env.reset(seed=0); "
            "env.step(env.action_space.sample()); print(os.environ['MUJOCO_GL'])")  # fmt: skip
    environ = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=environ, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "disable" and "GLFW" not in proc.stderr


def test_zoo_entries_build_their_modes(tmp_path: Path) -> None:
    from sb3_dvmpc.zoo import build_model

    # Both plan with the value alone; the dense entry's value input has the pole's energy (its env_kwargs).
    for env_id, energy in ((DENSE_ID, True), (SPARSE_ID, False)):
        model = build_model("dvmpc", env_id, tmp_path / env_id.split("/")[-1], seed=0)
        kwargs = model.policy._get_constructor_parameters()
        assert (kwargs["mode"], kwargs["horizon"], model.n_steps, model.gamma) == ("dmpc", 20, 20, 0.99)
        assert model.policy.prediction_model == gym.make(env_id, value_energy=energy).unwrapped.prediction_model()
        assert model.policy.prediction_model.value_energy is energy
