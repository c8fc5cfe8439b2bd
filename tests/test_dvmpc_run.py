"""DVMPC runs as SB3 users expect: every mode, vectorised envs, callbacks, progress bar, TensorBoard, evaluate_policy."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_dvmpc import DVMPC, MpcPolicy
from sb3_dvmpc.mpc.value import flat_parameters

ENV_ID = "ugv_envs:UGV/PathTracking-v0"
EPISODE = 40
FAST = dict(learning_starts=20, batch_size=16, seed=0)


def make_env(**kwargs) -> gym.Env:
    return gym.make(ENV_ID, max_episode_steps=EPISODE, **kwargs)


@pytest.mark.parametrize("mode", ["naive", "expert", "tdmpc", "dmpc"])
def test_learn_runs_in_every_mode(mode):
    # Ungated (the paper's algorithm), the MPC acts with the critic's weights after every update.
    model = DVMPC("MpcPolicy", make_env(), policy_kwargs={"mode": mode}, gate_every=0, **FAST)
    assert isinstance(model.policy, MpcPolicy) and model.policy.mode == mode
    model.learn(60)
    assert model.num_timesteps == 60
    assert model.n_updates == model._n_updates == 60 - FAST["learning_starts"]
    theta = model.policy.value_net.mpc_parameters()
    assert np.all(np.isfinite(theta))
    np.testing.assert_array_equal(np.asarray(model.policy.solver.value_parameters, dtype=np.float64).ravel(), theta)


def test_dummy_vec_env_two_envs():
    env = make_vec_env(make_env, n_envs=2, seed=0)
    model = DVMPC("MpcPolicy", env, **FAST)
    model.learn(80)
    assert model.num_timesteps == 80
    assert model.replay_buffer.n_envs == 2
    # Both envs' transitions were stored, and they differ (separate episodes, separate warm starts).
    stored = model.replay_buffer.observations[: model.replay_buffer.pos]
    assert not np.allclose(stored[:, 0], stored[:, 1])


def test_subproc_vec_env():
    # fork: the workers inherit the imported modules instead of re-importing torch and CasADi (seconds each).
    env = make_vec_env(make_env, n_envs=2, seed=1, vec_env_cls=SubprocVecEnv, vec_env_kwargs={"start_method": "fork"})
    try:
        model = DVMPC("MpcPolicy", env, **FAST)
        model.learn(50)
        assert model.num_timesteps == 50
    finally:
        env.close()


def test_data_is_collected_with_the_mpc_from_the_first_step(monkeypatch):
    env = make_env()
    model = DVMPC("MpcPolicy", env, learning_starts=1000, seed=0)

    def no_random(*args, **kwargs):
        raise AssertionError("SB3's uniform warm-up sampled a random action")

    monkeypatch.setattr(model.action_space, "sample", no_random)
    model.learn(10)
    # The stored actions are the MPC's: replaying the stored observations through a fresh MPC gives them back.
    fresh = DVMPC("MpcPolicy", make_env(), seed=0)
    obs = model.replay_buffer.observations[:10, 0]
    starts = np.zeros(10, dtype=bool)
    starts[0] = True
    actions = np.stack([fresh.policy.predict(o, episode_start=np.array([s]))[0] for o, s in zip(obs, starts, strict=True)])
    np.testing.assert_allclose(model.replay_buffer.actions[:10, 0], actions, atol=1e-6)


def test_action_noise_is_added_and_clipped():
    noise = NormalActionNoise(mean=np.zeros(2), sigma=np.full(2, 0.5))
    model = DVMPC("MpcPolicy", make_env(), action_noise=noise, **FAST)
    model.learn(30)
    actions = model.replay_buffer.actions[:30, 0]
    assert np.all(np.abs(actions) <= 1.0)
    fresh = DVMPC("MpcPolicy", make_env(), seed=0)
    first, _ = fresh.policy.predict(model.replay_buffer.observations[0, 0], episode_start=np.array([True]))
    assert not np.allclose(actions[0], first)


def test_evaluate_policy_and_mode_switch():
    model = DVMPC("MpcPolicy", make_env(), **FAST)
    model.learn(30)
    eval_env = Monitor(make_env(path="curves"))
    for mode in ("tdmpc", "dmpc", "expert"):
        model.policy.mode = mode
        mean, std = evaluate_policy(model, eval_env, n_eval_episodes=1)
        assert np.isfinite(mean) and mean <= 0.0
    with pytest.raises(ValueError, match="allowed"):
        model.policy.mode = "lqr"


class CountingCallback(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.calls = {"start": 0, "step": 0, "rollout_end": 0, "end": 0}

    def _on_training_start(self) -> None:
        self.calls["start"] += 1

    def _on_step(self) -> bool:
        self.calls["step"] += 1
        return True

    def _on_rollout_end(self) -> None:
        self.calls["rollout_end"] += 1

    def _on_training_end(self) -> None:
        self.calls["end"] += 1


def test_callbacks_progress_bar_and_tensorboard_tags(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = DVMPC("MpcPolicy", make_env(), tensorboard_log=str(tmp_path), **FAST)
    callback = CountingCallback()
    model.learn(2 * EPISODE + 5, callback=callback, progress_bar=True, log_interval=1, tb_log_name="tb")
    assert callback.calls["start"] == 1 and callback.calls["end"] == 1
    assert callback.calls["step"] == 2 * EPISODE + 5
    assert callback.calls["rollout_end"] >= 2 * EPISODE
    (run_dir,) = list(tmp_path.iterdir())
    acc = EventAccumulator(str(run_dir))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    expected = {
        "train/critic_loss",
        "train/grad_penalty",
        "train/value_mean",
        "train/n_updates",
        "mpc/solve_ms",
        "mpc/sqp_iterations",
        "mpc/failures",
        "rollout/tracking_rmse",
        "rollout/ep_rew_mean",
    }
    assert expected <= tags, f"missing tags: {expected - tags}"
    rmse = [e.value for e in acc.Scalars("rollout/tracking_rmse")]
    solve_ms = [e.value for e in acc.Scalars("mpc/solve_ms")]
    assert all(np.isfinite(rmse)) and min(rmse) > 0
    assert all(0 < t < 1000 for t in solve_ms)


@pytest.mark.parametrize(
    "policy_kwargs, match",
    [
        ({"mode": "lqr"}, "allowed"),
        ({"horizon": 25}, "horizon"),
        ({"qp_solver": "cplex"}, "allowed"),
        ({"not_a_setting": 1}, "Allowed"),
        ({"activation": "relu"}, "allowed"),
    ],
)
def test_bad_policy_kwargs_raise_at_construction(policy_kwargs, match):
    with pytest.raises(ValueError, match=match):
        DVMPC("MpcPolicy", make_env(), policy_kwargs=policy_kwargs)


def test_bad_algorithm_arguments_raise():
    for kwargs in ({"gamma": 1.5}, {"tau": 0.0}, {"n_steps": 0}, {"beta": -1.0}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            DVMPC("MpcPolicy", make_env(), **kwargs)


def test_same_seed_same_learning_curve():
    def run() -> tuple[np.ndarray, np.ndarray]:
        model = DVMPC("MpcPolicy", make_env(), action_noise=NormalActionNoise(np.zeros(2), np.full(2, 0.1)), **FAST)
        model.learn(60)
        return model.replay_buffer.rewards[:60, 0].copy(), flat_parameters(model.policy.value_net)

    rewards_a, theta_a = run()
    rewards_b, theta_b = run()
    np.testing.assert_array_equal(rewards_a, rewards_b)
    np.testing.assert_array_equal(theta_a, theta_b)


def test_policy_kwargs_of_the_caller_are_not_changed() -> None:
    import gymnasium as gym

    from sb3_dvmpc import DVMPC

    kwargs = {"horizon": 10}
    DVMPC("MpcPolicy", gym.make("ugv_envs:UGV/PathTracking-v0"), policy_kwargs=kwargs, gamma=0.9)
    assert kwargs == {"horizon": 10}


def test_learn_without_an_argument_trains_the_default_budget():
    """``DVMPC("MpcPolicy", env).learn()``, the one-line usage: the paper's 3,000 samples."""
    from sb3_dvmpc.dvmpc import DEFAULT_TIMESTEPS

    model = DVMPC("MpcPolicy", make_env(), learning_starts=DEFAULT_TIMESTEPS - 5, seed=0).learn()
    assert model.num_timesteps == DEFAULT_TIMESTEPS == 3_000
    assert model._n_updates == 5
