"""Closed-loop evaluation: one episode runner for any SB3 agent on any env, with per-step records.

:func:`run_episode` (one episode) and :func:`run_episodes` (several in a row) drive an agent, anything with SB3's
``predict`` (a :class:`~stable_baselines3.common.base_class.BaseAlgorithm` such as :class:`~sb3_dvmpc.DVMPC` or SAC,
a :class:`~stable_baselines3.common.policies.BasePolicy` such as :class:`~sb3_dvmpc.MpcPolicy` in any mode), and
return an :class:`EpisodeRecord` per episode: the return, length, termination and truncation, the per-step rewards,
observations, actions and requested ``info`` entries, and for an MPC agent its failures and, on request, every
control step's :class:`~sb3_dvmpc.mpc.MpcResult` (the plans). The loop itself is SB3's
:func:`~stable_baselines3.common.evaluation.evaluate_policy`, with its per-step callback building the records, so that
episode starts reach ``predict`` as SB3 passes them (``episode_start`` is what drops the MPC's warm start).

The env may be a gymnasium env (wrapped here in a one-env ``DummyVecEnv``) or a ``VecEnv`` with one env, e.g. a
``VecNormalize`` holding a model's observation statistics. With a gymnasium env the records keep the env's own
float rewards and its ``terminated``/``truncated`` flags; a ``VecEnv`` reports float32 rewards and one ``done``, split
here with SB3's ``TimeLimit.truncated`` entry.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from sb3_dvmpc.mpc.result import MpcResult
from sb3_dvmpc.policies import MpcPolicy


@dataclass(frozen=True)
class StepData:
    """One transition of a running episode, as the per-step callback of :func:`run_episodes` sees it."""

    t: int
    """Index of the step in its episode (0 first)."""
    obs: np.ndarray
    """The observation the action was chosen from ``(obs_dim,)``."""
    action: np.ndarray
    """The agent's action ``(n_act,)``."""
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    """The step's full ``info``."""
    mpc: MpcResult | None
    """The MPC's control step, when plans are recorded and the agent is an MPC."""


@dataclass
class EpisodeRecord:
    """What one episode did: its outcome and its per-step arrays (``T`` = :attr:`length` steps)."""

    episode_return: float
    """Sum of the rewards, added up step by step in float64."""
    length: int
    terminated: bool
    truncated: bool
    rewards: np.ndarray
    """``(T,)``"""
    observations: np.ndarray
    """``(T, obs_dim)``: the observation each action was chosen from (as the agent saw it)."""
    actions: np.ndarray
    """``(T, n_act)``"""
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    """Requested ``info`` entry -> its value after every step, stacked ``(T, ...)``."""
    reset_info: dict[str, Any] = field(default_factory=dict)
    """Requested ``info`` entries of the reset that started the episode."""
    mpc_steps: list[MpcResult] = field(default_factory=list)
    """Every control step's MPC result (plans, solve time, iterations), when ``record_plans`` and an MPC agent."""
    mpc_failures: int | None = None
    """Failed MPC steps in this episode (each acted safely); ``None`` when the agent is not an MPC."""

    def trace(self, key: str, with_reset: bool = False) -> np.ndarray:
        """The per-step values of a requested info entry ``(T, ...)``, or ``(T + 1, ...)`` led by its reset value."""
        values = self.infos[key]
        if not with_reset:
            return values
        return np.concatenate([np.asarray(self.reset_info[key], dtype=values.dtype)[None], values])

    @property
    def x_plans(self) -> np.ndarray:
        """Planned states of every step ``(T, N + 1, nx)`` (needs ``record_plans``)."""
        return np.stack([r.x_plan for r in self.mpc_steps])

    @property
    def u_plans(self) -> np.ndarray:
        """Planned inputs of every step ``(T, N, nu)`` (needs ``record_plans``)."""
        return np.stack([r.u_plan for r in self.mpc_steps])


def mpc_policy(agent: Any) -> MpcPolicy | None:
    """The MPC policy behind an agent: an :class:`~sb3_dvmpc.MpcPolicy` itself, or an algorithm's policy."""
    policy = getattr(agent, "policy", agent)
    return policy if isinstance(policy, MpcPolicy) else None


