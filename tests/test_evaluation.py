"""The episode runner (``sb3_dvmpc.evaluation``): what it records, on a scripted env and on the UGV with MPC agents."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import DummyVecEnv

from dvmpc_experiments.evaluation import baseline_policy
from sb3_dvmpc import DVMPC
from sb3_dvmpc.evaluation import CurveCallback, StepData, run_episode, run_episodes
from sb3_dvmpc.mpc.value import flat_parameters

HORIZON = 5


class CountingEnv(gym.Env):
    """Observation ``[t, u]`` (``u`` drawn at reset), reward 0.1 a step (not a float32 number), truncated after 5 steps,
    terminated from step 3 on when the action exceeds 0.5; ``info["t"]`` is the step count."""

    observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t, self.u = 0, float(self.np_random.uniform())
        return self._obs(), {"t": 0}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        terminated = bool(action[0] > 0.5 and self.t >= 3)
        return self._obs(), 0.1, terminated, self.t >= HORIZON, {"t": self.t}

    def _obs(self) -> np.ndarray:
        return np.array([self.t, self.u], dtype=np.float32)


class Scripted:
    """An agent that always takes ``action`` and remembers what ``predict`` was given."""

    def __init__(self, action: float) -> None:
        self.action, self.starts, self.seen = action, [], []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):  # noqa: ANN001, ANN201
        self.starts.append(bool(episode_start[0]))
        self.seen.append(np.array(observation[0]))
        return np.full((len(observation), 1), self.action, dtype=np.float32), state


def test_a_truncated_episode_is_recorded_step_by_step() -> None:
    agent = Scripted(0.0)
    record = run_episode(agent, CountingEnv(), seed=3, info_keys=("t",))
    assert (record.length, record.terminated, record.truncated) == (HORIZON, False, True)
    # The env's own float rewards, added in step order (DummyVecEnv alone would have rounded them to float32).
    assert record.rewards.tolist() == [0.1] * HORIZON
    assert record.episode_return == 0.1 + 0.1 + 0.1 + 0.1 + 0.1
    assert record.infos["t"].tolist() == [1, 2, 3, 4, 5]
    assert record.trace("t", with_reset=True).tolist() == [0, 1, 2, 3, 4, 5]
    # Observations are those the actions were chosen from; only the first step starts an episode.
    assert record.observations[:, 0].tolist() == [0, 1, 2, 3, 4]
    assert agent.starts == [True, False, False, False, False]
    assert record.actions.shape == (HORIZON, 1) and record.mpc_failures is None and record.mpc_steps == []


def test_termination_max_steps_and_the_step_callback() -> None:
    record = run_episode(Scripted(1.0), CountingEnv())
    assert (record.length, record.terminated, record.truncated) == (3, True, False)
    steps: list[StepData] = []
    record = run_episode(Scripted(0.0), CountingEnv(), max_steps=2, callback=steps.append)
    assert (record.length, record.terminated, record.truncated) == (2, False, True)
    assert [s.t for s in steps] == [0, 1] and [s.obs[0] for s in steps] == [0.0, 1.0]
    assert steps[-1].truncated and steps[0].reward == 0.1 and steps[0].info["t"] == 1 and steps[0].mpc is None


def test_several_episodes_are_seeded_once() -> None:
    agent = Scripted(0.0)
    records = run_episodes(agent, CountingEnv(), 2, seed=7)
    expected_u = CountingEnv().reset(seed=7)[0][1]
    assert len(records) == 2 and records[0].observations[0, 1] == expected_u
    assert records[1].observations[0, 1] != expected_u  # the second reset continues the generator
    assert agent.starts == [True, False, False, False, False] * 2


def test_a_vec_env_and_a_missing_info_key() -> None:
    record = run_episode(Scripted(0.0), DummyVecEnv([CountingEnv]))
    assert record.truncated and not record.terminated and record.length == HORIZON
    assert record.rewards[0] == float(np.float32(0.1))  # what the VecEnv reports
    with pytest.raises(KeyError, match="no entry 'missing'"):
        run_episode(Scripted(0.0), CountingEnv(), info_keys=("missing",))
    with pytest.raises(ValueError, match="max_steps needs a gymnasium env"):
        run_episode(Scripted(0.0), DummyVecEnv([CountingEnv]), max_steps=2)


def _short_ugv(**kwargs: Any) -> gym.Env:
    return gym.make("ugv_envs:UGV/PathTracking-v0", path="curves", episode_duration=1.0, **kwargs)


def test_an_mpc_policy_drives_as_its_solver_does_and_its_plans_are_kept() -> None:
    policy = baseline_policy("expert")
    record = run_episode(policy, _short_ugv(), record_plans=True, info_keys=("y_e",))
    n, nx = policy.solver.horizon, policy.solver.model.nx
    assert record.length == 10 and record.x_plans.shape == (10, n + 1, nx) and record.u_plans.shape[:2] == (10, n)
    assert record.mpc_failures == 0 and "step" not in vars(policy.solver)  # the solver's own method again
    assert record.mpc_steps[-1] is policy.last_results[0]  # the plans are the policy's own results, kept per step
    # The same closed loop written out: the solver's actions on the same observations, warm starts included.
    solver, env = baseline_policy("expert").solver, _short_ugv()
    obs, _ = env.reset()
    for k in range(record.length):
        np.testing.assert_array_equal(obs, record.observations[k])
        action = np.clip(solver.step(obs, episode_start=k == 0).action, -1, 1).astype(np.float32)
        np.testing.assert_array_equal(action, record.actions[k])
        obs, *_ = env.step(action)


def test_a_dvmpc_model_is_an_agent() -> None:
    model = DVMPC("MpcPolicy", _short_ugv(), seed=0)
    record = run_episode(model, _short_ugv(), record_plans=True)
    assert record.length == 10 and len(record.mpc_steps) == 10 and record.mpc_failures == 0


def test_the_curve_leaves_the_training_run_unchanged() -> None:
    def train(callback: CurveCallback | None) -> np.ndarray:
        model = DVMPC("MpcPolicy", _short_ugv(), seed=0, learning_starts=10, batch_size=16)
        model.learn(40, callback=callback)
        return flat_parameters(model.policy.value_net)

    def point(model: DVMPC) -> dict[str, Any]:  # draws from both global generators, as building a policy copy does
        return {"noise": float(np.random.rand() + th.rand(1).item()), "n": model.num_timesteps}

    curve = CurveCallback(15, point, at_start=True, timed=True)
    np.testing.assert_array_equal(train(curve), train(None))
    assert [p["steps"] for p in curve.points] == [0, 15, 30] and [p["n"] for p in curve.points] == [0, 15, 30]
    assert all(p["train_s"] >= 0 for p in curve.points) and curve.eval_time > 0