class _StepRecorder(gym.Wrapper):
    """Keeps the last step's own reward and flags: ``DummyVecEnv`` stores rewards as float32 and merges the flags."""

    last: tuple[float, bool, bool] = (0.0, False, False)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.last = (float(reward), bool(terminated), bool(truncated))
        return obs, reward, terminated, truncated, info


def _vec_env(env: gym.Env | VecEnv, max_steps: int | None) -> tuple[VecEnv, _StepRecorder | None]:
    if isinstance(env, VecEnv):
        if env.num_envs != 1:
            raise ValueError(f"run_episodes drives one env at a time; the VecEnv has {env.num_envs}.")
        if max_steps is not None:
            raise ValueError("max_steps needs a gymnasium env (a VecEnv's episodes end where its envs end them).")
        return env, None
    recorder = _StepRecorder(gym.wrappers.TimeLimit(env, max_steps) if max_steps is not None else env)
    return DummyVecEnv([lambda: recorder]), recorder


class _Driver:
    """The agent as ``evaluate_policy`` sees it, and the per-step callback that builds the episode records."""

    def __init__(
        self, agent: Any, venv: VecEnv, recorder: _StepRecorder | None, info_keys: Sequence[str], record_plans: bool
    ) -> None:
        self.agent, self.venv, self.recorder, self.info_keys = agent, venv, recorder, tuple(info_keys)
        self.policy = mpc_policy(agent)
        self.solver = None if self.policy is None else self.policy.solver
        self.record_plans = record_plans and self.policy is not None
        self.mpc_results: list[MpcResult] = []
        self.callback: Callable[[StepData], None] | None = None
        self.records: list[EpisodeRecord] = []
        self._new_episode({})

    def _new_episode(self, reset_info: dict[str, Any]) -> None:
        self._steps: list[tuple[np.ndarray, np.ndarray, float]] = []
        self._infos: dict[str, list[Any]] = {k: [] for k in self.info_keys}
        self._reset_info = {k: reset_info[k] for k in self.info_keys if k in reset_info}
        self._return = 0.0
        self._mpc_start = len(self.mpc_results)
        self._failures0 = self.solver.n_failures if self.solver is not None else 0

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True) -> Any:
        if episode_start is not None and bool(episode_start[0]):
            self._new_episode(self.venv.unwrapped.reset_infos[0])  # the reset this step starts from
        out = self.agent.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)
        if self.record_plans:
            self.mpc_results += self.policy.last_results  # type: ignore[union-attr]
        return out

    def on_step(self, local_vars: dict[str, Any], _globals: dict[str, Any]) -> None:
        info, done = local_vars["info"], bool(local_vars["done"])
        if self.recorder is not None:
            reward, terminated, truncated = self.recorder.last
        else:
            truncated = bool(info.get("TimeLimit.truncated", False))
            reward, terminated = float(local_vars["reward"]), done and not truncated
        obs, action = np.array(local_vars["observations"][0]), np.array(local_vars["actions"][0])
        self._return += reward  # step by step, so that a return does not depend on how it is summed
        self._steps.append((obs, action, reward))
        for key in self.info_keys:
            if key not in info:
                raise KeyError(f"info has no entry {key!r}; it has {sorted(info)}.")
            self._infos[key].append(np.asarray(info[key]))
        mpc = self.mpc_results[-1] if len(self.mpc_results) > self._mpc_start else None
        if self.callback is not None:
            self.callback(StepData(len(self._steps) - 1, obs, action, reward, terminated, truncated, info, mpc))
        if done:
            self.records.append(self._record(terminated, truncated))

    def _record(self, terminated: bool, truncated: bool) -> EpisodeRecord:
        obs, actions, rewards = (np.array(column) for column in zip(*self._steps, strict=True))
        failures = self.solver.n_failures - self._failures0 if self.solver is not None else None
        return EpisodeRecord(
            episode_return=self._return,
            length=len(rewards),
            terminated=terminated,
            truncated=truncated,
            rewards=rewards.astype(float),
            observations=obs,
            actions=actions,
            infos={k: np.array(v) for k, v in self._infos.items()},
            reset_info=self._reset_info,
            mpc_steps=self.mpc_results[self._mpc_start :],
            mpc_failures=failures,
        )


def run_episodes(
    agent: Any,
    env: gym.Env | VecEnv,
    n_episodes: int,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    info_keys: Sequence[str] = (),
    record_plans: bool = False,
    deterministic: bool = True,
    max_steps: int | None = None,
    callback: Callable[[StepData], None] | None = None,
) -> list[EpisodeRecord]:
    """Drive ``agent`` for ``n_episodes`` episodes in a row on ``env`` and record each.

    :param agent: anything with SB3's ``predict(obs, state, episode_start, deterministic)``: an SB3 algorithm or policy
        (a :class:`~sb3_dvmpc.DVMPC`, an :class:`~sb3_dvmpc.MpcPolicy` in any mode, SAC, ...)
    :param env: a gymnasium env, or a ``VecEnv`` with one env; it is reset here, also after the last episode (a
        ``VecEnv`` resets an env whose episode ended), and left open
    :param n_episodes: episodes to run
    :param seed: seed of the first reset (the later episodes continue the env's generator, as SB3's own evaluation
        does); ``None`` leaves the env's generator as it is
    :param options: ``reset`` options of the first episode (SB3 passes seed and options to the first reset only)
    :param info_keys: ``info`` entries to keep for every step (and from each reset, where the reset has them)
    :param record_plans: keep every MPC step's :class:`~sb3_dvmpc.mpc.MpcResult` (an MPC agent only)
    :param deterministic: passed to ``predict``
    :param max_steps: end (truncate) every episode after this many steps; a gymnasium env only
    :param callback: called after every step with its :class:`StepData`
    """
    venv, recorder = _vec_env(env, max_steps)
    if seed is not None:
        venv.seed(seed)
    if options is not None:
        venv.set_options(options)
    driver = _Driver(agent, venv, recorder, info_keys, record_plans)
    driver.callback = callback
    evaluate_policy(driver, venv, n_eval_episodes=n_episodes, deterministic=deterministic, callback=driver.on_step, warn=False)
    return driver.records


def run_episode(agent: Any, env: gym.Env | VecEnv, *, seed: int | None = None, **kwargs: Any) -> EpisodeRecord:
    """One episode of :func:`run_episodes` (the same keyword arguments)."""
    return run_episodes(agent, env, 1, seed=seed, **kwargs)[0]


class CurveCallback(BaseCallback):
    """A learning curve: ``point(model)`` every ``every`` env steps, kept as ``{"steps": n, **point(model)}``.

    The evaluation leaves the training run as it was: torch's global generator is forked and numpy's restored around
    it (building a policy copy to evaluate initialises a network from them, and the replay buffer samples from
    numpy's), and its time is kept apart in :attr:`eval_time`.

    :param every: env steps between points (0: none)
    :param point: what to record of the current model (e.g. evaluation returns)
    :param at_start: also a point before the first step (the untrained model)
    :param timed: add ``train_s`` to every point, the training wall time so far without the evaluations
    """

    def __init__(self, every: int, point: Callable[[Any], dict[str, Any]], at_start: bool = False, timed: bool = False):
        super().__init__()
        self.every, self.point, self.at_start, self.timed = every, point, at_start, timed
        self.points: list[dict[str, Any]] = []
        self.eval_time = 0.0
        self._next = every
        self._t0 = time.perf_counter()

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        if self.at_start:
            self._add_point()

    def _on_step(self) -> bool:
        if self.every > 0 and self.num_timesteps >= self._next:
            self._next += self.every
            self._add_point()
        return True

    def _add_point(self) -> None:
        t0 = time.perf_counter()
        np_state = np.random.get_state()
        with th.random.fork_rng():
            entry = {"steps": self.num_timesteps, **self.point(self.model)}
        np.random.set_state(np_state)
        if self.timed:
            entry["train_s"] = t0 - self._t0 - self.eval_time
        self.points.append(entry)
        self.eval_time += time.perf_counter() - t0
